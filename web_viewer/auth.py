"""Access to the viewer from other machines, and garbage from browsers (issue 15).

The panel can switch the allocator and raise alarms, so a viewer served beyond the loopback
interface asks for a token: a random one is printed at start as part of the URL
(``http://host:port/?token=...``). The page answers only a request that carries it, in the
query or in the cookie the first answer sets (``SameSite=Strict``, so the browser sends it
with the websocket upgrade of the page, and only of that page); anything else gets
``403 Forbidden``. viser has no hook for this, so the check wraps the request hook that viser
hands to ``websockets`` (:func:`guarded_server`), for the one server being built.

A websocket frame that viser cannot decode makes the connection's handler fail; websockets
logs that with a traceback. :class:`BadFrames` turns each such record into one counted line.
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import logging
import secrets
import sys
import threading
from collections.abc import Callable, Iterator
from http import HTTPStatus
from typing import Any
from urllib.parse import parse_qs

__all__ = ["COOKIE", "BadFrames", "guarded_server", "is_loopback", "new_token"]

COOKIE = "gastwin_token"
_PATCH_LOCK = threading.Lock()


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (127.0.0.0/8, ::1) or ``localhost``."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    """A fresh URL-safe access token (24 random bytes)."""
    return secrets.token_urlsafe(24)


def _token_of(request: Any) -> tuple[str | None, bool]:
    """The token a request carries, and whether it came in the query (not the cookie)."""
    query = request.path.partition("?")[2]
    given = parse_qs(query).get("token")
    if given:
        return given[0], True
    for header in request.headers.get_all("Cookie"):
        for part in header.split(";"):
            name, _, value = part.strip().partition("=")
            if name == COOKIE:
                return value, False
    return None, False


def _guard(token: str, inner: Callable | None) -> Callable:
    async def process_request(connection: Any, request: Any) -> Any:
        given, in_query = _token_of(request)
        if given is None or not hmac.compare_digest(given.encode(), token.encode()):
            return connection.respond(
                HTTPStatus.FORBIDDEN, "gastwin: open the URL with the token printed at start\n"
            )
        response: Any = inner(connection, request) if inner is not None else None
        if hasattr(response, "__await__"):
            response = await response
        if response is not None and in_query:
            response.headers["Set-Cookie"] = f"{COOKIE}={token}; Path=/; SameSite=Strict; HttpOnly"
        return response

    return process_request


@contextlib.contextmanager
def guarded_server(token: str | None) -> Iterator[None]:
    """While this is open, a websockets server that viser starts checks ``token`` (None: no
    check). viser builds its server inside its own thread; the caller holds this open until
    viser's constructor returns, which waits for that server to be listening."""
    if token is None:
        yield
        return
    import websockets.asyncio.server as ws_server

    with _PATCH_LOCK:
        original = ws_server.serve

        def serve(handler: Any, host: Any = None, port: Any = None, **kw: Any) -> Any:
            kw["process_request"] = _guard(token, kw.get("process_request"))
            return original(handler, host, port, **kw)

        ws_server.serve = serve  # type: ignore[assignment,misc]
        try:
            yield
        finally:
            ws_server.serve = original  # type: ignore[misc]


class BadFrames(logging.Filter):
    """Counts the websocket connections that failed on a frame viser could not decode and
    prints one line for each instead of the traceback websockets would log."""

    _installed: BadFrames | None = None

    def __init__(self) -> None:
        super().__init__()
        self.count = 0
        self._lock = threading.Lock()

    @classmethod
    def install(cls) -> BadFrames:
        """The one filter on the ``websockets.server`` logger (installed on first use)."""
        if cls._installed is None:
            cls._installed = cls()
            logging.getLogger("websockets.server").addFilter(cls._installed)
        return cls._installed

    def filter(self, record: logging.LogRecord) -> bool:
        """Count a failed websocket handshake and log one line for it, not its traceback."""
        if record.getMessage() != "connection handler failed":
            return True
        exc = record.exc_info[1] if record.exc_info else None
        with self._lock:
            self.count += 1
            n = self.count
        what = type(exc).__name__ if exc is not None else "error"
        print(
            f"gastwin viewer: dropped a browser connection after a malformed websocket "
            f"message ({what}; {n} so far)",
            file=sys.stderr,
            flush=True,
        )
        return False
