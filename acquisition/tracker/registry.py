"""Trackers by address (docs/qtm.md): the backend an address's scheme names.

``qtm://HOST[:PORT]`` is Qualisys QTM (:mod:`.qtm`); any other address is an NDI tracker over
the transport it names (``tcp://``, a serial port, ``loop://``). A third party adds a backend
with an entry point in the group ``mocaplab.trackers``: its name the scheme, its object a class
implementing :class:`.backend.TrackerBackend` and an ``open(url, settings, wait=...)`` class
method, as python-can lets packages add interfaces.
"""

from __future__ import annotations

from importlib.metadata import entry_points

from mocaplab.shared.errors import MocapError

TRACKER_GROUP = "mocaplab.trackers"


def tracker_class(url: str):
    """The class that opens ``url``."""
    scheme, sep, _ = url.partition("://")
    if sep:
        found = [e for e in entry_points(group=TRACKER_GROUP) if e.name == scheme.lower()]
        if found:
            try:
                return found[0].load()
            except (ImportError, AttributeError) as exc:
                raise MocapError(f"{url}: the {scheme} tracker cannot be loaded ({exc})") from None
    from .driver import Tracker

    return Tracker


def open_tracker(url: str, settings, *, wait: bool = False):
    """A tracker of the backend ``url`` names (see the module's doc)."""
    return tracker_class(url).open(url, settings, wait=wait)
