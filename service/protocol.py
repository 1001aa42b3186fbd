"""Connection limits of ``highwayllm serve``: request-head size and header count, and timeouts
for slow heads, slow bodies and idle connections.

uvicorn's httptools protocol (the one ``uvicorn[standard]`` runs) bounds none of these: a
100 MB header was read whole (35 s on 2 loaded cores, stalling every other client for
seconds), and a connection that trickled its head or body, or never sent a byte, was held
forever. :class:`GuardedHttpToolsProtocol` adds, per connection:

* a head (request line + headers) over ``max_header_bytes`` -> 431, counted as the bytes
  arrive, before the parser buffers them; more than ``max_headers`` headers -> 431;
* a head not complete ``header_timeout_s`` after it began -> 408;
* a body not complete ``body_timeout_s`` after its head -> 408 (or, when the app has
  already answered, the connection is closed);
* no request in progress for ``idle_timeout_s`` (just connected, or kept alive after a
  response) -> closed without a word (uvicorn's keep-alive timeout, now from the start).

Its own answers (these, and 400 for malformed HTTP) have the service's ``{"detail",
"code"}`` body. After one it stops parsing, half-closes and discards what the client still
sends for a moment (a lingering close), so that the client reads the answer instead of a
connection reset.
"""

from __future__ import annotations

import json
import logging
from asyncio import TimerHandle
from dataclasses import dataclass
from typing import Any, ClassVar

from uvicorn.protocols.http.httptools_impl import STATUS_LINE, HttpToolsProtocol

log = logging.getLogger(__name__)

#: After an error answer, discard the client's bytes at most this long / this many, then close.
LINGER_S = 1.0
LINGER_BYTES = 1 << 20
_HEAD_END = b"\r\n\r\n"


@dataclass(frozen=True)
class ConnectionLimits:
    """Per-connection limits (sizes in bytes, durations in seconds)."""

    max_header_bytes: int = 16 * 1024
    max_headers: int = 64
    header_timeout_s: float = 10.0
    body_timeout_s: float = 10.0
    idle_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("max_header_bytes", "max_headers", "header_timeout_s", "body_timeout_s", "idle_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"connection limit {name} must be > 0, got {getattr(self, name)}")


class _HeadRefused(Exception):
    """Raised in a parser callback to stop parsing a head that broke a limit."""


class GuardedHttpToolsProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with :class:`ConnectionLimits` (see the module docstring)."""

    limits: ClassVar[ConnectionLimits] = ConnectionLimits()

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # uvicorn types it int (its config's type); it only goes to loop.call_later, which takes a float
        self.timeout_keep_alive = self.limits.idle_timeout_s  # type: ignore[assignment]
        self._head_bytes = 0  # bytes of the current head so far
        self._tail = b""  # last bytes seen, for a head end split across reads
        self._headers_seen = 0
        self._refusal: tuple[int, str, str] | None = None  # set by a callback that stops the parser
        self._head_timer: TimerHandle | None = None
        self._body_timer: TimerHandle | None = None
        self._lingering = False
        self._discarded = 0

    # --- connection ----------------------------------------------------------------------------
    def connection_made(self, transport: Any) -> None:
        super().connection_made(transport)
        # uvicorn arms its keep-alive timer only after a response: a silent client stayed forever.
        self.timeout_keep_alive_task = self.loop.call_later(self.timeout_keep_alive, self.timeout_keep_alive_handler)

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_timers()
        self._unset_keepalive_if_required()  # also the lingering close
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        if self._lingering:
            self._discard(data)
            return
        if self._body_timer is None:  # reading a head (or bytes between requests)
            self._arm_head_timer()
            if self._head_overflows(data):
                self._refuse(431, f"request head larger than {self.limits.max_header_bytes} bytes",
                             "request_header_fields_too_large")
                return
        super().data_received(data)

    def _head_overflows(self, data: bytes) -> bool:
        """Add the head's bytes in ``data`` (up to the blank line that ends it) to the count."""
        probe = self._tail + data
        end = probe.find(_HEAD_END)
        self._head_bytes += len(data) if end < 0 else max(0, end + len(_HEAD_END) - len(self._tail))
        self._tail = probe[-(len(_HEAD_END) - 1):]
        return self._head_bytes > self.limits.max_header_bytes

    # --- parser callbacks ------------------------------------------------------------------------
    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._headers_seen = 0
        self._arm_head_timer()  # a pipelined head that began inside an earlier read

    def on_header(self, name: bytes, value: bytes) -> None:
        self._headers_seen += 1
        if self._headers_seen > self.limits.max_headers:
            self._refusal = (431, f"more than {self.limits.max_headers} request headers",
                             "request_header_fields_too_large")
            raise _HeadRefused
        super().on_header(name, value)

    def on_headers_complete(self) -> None:
        self._head_bytes, self._tail = 0, b""
        self._cancel(self._head_timer)
        self._head_timer = None
        self._body_timer = self.loop.call_later(self.limits.body_timeout_s, self._body_timed_out)
        super().on_headers_complete()

    def on_message_complete(self) -> None:
        self._cancel(self._body_timer)
        self._body_timer = None
        super().on_message_complete()

    def send_400_response(self, msg: str) -> None:
        """uvicorn calls this for any parser error, a limit of :meth:`on_header` included."""
        self._refuse(*(self._refusal or (400, "malformed HTTP request", "bad_request")))

    # --- timers ---------------------------------------------------------------------------------------
    def _arm_head_timer(self) -> None:
        if self._head_timer is None:
            self._head_timer = self.loop.call_later(self.limits.header_timeout_s, self._head_timed_out)

    def _head_timed_out(self) -> None:
        self._head_timer = None
        if self.cycle is not None and not self.cycle.response_complete:
            self.cycle.keep_alive = False  # a pipelined head behind a running request: close after it
            return
        self._refuse(408, f"request head not received within {self.limits.header_timeout_s:g} s", "request_timeout")

    def _body_timed_out(self) -> None:
        self._body_timer = None
        cycle = self.cycle
        if cycle is not None and cycle.response_started:  # the app answered without the whole body
            if cycle.response_complete:
                self.transport.close()
            else:
                cycle.keep_alive = False
            return
        self._refuse(408, f"request body not received within {self.limits.body_timeout_s:g} s", "request_timeout")

    @staticmethod
    def _cancel(timer: TimerHandle | None) -> None:
        if timer is not None:
            timer.cancel()

    def _cancel_timers(self) -> None:
        for timer in (self._head_timer, self._body_timer):
            self._cancel(timer)
        self._head_timer = self._body_timer = None

    # --- refusing ---------------------------------------------------------------------------------------
    def _refuse(self, status: int, detail: str, code: str) -> None:
        """Answer ``status`` with ``{detail, code}``, then close after a lingering moment."""
        if self._lingering or self.transport.is_closing():
            return
        log.info("refused a request from %s: %s", self.client[0] if self.client else "?", detail)
        cycle = self.cycle
        if cycle is not None and not cycle.response_complete:
            # The app waits for a body that will not come: it reads a disconnect and sends nothing.
            cycle.disconnected = True
            cycle.message_event.set()
        body = json.dumps({"detail": detail, "code": code}).encode()
        content = [STATUS_LINE[status]]
        for name, value in self.server_state.default_headers:
            content.extend([name, b": ", value, b"\r\n"])
        content.extend([b"content-type: application/json\r\n",
                        b"content-length: " + str(len(body)).encode() + b"\r\n",
                        b"connection: close\r\n\r\n", body])
        self.transport.write(b"".join(content))
        self._linger()

    def _linger(self) -> None:
        # Closing with unread input makes the kernel send a reset, which can destroy the answer
        # before the client reads it: half-close, drain for a moment, then close.
        self._lingering = True
        self._cancel_timers()
        self._unset_keepalive_if_required()
        self.flow.resume_reading()
        if self.transport.can_write_eof():
            self.transport.write_eof()
        self.timeout_keep_alive_task = self.loop.call_later(LINGER_S, self.transport.close)

    def _discard(self, data: bytes) -> None:
        self._discarded += len(data)
        if self._discarded > LINGER_BYTES:
            self.transport.close()


def guarded_protocol(limits: ConnectionLimits) -> type[GuardedHttpToolsProtocol]:
    """The protocol class to give ``uvicorn.run(http=...)`` for ``limits``."""
    return type("GuardedHttpToolsProtocol", (GuardedHttpToolsProtocol,), {"limits": limits})
