"""The default addresses (everything listens on loopback unless told otherwise), and the one
answer to "is this loopback", for a host and for a ZeroMQ endpoint alike."""

from __future__ import annotations

import ipaddress
from urllib.parse import urlsplit

LOOPBACK = "127.0.0.1"
QTM_PORT = 22223                              # Qualisys QTM's real-time protocol (its default)
TRACKER_PORT = 8765                           # the simulator's TCP port, and tcp:// trackers' default
BUS_ENDPOINT = f"tcp://{LOOPBACK}:5555"       # the daemon's frames, status and events (PUB)
CONTROL_ENDPOINT = f"tcp://{LOOPBACK}:5556"   # the daemon's control requests (REP)
ANGLES_ENDPOINT = f"tcp://{LOOPBACK}:5557"    # the monitor's joint angles (PUB)
LOOPBACK_ANY = f"tcp://{LOOPBACK}:*"          # an ephemeral loopback port (tests, the demo's chain)
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")   # what a browser may call this host by


def is_loopback_host(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine only: ``localhost``, 127.0.0.0/8
    or ``::1``. A wildcard (``0.0.0.0``, ``::``) or any other address is not."""
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def is_loopback(endpoint: str) -> bool:
    """Whether a ``tcp://host:port`` endpoint (or ``ipc://``/``inproc://``) stays on this host."""
    parts = urlsplit(endpoint)
    if parts.scheme in ("ipc", "inproc"):
        return True
    return is_loopback_host(parts.hostname or "")
