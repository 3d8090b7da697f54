"""When a polling driver sends its next BX: paced by the frames, not as fast as it can.

A tracker answers BX with its newest frame, so a poll sent before the next frame exists is
answered with the one already delivered: wasted on the link, on the device and in the driver.
Polled a quarter period apart (the rule before this module), the simulator's 100 Hz tracker was
asked 3.8 times for each new frame over loop://, 4.2 times over TCP. The pacing aims each poll
just after the next frame exists:

- after a poll that brought its frame only when asked for again (the poll before came too
  early), the frame appeared between those two polls, a tenth of a period apart: the schedule
  is anchored there, the next poll one period after the one that found it, which finds the
  next frame at once, at most a tenth of a period after it appeared;
- after a poll that found its frame at once (it may have been waiting since an unknown
  moment), the next is due one period after this one was due, less a fiftieth: the schedule
  walks earlier, frame by frame, until a poll comes too early and anchors it again, so it stays
  at most a tenth of a period behind the frames whatever the drift between the device's clock
  and the host's. It advances from when each poll was due, not from when it went: how late a
  sleep wakes up never adds up from frame to frame (it would drift past a frame, and BX
  would never give that frame);
- the first frame, and one found by a poll that went more than a tenth of a period after it
  was due (a stalled host), may have been waiting up to a period: the next poll goes half a
  period after, early, and the retries a tenth apart find where the frames now fall;
- after a poll answered with an old frame, the next goes a tenth of a period later.

All of it rests on the period the device declares (``GET Param.Tracking.Frame Frequency``). A
poll on schedule that finds frames skipped says the frames come faster than that (a device
that misstates its rate, the simulator replaying faster than its trial's rate): the pacing is
then off until the link is rebuilt, and the driver polls as it did before it, again at once
after a new frame and a quarter period after an old one, which keeps up at any rate.

The pacing holds only times; the driver's clock (injectable, for tests) gives them.
"""

from __future__ import annotations

RETRY = 0.1            # of a period: after a poll too early, the next one this much later
LEAD_RETRIED = 0.0     # of a period: a frame found by a retry; the next one period on
LEAD_FOUND = 0.02      # of a period: a frame found at once; the next aimed this much sooner
LEAD_UNKNOWN = 0.5     # of a period: where the frames fall is not known; the next aimed early
UNPACED_RETRY = 0.25   # of a period: the pacing off, a poll too early is tried again this later


class PollPacing:
    """The next poll's time (``due_ns``, None: at once), on the driver's monotonic clock."""

    def __init__(self) -> None:
        self.due_ns: int | None = None
        self._retried = False
        self.off = False               # frames came faster than the declared rate

    def wait_s(self, now_ns: int) -> float:
        """How long to wait before the next poll (0: send it now)."""
        return 0.0 if self.due_ns is None else max(0.0, (self.due_ns - now_ns) / 1e9)

    def found(self, sent_ns: int, rate_hz: float, skipped: bool = False) -> None:
        """The poll sent at ``sent_ns`` brought a new frame (``skipped``: and the frames
        between it and the one before were never seen)."""
        period = 1e9 / rate_hz
        due = self.due_ns
        on_time = due is not None and sent_ns - due <= RETRY * period
        if self.off or (skipped and on_time):
            self.off, self.due_ns, self._retried = True, None, False
            return
        if self._retried:
            self.due_ns = sent_ns + round((1.0 - LEAD_RETRIED) * period)
        elif due is not None and on_time:
            self.due_ns = due + round((1.0 - LEAD_FOUND) * period)
        else:                                   # the first frame, or a stalled host
            self.due_ns = sent_ns + round((1.0 - LEAD_UNKNOWN) * period)
        self._retried = False

    def too_early(self, now_ns: int, rate_hz: float) -> None:
        """The poll was answered with a frame already delivered."""
        self.due_ns = now_ns + round((UNPACED_RETRY if self.off else RETRY) * 1e9 / rate_hz)
        self._retried = True

    def reset(self) -> None:
        """The link was rebuilt: the next poll at once, paced again."""
        self.due_ns, self._retried, self.off = None, False, False
