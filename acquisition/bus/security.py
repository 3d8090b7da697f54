"""Who may talk on the bus: loopback by default, CURVE keys (made by ``mocaplab keys``) that
authenticate as well as encrypt off loopback, or an explicit ``insecure=True`` (docs/bus.md).
"""

from __future__ import annotations

import logging
import re
import threading
from dataclasses import dataclass
from pathlib import Path

import zmq

from mocaplab.shared.addresses import is_loopback
from mocaplab.shared.errors import BusError

log = logging.getLogger(__name__)


AUTHORIZED = "authorized"        # the keys folder's list of admitted clients' public keys
CLIENT_NAME_RE = re.compile(r"[a-z][a-z0-9_-]{0,31}")


@dataclass(frozen=True)
class Curve:
    """CURVE keys: this side's key pair; for a client, the server's public key; for a server,
    the folder of the client public keys it admits (``authorized``: every other client is
    refused by the authenticator, so the keys authenticate, not only encrypt)."""

    public: bytes
    secret: bytes
    server_public: bytes | None = None
    authorized: Path | None = None

    @classmethod
    def load(cls, secret_file: Path, server_public_file: Path | None = None) -> "Curve":
        import zmq.auth

        try:
            public, secret = zmq.auth.load_certificate(str(secret_file))
            server = zmq.auth.load_certificate(str(server_public_file))[0] \
                if server_public_file else None
        except (OSError, ValueError) as exc:
            raise BusError(f"cannot load CURVE keys: {exc}") from None
        if secret is None:
            raise BusError(f"{secret_file}: holds no secret key")
        return cls(public, secret, server)

    @classmethod
    def server(cls, folder: Path) -> "Curve":
        """The daemon's side of a keys folder: its key pair and the admitted clients."""
        curve = cls.load(folder / "server.key_secret")
        return cls(curve.public, curve.secret, None, folder / AUTHORIZED)

    @classmethod
    def client(cls, folder: Path, name: str = "client") -> "Curve":
        """A client's side of a keys folder: its own key pair and the server's public key."""
        check_client_name(name)
        return cls.load(folder / f"{name}.key_secret", folder / "server.key")


def check_client_name(name: str) -> str:
    if CLIENT_NAME_RE.fullmatch(name) is None or name == "server":
        raise BusError(f"client name {name!r} is not 1 to 32 lower-case letters, digits, _ or -, "
                       f"starting with a letter (and not 'server')")
    return name


def make_keys(folder: Path) -> tuple[Path, Path]:
    """A server and a client key pair (``*.key`` public, ``*.key_secret`` secret) in ``folder``;
    the client is admitted (its public key in ``folder/authorized``)."""
    import zmq.auth

    folder.mkdir(parents=True, exist_ok=True)
    server = Path(zmq.auth.create_certificates(str(folder), "server")[1])
    server.chmod(0o600)
    return server, add_client(folder, "client")


def add_client(folder: Path, name: str) -> Path:
    """A new client key pair in ``folder``, admitted: its public key is copied into
    ``folder/authorized``. Returns the secret key file (to hand to that client, 0600)."""
    import zmq.auth

    check_client_name(name)
    if (folder / f"{name}.key_secret").exists():
        raise BusError(f"{folder} already holds keys for client {name!r}")
    secret = Path(zmq.auth.create_certificates(str(folder), name)[1])
    secret.chmod(0o600)
    admitted = folder / AUTHORIZED
    admitted.mkdir(exist_ok=True)
    (admitted / f"{name}.key").write_bytes((folder / f"{name}.key").read_bytes())
    (admitted / f"{name}.key").chmod(0o644)
    return secret


def revoke_client(folder: Path, name: str) -> None:
    """Stop admitting client ``name`` (its keys stay, its public key leaves ``authorized``);
    a running daemon reads the folder anew within a second."""
    check_client_name(name)
    entry = folder / AUTHORIZED / f"{name}.key"
    if not entry.exists():
        raise BusError(f"client {name!r} is not admitted in {folder / AUTHORIZED}")
    entry.unlink()


def admitted_clients(folder: Path) -> list[str]:
    return sorted(p.stem for p in (folder / AUTHORIZED).glob("*.key"))


class Authenticator:
    """ZeroMQ's ZAP handler for a context whose sockets serve with CURVE: it admits exactly
    the client public keys in ``curve.authorized``, read anew every ``reload_s`` (so a revoked
    client is refused from then on), and refuses every other client."""

    def __init__(self, context: zmq.Context, curve: Curve, *, reload_s: float = 1.0) -> None:
        from zmq.auth.thread import ThreadAuthenticator

        if curve.authorized is None:
            raise BusError("a CURVE server needs the folder of the client keys it admits")
        self.folder = curve.authorized
        self.reload_s = reload_s
        self._auth = ThreadAuthenticator(context)
        self._auth.start()
        self._loaded: tuple[str, ...] | None = None
        self._stop = threading.Event()
        self.reload()
        self._thread = threading.Thread(target=self._watch, name="zap-reload", daemon=True)
        self._thread.start()

    def reload(self) -> None:
        keys = tuple(sorted(p.name for p in self.folder.glob("*.key"))) \
            if self.folder.is_dir() else ()
        if keys != self._loaded:
            if keys:
                self._auth.configure_curve(domain="*", location=str(self.folder))
            else:
                self._auth.certs = {}         # nobody is admitted
                log.warning("CURVE: no client key in %s: every client is refused (mocaplab "
                            "keys DIR --add-client NAME admits one)", self.folder)
            self._loaded = keys
            log.info("CURVE: %d client key(s) admitted from %s", len(keys), self.folder)

    def _watch(self) -> None:
        while not self._stop.wait(self.reload_s):
            self.reload()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self._auth.stop()


def check_endpoint(endpoint: str, curve: Curve | None, insecure: bool) -> None:
    """Refuse an address off this host unless CURVE keys or an explicit insecure flag allow it."""
    if curve is None and not is_loopback(endpoint) and not insecure:
        raise BusError(f"{endpoint} is not a loopback address: use CURVE keys "
                       f"(mocaplab keys) or, knowingly, --insecure")


def secure(sock: zmq.Socket, endpoint: str, curve: Curve | None, insecure: bool,
           server: bool) -> None:
    if curve is not None:
        sock.curve_secretkey = curve.secret
        sock.curve_publickey = curve.public
        if server:
            sock.curve_server = True
        else:
            if curve.server_public is None:
                raise BusError("a CURVE client needs the server's public key")
            sock.curve_serverkey = curve.server_public
    elif not is_loopback(endpoint):
        check_endpoint(endpoint, curve, insecure)
        log.warning("%s: frames travel unencrypted to anyone on that network (--insecure)",
                    endpoint)
