"""mocaplab's whole exception tree, in one place, and text made one line (an error or a log record
is never two lines).

Every error mocaplab raises on purpose is a :class:`MocapError`; a command turns one into a
single line and an exit status, a service logs it and lives on. Bad argument values raise plain
``ValueError``. The tree, by the layer that raises each::

    MocapError
    ├── ConfigError                      a lab file or a command-line setting; names the key
    ├── DataFileError                    a data file; names the file, sheet and cell
    │   ├── WorkbookError, C3DError, TrialError
    │   └── ReferencePopulationError
    ├── GaitError, KineticsError         a trial's events or kinetics cannot be had
    ├── SchedulerLost                    the Dask scheduler went away
    ├── ProtocolError, DeviceError, DeviceReset       the Combined API
    ├── TransportError                   the link to a tracker
    │   ├── ConnectError, TransportTimeout
    ├── QtmLost                          QTM stopped answering
    ├── BusError                         a bus message or socket
    │   └── ControlTimeout
    ├── RequestError, RequestRefused, BadMessage      control requests and replies
    │   └── NotStill (a RequestError)    a landmark's capture the pointer did not rest for
    ├── MessageError                     a browser's message to the dashboard
    └── Refused                          the simulated device's ERRORxx answer
"""

from __future__ import annotations

import re


class MocapError(Exception):
    """Base of every error mocaplab raises on purpose. Bad argument values raise ``ValueError``."""


class ConfigError(MocapError):
    """A lab configuration file (or a command-line setting) is wrong; the message names the key."""


# --- data files (processing) ------------------------------------------------------------------

class DataFileError(MocapError):
    """A data file cannot be read or written; the message names the file and, where known, the
    sheet, column or cell at fault."""

    def __init__(self, message: str, *, path: str | None = None, sheet: str | None = None,
                 cell: str | None = None) -> None:
        where = ", ".join(
            part for part in (
                path and one_line(path),
                sheet and f"sheet {sheet!r}",
                cell and f"cell {cell}",
            ) if part
        )
        super().__init__(f"{where}: {message}" if where else message)
        self.path = path
        self.sheet = sheet
        self.cell = cell
        self.reason = message


class WorkbookError(DataFileError):
    """A workbook (``.xlsx``, ``.xls``, the paper's ``.csv``) cannot be read or written."""


class C3DError(DataFileError):
    """A C3D file cannot be read or written."""


class TrialError(DataFileError):
    """One trial of a workbook cannot be processed; the other trials of the subject still are."""


class ReferencePopulationError(DataFileError):
    """A reference file, or the results it is built from, cannot be used."""


# --- the analysis (processing) ----------------------------------------------------------------

class GaitError(MocapError, ValueError):
    """The trajectories cannot give gait events (no progression, no data)."""


class KineticsError(MocapError, ValueError):
    """A trial's kinetics cannot be computed; the message says why in one line."""


class SchedulerLost(MocapError):
    """The cluster's scheduler went away mid-batch."""


# --- the tracker (acquisition protocol and tracker) -------------------------------------------

class ProtocolError(MocapError):
    """Bytes that are not a valid Combined API message; ``offset`` is the byte at fault."""

    def __init__(self, message: str, *, offset: int | None = None) -> None:
        super().__init__(message if offset is None else f"byte {offset}: {message}")
        self.offset = offset
        self.reason = message


class DeviceError(MocapError):
    """The device answered ``ERRORxx``: ``code`` and its documented ``meaning`` (the protocol's
    table of codes gives it)."""

    def __init__(self, code: int, command: str = "", meaning: str = "unknown error code") -> None:
        self.code = code
        self.meaning = meaning
        self.command = command
        where = f" to {command!r}" if command else ""
        super().__init__(f"device error {code:02X}{where}: {self.meaning}")


class DeviceReset(MocapError):
    """The device sent ``RESET`` in place of a reply: it rebooted or was reset."""


class TransportError(MocapError):
    """The link to the tracker failed (open, read, write, lost connection)."""


class ConnectError(TransportError):
    """The tracker's address is right but nothing answers there yet (a refused connection, a
    serial device that is not plugged in): what a daemon started before its tracker waits out."""


class TransportTimeout(TransportError, TimeoutError):
    """No (complete) reply within the timeout."""


class QtmLost(MocapError):
    """QTM stopped answering or sending frames."""


# --- the bus and the control socket (acquisition bus and services) ----------------------------

class BusError(MocapError):
    """A frame-bus message that cannot be sent or decoded, or a bus socket that cannot be set up."""


class ControlTimeout(BusError, TimeoutError):
    """No reply from the daemon's control socket within the client's timeout."""


class RequestRefused(MocapError):
    """The daemon refused a request; the message is its one-line reason."""


class RequestError(MocapError, ValueError):
    """A request that cannot be carried out; the message says why, in one line."""


class NotStill(RequestError):
    """A landmark's capture in which the pointer's tip did not rest for half the window: a
    longer window may still give it."""


class BadMessage(MocapError, ValueError):
    """A reply, event or status that does not hold what its declaration says."""


class MessageError(MocapError, ValueError):
    """A browser message the dashboard refuses; the text says why, in one line."""


# --- the simulator ----------------------------------------------------------------------------

class Refused(MocapError):
    """A command the device answers with ``ERROR<code>``."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


_UNPRINTABLE = re.compile(r"[^\S ]|[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def one_line(text: object) -> str:
    """``text`` on one line: line breaks, tabs and other control characters as their Python
    escapes (a folder named ``S01\\nX`` is shown as ``S01\\nX``, not as two lines of a log)."""
    return _UNPRINTABLE.sub(lambda m: repr(m.group())[1:-1], str(text))


# bidirectional embeddings, overrides and isolates: shown, they reorder what follows them
_BIDI = re.compile("[\u202a-\u202e\u2066-\u2069]")


def shown(text: object) -> str:
    """``text`` as a page or a report shows what a file or a browser said: on one line
    (:func:`one_line`: control characters as their escapes) and with no bidirectional control
    left to reorder what follows (as its ``\\u`` escape)."""
    return _BIDI.sub(lambda m: f"\\u{ord(m.group()):04x}", one_line(text))
