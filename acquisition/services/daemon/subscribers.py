"""What the daemon's subscribers say they received and lost (``report`` requests): the one
owner of those counts, read by the status (``dropped.subscribers``)."""

from __future__ import annotations

import threading

from mocaplab.shared.errors import RequestError

from ...bus.schema import Report, SubscriberCounts


class SubscriberReports:
    MAX_REPORTERS = 256

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[tuple[str, str], tuple[int, int]] = {}   # (class, id): received, lost

    def record(self, report: Report) -> None:
        key = (report.klass, report.id)
        with self._lock:
            if key not in self._counts and len(self._counts) >= self.MAX_REPORTERS:
                raise RequestError(f"more than {self.MAX_REPORTERS} subscribers reporting")
            self._counts[key] = (report.received, report.lost)

    def by_class(self) -> dict[str, SubscriberCounts]:
        """Per subscriber class: how many report, and the messages they received and lost."""
        with self._lock:
            counts = list(self._counts.items())
        out: dict[str, list[int]] = {}
        for (klass, _), (received, lost) in counts:
            c = out.setdefault(klass, [0, 0, 0])
            c[0] += 1
            c[1] += received
            c[2] += lost
        return {k: SubscriberCounts(*v) for k, v in out.items()}
