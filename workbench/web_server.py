"""Starting the workbench's viser server safely: the address is checked before viser starts,
and websocket connections from other web pages are refused.

**Bind check.** viser binds in a thread of its own and, when the address cannot be bound (not
an address of this machine, not resolvable), tries its next 1000 ports and gives up without
waking the thread that waits for it: ``serve --host 999.1.1.1`` hung forever. :func:`check_bind`
resolves the host as asyncio will (``getaddrinfo`` with ``AI_PASSIVE``, under a time limit) and
binds a test socket on every address it yields, raising :class:`MapleInputError` (field
``--host``) first. A port in use is not an error here: viser takes the next free one.

**Origin policy.** A browser lets any web page open a websocket to ``127.0.0.1``; it sends the
page's ``Origin`` with the upgrade request, and only the server can refuse it. By default
:class:`OriginPolicy` accepts the served ``host:port`` and the loopback aliases (``127.0.0.1``,
``localhost``, ``[::1]``) on the served port (for a wildcard bind also this machine's host
name), plus the origins the user allows (``--allow-origin``), or any (``--allow-any-origin``).
A request without ``Origin`` is not from a web page (a script, which could send any header) and
is accepted. Others get HTTP 403 on the upgrade, before any GUI message is sent.

viser 1.1 offers no hook for this: it hands ``websockets.asyncio.server.serve`` its own
``process_request`` (which serves the static files) from inside its server thread.
:func:`origin_checked_serve` replaces that one attribute while a :class:`viser.ViserServer` is
being constructed (its constructor returns once the socket is bound) and wraps viser's
``process_request`` with the policy's check; the original ``serve`` is back when the block
ends. A module lock keeps two constructions from overlapping.
"""

from __future__ import annotations

import contextlib
import http
import logging
import socket
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

from maple.errors import MapleInputError

log = logging.getLogger(__name__)

RESOLVE_TIMEOUT_S = 4.0
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
WILDCARD = ("0.0.0.0", "::", "")


def _resolve(host: str, timeout: float) -> list[tuple]:
    """``getaddrinfo(host, 0, SOCK_STREAM, AI_PASSIVE)`` in a helper thread, at most
    ``timeout`` seconds (a resolver without network can take much longer)."""
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            out["ok"] = socket.getaddrinfo(host or None, 0, type=socket.SOCK_STREAM,
                                           flags=socket.AI_PASSIVE)
        except OSError as err:
            out["err"] = err

    t = threading.Thread(target=run, name="resolve-host", daemon=True)
    t.start()
    t.join(timeout)
    if "err" in out:
        err = out["err"]
        raise MapleInputError(f"cannot resolve {host!r}: {getattr(err, 'strerror', None) or err}",
                              field="--host")
    if "ok" not in out:
        raise MapleInputError(f"cannot resolve {host!r}: no answer within {timeout:.0f} s",
                              field="--host")
    return out["ok"]


def check_bind(host: str, timeout: float = RESOLVE_TIMEOUT_S) -> list[str]:
    """Raises :class:`MapleInputError` (field ``--host``) unless every address ``host``
    resolves to can be bound on this machine (tested on port 0); returns the addresses."""
    if not isinstance(host, str) or "\x00" in host or len(host) > 253:
        raise MapleInputError(f"{host!r} is not a host name or address", field="--host")
    infos = _resolve(host, timeout)
    if not infos:
        raise MapleInputError(f"{host!r} resolves to no address", field="--host")
    addrs = []
    for family, kind, proto, _, addr in infos:
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:  # as asyncio binds it
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                s.bind((addr[0], 0, *addr[2:]))
            except OSError as err:
                raise MapleInputError(
                    f"cannot bind {addr[0]} (from {host!r}): {err.strerror or err} (is it an "
                    "address of this machine?)", field="--host") from None
        addrs.append(str(addr[0]))
    return addrs


def normalize_origin(text: str, what: str = "--allow-origin") -> str:
    """``scheme://host[:port]`` as a browser sends it (lower case, no default port, no path);
    raises :class:`MapleInputError` for anything else."""
    raw = str(text).strip()
    try:
        u = urlsplit(raw)
        port = u.port
    except ValueError as err:
        raise MapleInputError(f"{raw!r} is not an origin ({err})", field=what) from None
    if u.scheme not in ("http", "https") or not u.hostname or u.path not in ("", "/") or (
            u.query or u.fragment or u.username or u.password):
        raise MapleInputError(f"{raw!r} is not an origin: give scheme://host[:port], e.g. "
                              "http://myhost:8080", field=what)
    host = u.hostname.lower()
    if ":" in host:
        host = f"[{host}]"
    default = {"http": 80, "https": 443}[u.scheme]
    return f"{u.scheme}://{host}" + ("" if port in (None, default) else f":{port}")


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


@dataclass(frozen=True)
class OriginPolicy:
    """Which web pages may open the workbench's websocket (see the module docstring).
    ``host``: the bound address; ``allowed``: extra origins (normalised); ``allow_any``."""

    host: str = "127.0.0.1"
    allowed: tuple[str, ...] = ()
    allow_any: bool = False
    extra_hosts: tuple[str, ...] = field(default=(), compare=False)

    @classmethod
    def make(cls, host: str, allowed: Sequence[str] = (), allow_any: bool = False
             ) -> OriginPolicy:
        extra: tuple[str, ...] = ()
        if host in WILDCARD:  # reached by this machine's name too
            with contextlib.suppress(OSError):
                extra = tuple({socket.gethostname().lower(), socket.getfqdn().lower()})
        return cls(host, tuple(normalize_origin(o) for o in allowed), bool(allow_any), extra)

    def same_origins(self, port: int) -> set[str]:
        """The origins of the pages this server serves on ``port``."""
        hosts = {_url_host(self.host.lower()), *LOOPBACK_NAMES, *self.extra_hosts}
        hosts.discard("")
        out = {f"http://{h}:{port}" for h in hosts}
        if port == 80:
            out |= {f"http://{h}" for h in hosts}
        return out

    def allows(self, origin: str | None, port: int) -> bool:
        if origin is None or self.allow_any:
            return True
        try:
            o = normalize_origin(origin, "Origin")
        except MapleInputError:
            return False  # "null" (a sandboxed frame, a file:// page) or garbage
        return o in self.same_origins(port) or o in self.allowed


_PATCH_LOCK = threading.Lock()


@contextlib.contextmanager
def origin_checked_serve(policy: OriginPolicy) -> Iterator[None]:
    """While the block runs, websocket servers started through
    ``websockets.asyncio.server.serve`` (viser's server thread) refuse the upgrade requests
    ``policy`` does not allow with HTTP 403 (see the module docstring)."""
    import websockets.asyncio.server as ws_server

    with _PATCH_LOCK:
        original = ws_server.serve

        def serve(*args: Any, process_request: Any = None, **kwargs: Any) -> Any:
            return original(*args, process_request=_checked(policy, process_request),
                            **kwargs)

        ws_server.serve = serve  # type: ignore[misc,assignment]
        try:
            yield
        finally:
            ws_server.serve = original  # type: ignore[misc]


def _checked(policy: OriginPolicy, inner: Any) -> Any:
    def process_request(connection: Any, request: Any) -> Any:
        if request.headers.get("Upgrade", "").lower() == "websocket":
            origin = request.headers.get("Origin")
            port = int(connection.local_address[1])
            if not policy.allows(origin, port):
                log.warning("refused a websocket from origin %r (a page of another site); "
                            "allow it with --allow-origin %s", origin, origin)
                return connection.respond(http.HTTPStatus.FORBIDDEN,
                                          "origin not allowed (see --allow-origin)\n")
        return None if inner is None else inner(connection, request)
    return process_request


__all__ = ["OriginPolicy", "check_bind", "normalize_origin", "origin_checked_serve"]
