"""The dashboard's gate: which HTTP requests it answers, and with what (docs/dashboard.md,
Safety). Refusals come before anything is parsed that could fail; the page's files are a fixed
list, read from the package, and off loopback the page names them with the token."""

from __future__ import annotations

import hmac
import re
import secrets
from collections.abc import Callable
from urllib.parse import parse_qs

from mocaplab.shared.addresses import LOOPBACK_NAMES, is_loopback_host

WILDCARD_HOSTS = ("0.0.0.0", "::", "")
_HOST_NAME = re.compile(r"\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]{1,253}")
_PAGE_REF = re.compile(rb'(="/static/[A-Za-z0-9_.-]+)"')

PAGE_FILES = {           # what the page is made of, shipped in acquisition/services/dashboard/static
    "/": ("index.html", "text/html; charset=utf-8"),
    "/static/dashboard.js": ("dashboard.js", "text/javascript; charset=utf-8"),
    "/static/dashboard.css": ("dashboard.css", "text/css; charset=utf-8"),
    "/static/uPlot.iife.min.js": ("uPlot.iife.min.js", "text/javascript; charset=utf-8"),
    "/static/uPlot.min.css": ("uPlot.min.css", "text/css; charset=utf-8"),
    "/static/uPlot-LICENSE.txt": ("uPlot-LICENSE.txt", "text/plain; charset=utf-8"),
    "/static/icon.svg": ("icon.svg", "image/svg+xml"),
}


def url_host(host: str) -> str:
    """A host as it stands in a URL: an IPv6 address in brackets."""
    return f"[{host}]" if ":" in host else host


class PageGate:
    """``process_request`` of the dashboard's server: ``host`` it listens on, ``port()`` the
    port it bound, and the ``token`` every request must carry: the one given, else none on
    loopback and a fresh one on any other address."""

    def __init__(self, host: str, port: Callable[[], int], token: str | None = None) -> None:
        self.host, self.port = host, port
        self.loopback = is_loopback_host(host)
        self.token = token if token is not None else (None if self.loopback
                                                       else secrets.token_urlsafe(24))

    def allowed(self, connection, request):
        """The page and its files over plain HTTP; for ``/ws``, refuse before the handshake.
        Refusals come first and parse nothing that can fail: the method (GET, or HEAD for the
        files), the path (a fixed list), the token (constant-time), then ``Host`` and
        ``Origin`` compared as strings with what a browser sends for this dashboard."""
        path, _, query = request.path.partition("?")
        if request.method not in ("GET", "HEAD") or (request.method == "HEAD" and path == "/ws"):
            response = connection.respond(405, "only GET (and HEAD for the page's files)\n")
            response.headers["Allow"] = "GET, HEAD"
            return response
        if path not in PAGE_FILES and path != "/ws":
            return connection.respond(404, "not here: the page is /, the feed /ws\n")
        if self.token is not None and not self.has_token(query):
            return connection.respond(403, "a token is needed (printed when the dashboard "
                                           "started)\n")
        hosts, given = request.headers.get_all("Host"), request.headers.get_all("Origin")
        if len(hosts) > 1 or len(given) > 1:      # which one would count? neither
            return connection.respond(400, "a request with more than one Host or Origin header "
                                           "is refused\n")
        host = hosts[0] if hosts else None
        origins = self.origins(host)
        if host is None or f"http://{host}" not in origins:
            return connection.respond(403, "a request for another host name is refused\n")
        origin = given[0] if given else None
        if origin is not None and origin not in origins:
            return connection.respond(403, "a request from another site is refused\n")
        if path in PAGE_FILES:
            return self.file(path, head=request.method == "HEAD")
        return None

    def has_token(self, query: str) -> bool:
        """The token in the address (``?token=``), compared in constant time; parsing a query
        string cannot fail (a malformed one holds no token)."""
        given = parse_qs(query, max_num_fields=8).get("token", [""])[0] \
            if len(query) < 1024 and query.count("&") < 8 else ""
        return self.token is not None and hmac.compare_digest(given.encode(), self.token.encode())

    def file(self, path: str, *, head: bool = False):
        """A file of the page (a fixed list: no path from a request reaches the file system);
        with ``head``, its headers alone. Off loopback the page's own references carry the
        token, so no cookie is needed (one would be sent to every service of the host)."""
        from importlib import resources

        from websockets.datastructures import Headers
        from websockets.http11 import Response

        name, kind = PAGE_FILES[path]
        body = resources.files(__package__).joinpath("static", name).read_bytes()
        if self.token is not None and path == "/":
            token = self.token.encode()
            body = _PAGE_REF.sub(lambda m: m.group(1) + b"?token=" + token + b'"', body)
        # CSP host sources cannot name an IPv6 literal: those origins are 'self' alone
        own = " ".join(f"ws://{o.removeprefix('http://')}" for o in sorted(self.origins())
                       if "[" not in o)
        headers = Headers({
            "Content-Type": kind, "Content-Length": str(len(body)),
            "Cache-Control": "no-store", "X-Content-Type-Options": "nosniff",
            "Referrer-Policy": "no-referrer",
            "Content-Security-Policy": f"default-src 'self'; connect-src 'self' {own}; "
                                       f"style-src 'self' 'unsafe-inline'; frame-ancestors 'none'",
        })
        return Response(200, "OK", headers, b"" if head else body)

    def origins(self, host: str | None = None) -> set[str]:
        """The origins of the pages the dashboard serves itself (``http://HOST:PORT``), the only
        ones accepted. On loopback, the loopback names (a page of another name that resolves
        to loopback is refused: DNS rebinding); on one address, that address; listening on
        every address (``0.0.0.0``, ``::``), the address the browser used (its ``Host``, when
        that is a host name or address and this port: the token guards the rest)."""
        port = self.port()
        if self.loopback:
            hosts: tuple[str, ...] = tuple(dict.fromkeys((*LOOPBACK_NAMES, self.host)))
        elif self.host in WILDCARD_HOSTS:
            name = host.rpartition(":")[0] if host and host.endswith(f":{port}") else ""
            hosts = (name.strip("[]"),) if _HOST_NAME.fullmatch(name) else ()
        else:
            hosts = (self.host,)
        return {f"http://{url_host(h)}:{port}" for h in hosts}

