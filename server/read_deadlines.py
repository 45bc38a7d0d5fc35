"""Read deadlines: a client that sends its request slowly (slowloris) loses its connection.

Two layers, because uvicorn hands a request to the app only once its headers are complete:

- `header_deadline_protocol` (uvicorn's protocol layer, passed as ``uvicorn.run(http=...)``): a
  connection whose request headers are not complete ``header_timeout_s`` after it opened (or after the
  first byte of its next keep-alive request) is closed, with a 408 when it had sent part of a
  request. It also closes a connection whose response went out while its request body was still
  arriving (a refusal the app sent before reading the body) when that body does not end within
  ``drain_timeout_s``: uvicorn would otherwise discard its bytes as they trickle in, forever.
- `BodyDeadlineMiddleware` (ASGI): a request body must arrive within ``timeout_s``, extended by one
  second for every ``min_rate_bytes_s`` bytes received (Apache mod_reqtimeout's ``body=…,MinRate=…``:
  a large upload on a decent link is never cut, a body at 5 B/s is), and must not stall for
  ``idle_timeout_s``. When either runs out the app receives ``http.disconnect`` (what it gets when a
  client goes away, so it cleans up as it would then: the upload route removes its staging folder),
  its own response is dropped and the client gets **408** with ``Connection: close``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

log = logging.getLogger(__name__)

_DISCONNECT: Message = {"type": "http.disconnect"}


class _HeaderDeadlineProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with a deadline on request headers (see the module docstring)."""

    header_timeout_s: float = 10.0
    drain_timeout_s: float = 60.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._deadline_timer: asyncio.TimerHandle | None = None
        self._in_headers = False  # a request has begun and its headers are not complete

    def _arm(self, seconds: float, reason: str) -> None:
        self._disarm()
        self._deadline_timer = self.loop.call_later(seconds, self._expire, reason)

    def _arm_headers(self) -> None:
        self._arm(self.header_timeout_s, f"request headers not complete within {self.header_timeout_s:g} s")

    def _disarm(self) -> None:
        if self._deadline_timer is not None:
            self._deadline_timer.cancel()
            self._deadline_timer = None

    def _expire(self, reason: str) -> None:
        self._deadline_timer = None
        if self.transport is None or self.transport.is_closing():
            return
        log.info("closing the connection of %s: %s", _peer(self.client), reason)
        no_response_in_progress = self.cycle is None or self.cycle.response_complete
        if self._in_headers and no_response_in_progress:
            body = json.dumps({"detail": reason}).encode()
            self.transport.write(
                b"HTTP/1.1 408 Request Timeout\r\ncontent-type: application/json\r\n"
                b"content-length: %d\r\nconnection: close\r\n\r\n%s" % (len(body), body)
            )
        self.transport.close()

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_headers()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._in_headers = True
        if self._deadline_timer is None:  # the next request on a kept-alive connection
            self._arm_headers()

    def on_headers_complete(self) -> None:
        self._disarm()
        self._in_headers = False
        super().on_headers_complete()

    def on_message_complete(self) -> None:
        super().on_message_complete()
        if self.cycle is not None and self.cycle.response_complete:
            self._disarm()  # the drain deadline: the unread body has ended

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if self.cycle is not None and self.cycle.more_body and not self.transport.is_closing():
            self._arm(
                self.drain_timeout_s,
                f"request body still arriving {self.drain_timeout_s:g} s after the response",
            )

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)


def header_deadline_protocol(header_timeout_s: float, drain_timeout_s: float) -> type[HttpToolsProtocol]:
    """uvicorn's httptools HTTP protocol class with these deadlines (seconds), for ``uvicorn.run(http=...)``:
    request headers complete within `header_timeout_s`; a body still arriving after the response
    (which the app sent without reading it) ends within `drain_timeout_s`."""

    class HeaderDeadlineProtocol(_HeaderDeadlineProtocol):
        pass

    HeaderDeadlineProtocol.header_timeout_s = float(header_timeout_s)
    HeaderDeadlineProtocol.drain_timeout_s = float(drain_timeout_s)
    return HeaderDeadlineProtocol


def _peer(client: tuple[str, int] | None) -> str:
    return f"{client[0]}:{client[1]}" if client else "a client"


class _BodyWatch:
    """The body deadline of one request: wraps its receive and send (see BodyDeadlineMiddleware)."""

    def __init__(self, timeout_s: float, min_rate_bytes_s: float, idle_timeout_s: float) -> None:
        self.timeout_s, self.min_rate, self.idle_timeout_s = timeout_s, min_rate_bytes_s, idle_timeout_s
        self.started_s = time.monotonic()  # the app is called when the headers are complete
        self.received = 0
        self.complete = False
        self.expired: str | None = None
        """Why the body was cut (None while it was not)."""
        self.response_started = False

    def _remaining_s(self) -> float:
        allowance = self.received / self.min_rate if self.min_rate > 0 else 0.0
        return self.started_s + self.timeout_s + allowance - time.monotonic()

    async def receive(self, receive: Receive) -> Message:
        if self.expired is not None:
            return _DISCONNECT
        if self.complete:
            return await receive()  # e.g. a streaming response waiting for the disconnect
        remaining = self._remaining_s()
        wait = min(remaining, self.idle_timeout_s)
        if wait > 0:
            try:
                async with asyncio.timeout(wait):
                    message = await receive()
            except TimeoutError:
                pass
            else:
                if message["type"] == "http.request":
                    self.received += len(message.get("body", b""))
                    self.complete = not message.get("more_body", False)
                return message
        if remaining <= self.idle_timeout_s:
            per = f" + 1 s per {self.min_rate:g} bytes received" if self.min_rate > 0 else ""
            self.expired = f"request body not complete within its deadline ({self.timeout_s:g} s{per})"
        else:
            self.expired = f"no request body bytes for {self.idle_timeout_s:g} s"
        return _DISCONNECT

    async def send(self, send: Send, message: Message) -> None:
        if self.expired is not None:
            return  # the app's answer to the disconnect; the client gets the 408 instead
        if message["type"] == "http.response.start":
            self.response_started = True
        await send(message)


class BodyDeadlineMiddleware:
    """ASGI middleware cutting request bodies that arrive too slowly (see the module docstring).

    ``timeout_s``: seconds for the whole body, extended by one per ``min_rate_bytes_s`` bytes received
    (0: no extension); ``idle_timeout_s``: longest wait for the next bytes.
    """

    def __init__(
        self, app: ASGIApp, timeout_s: float, min_rate_bytes_s: float, idle_timeout_s: float
    ) -> None:
        self.app = app
        self.timeout_s, self.min_rate, self.idle_timeout_s = timeout_s, min_rate_bytes_s, idle_timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        watch = _BodyWatch(self.timeout_s, self.min_rate, self.idle_timeout_s)

        async def watched_receive() -> Message:
            return await watch.receive(receive)

        async def watched_send(message: Message) -> None:
            await watch.send(send, message)

        try:
            await self.app(scope, watched_receive, watched_send)
        except Exception:
            if watch.expired is None:
                raise  # a real failure, not the app's reaction to the disconnect we made up
        if watch.expired is None:
            return
        log.info(
            "%s %s: %s (%d bytes received)", scope["method"], scope["path"], watch.expired, watch.received
        )
        if watch.response_started:
            return  # incomplete response: uvicorn closes the connection
        body = json.dumps({"detail": watch.expired}).encode()
        headers = [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
            (b"connection", b"close"),
        ]
        await send({"type": "http.response.start", "status": 408, "headers": headers})
        await send({"type": "http.response.body", "body": body, "more_body": False})
