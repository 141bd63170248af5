"""The tablet server's HTTP side on aiohttp: a strict gate in front, the session's routes behind it.

Routes, all under ``/<token>/`` (the session's unguessable token, given to the tablet in the URL it
is told to show): ``/<token>/`` the page, ``stream.mjpg`` the live view, ``status`` the rep count
and instruction, ``loaded`` the page's report that it loaded (with ``?probe=`` the one-time probe of
``coach doctor``).

The gate (:class:`GatedHandler`, aiohttp's connection protocol with the request head checked as
it arrives, before aiohttp parses it) answers on its own, in plain text, and closes: more than
``max_connections`` open (503); a request line over ``MAX_REQUEST_LINE`` bytes (414) or headers over
``MAX_HEADER_BYTES`` in all (431); no head within ``client_timeout`` (closed); an HTTP/0.9 request
(400); a method other than GET and HEAD (405); a request body (413); ``/favicon.ico``, which browsers
ask for by themselves (404); anything without the token, or with a wrong one (403, nothing
streamed, counted and logged). What passes is an HTTP/1.0 request of the session (one request per
connection): after the session ended its routes answer 410; ``/<token>`` is redirected to
``/<token>/``; any other route is 404. Every answer says ``Cache-Control: no-store``.
"""
from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Mapping
from http import HTTPStatus
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs

from aiohttp import web
from aiohttp.http import HttpVersion10

if TYPE_CHECKING:
    from adapters.tablet import TabletServer

logger = logging.getLogger(__name__)

MAX_REQUEST_LINE = 8192
MAX_HEADER_BYTES = 8192
BOUNDARY = "frame"
REPEAT_AFTER = 0.2  # seconds before a held frame is sent again (see stream)
PAGE_ROUTES = ("", "stream.mjpg", "status", "loaded")  # below /<token>/
SERVER_NAME = "pepper-coach-tablet"
HEADERS = {"Cache-Control": "no-store", "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer",
           "Connection": "close", "Server": SERVER_NAME}
PLAIN = "text/plain; charset=utf-8"
DISCARD_S = 1.0  # after the gate's own answer, the client has this long to close its end


def plain_answer(code: int, message: str = "", extra: Mapping[str, str] | None = None) -> bytes:
    """A whole plain-text HTTP/1.0 answer, for the gate (the standard pages would echo request text)."""
    reason = HTTPStatus(code).phrase
    body = (f"{code} {reason}" + (f": {message}" if message else "") + "\n").encode("utf-8", "replace")
    headers = {"Content-Type": PLAIN, **HEADERS, "Content-Length": str(len(body)), **(extra or {})}
    head = f"HTTP/1.0 {code} {reason}\r\n" + "".join(f"{k}: {v}\r\n" for k, v in headers.items()) + "\r\n"
    return head.encode("latin-1") + body


def head_verdict(head: bytes, tablet: TabletServer, client: str) -> bytes | None:
    """The gate's own answer to a complete request head, or None to let it through."""
    line, _, rest = head.partition(b"\n")
    parts = line.decode("latin-1").split()
    if len(parts) != 3 or not parts[2].startswith("HTTP/1."):
        return plain_answer(400, "HTTP/0.9 requests are not served" if len(parts) == 2 else "bad request line")
    method, target = parts[0], parts[1]
    if method not in ("GET", "HEAD"):
        return plain_answer(405, "only GET and HEAD", {"Allow": "GET, HEAD"})
    headers = {}
    for field in rest.decode("latin-1").splitlines():
        name, _, value = field.partition(":")
        headers[name.strip().lower()] = value.strip()
    if "transfer-encoding" in headers or headers.get("content-length", "0") != "0":
        return plain_answer(413, "request bodies are not accepted")
    path = target.partition("?")[0]
    if path == "/favicon.ico":  # browsers ask for it on their own: no page there, and no intruder
        return plain_answer(404)
    first = path[1:].partition("/")[0] if path.startswith("/") else ""
    if not tablet.has_token(first):
        tablet.refuse(client)
        return plain_answer(403)
    return None


class GatedHandler(web.RequestHandler):
    """aiohttp's connection protocol with the gate in front: the head is checked as it arrives."""

    def __init__(self, manager: GatedServer, **kwargs: Any) -> None:
        super().__init__(manager, **kwargs)
        self._gate = manager
        self._head = b""
        self._passed = False
        self._counted = False
        self._timer: asyncio.TimerHandle | None = None
        self._discarding = False

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        gate = self._gate
        if gate.open_connections >= gate.tablet.max_connections or gate.tablet.stopping:
            logger.warning("tablet: %d connections open, refusing another", gate.open_connections)
            self._answer(plain_answer(503), transport)
            return
        gate.open_connections += 1
        self._counted = True
        super().connection_made(transport)
        self._timer = asyncio.get_running_loop().call_later(gate.tablet.client_timeout, self._too_slow)

    def connection_lost(self, exc: BaseException | None) -> None:
        if self._timer is not None:
            self._timer.cancel()
        if self._counted:
            self._counted = False
            self._gate.open_connections -= 1
            super().connection_lost(exc)

    def _too_slow(self) -> None:
        if not self._passed and self.transport is not None:
            logger.debug("tablet: a client sent no request within %.1f s", self._gate.tablet.client_timeout)
            self.transport.close()

    def _answer(self, data: bytes, transport: asyncio.BaseTransport | None = None) -> None:
        """Answer on the gate's own and end the connection: the answer, then our end of it; what the
        client still sends is read and dropped until it closes too (closing on unread data would
        reset the connection under the answer)."""
        transport = transport or self.transport
        self._discarding = True
        if self._timer is not None:
            self._timer.cancel()
        if transport is None:
            return
        transport.write(data)  # type: ignore[attr-defined]
        if transport.can_write_eof():  # type: ignore[attr-defined]
            transport.write_eof()  # type: ignore[attr-defined]
        self._timer = asyncio.get_running_loop().call_later(DISCARD_S, transport.close)

    def eof_received(self) -> bool | None:
        if self._discarding:
            return None  # the client is done too: close
        return super().eof_received()

    def data_received(self, data: bytes) -> None:
        if self._discarding:
            return
        if self._passed:
            super().data_received(data)
            return
        self._head += data
        line_end = self._head.find(b"\n")
        if (line_end < 0 and len(self._head) > MAX_REQUEST_LINE) or line_end + 1 > MAX_REQUEST_LINE:
            self._answer(plain_answer(414, f"request line longer than {MAX_REQUEST_LINE} bytes"))
            return
        if line_end < 0:
            return
        crlf, lf = self._head.find(b"\r\n\r\n", line_end - 1), self._head.find(b"\n\n", line_end)
        ends = [i + 4 for i in (crlf,) if i >= 0] + [i + 2 for i in (lf,) if i >= 0]
        block = (min(ends) if ends else len(self._head)) - line_end - 1  # header lines and the blank line
        if block > MAX_HEADER_BYTES:
            self._answer(plain_answer(431, f"request headers longer than {MAX_HEADER_BYTES} bytes"))
            return
        is_09 = len(self._head[:line_end].split()) == 2  # "GET /": no version, no headers follow
        if not ends and not is_09:
            return
        peer = self.transport.get_extra_info("peername") if self.transport is not None else None
        verdict = head_verdict(self._head, self._gate.tablet, peer[0] if peer else "?")
        if verdict is not None:
            self._answer(verdict)
            return
        self._passed = True
        if self._timer is not None:
            self._timer.cancel()
        head, self._head = self._head, b""
        super().data_received(head)


class GatedServer(web.Server):
    """aiohttp's low-level server making :class:`GatedHandler` connections; requests are HTTP/1.0."""

    def __init__(self, tablet: TabletServer) -> None:
        super().__init__(self._route, request_factory=self._one_shot, max_line_size=MAX_REQUEST_LINE,
                         max_field_size=MAX_HEADER_BYTES, access_log=None)
        self.tablet = tablet
        self.open_connections = 0

    def __call__(self) -> GatedHandler:
        return GatedHandler(self, loop=self._loop, **self._kwargs)

    def _one_shot(self, message: Any, payload: Any, protocol: Any, writer: Any, task: Any) -> web.BaseRequest:
        """Every request answered as HTTP/1.0 and its connection closed: one request per connection,
        and the MJPEG stream sent as it is (no chunked encoding)."""
        message = message._replace(version=HttpVersion10, should_close=True)
        return web.BaseRequest(message, payload, protocol, writer, task, self._loop)

    async def _route(self, request: web.BaseRequest) -> web.StreamResponse:
        tablet = self.tablet
        path, _, _ = request.raw_path.partition("?")
        first, slash, route = path[1:].partition("/")
        if tablet.ended:
            return answer(410, "the session has ended")
        if not slash:
            return web.Response(status=301, body=b"", content_type="text/plain", charset="utf-8",
                                headers={**HEADERS, "Location": f"/{first}/"})
        if route not in PAGE_ROUTES:
            return answer(404)
        if route == "":
            page, csp = tablet.page
            return web.Response(body=page, content_type="text/html", charset="utf-8",
                                headers={**HEADERS, "Content-Security-Policy": csp})
        if route == "status":
            body = json.dumps(tablet.status(), allow_nan=False).encode("utf-8")
            return web.Response(body=body, content_type="application/json", headers=HEADERS)
        if route == "loaded":
            probe = (parse_qs(request.query_string).get("probe") or [""])[0]
            ok = tablet.loaded(probe, request.headers.get("User-Agent") or "", request.remote or "?")
            return web.Response(status=204 if ok else 403, headers=HEADERS)
        return await stream(request, tablet)


def answer(code: int, message: str = "") -> web.Response:
    reason = HTTPStatus(code).phrase
    text = f"{code} {reason}" + (f": {message}" if message else "") + "\n"
    return web.Response(status=code, text=text, content_type="text/plain", charset="utf-8", headers=HEADERS)


async def stream(request: web.BaseRequest, tablet: TabletServer) -> web.StreamResponse:
    """The live view as MJPEG: every client is sent the latest frame when it is ready for one, so a
    slow client skips frames instead of queueing them; a client that stalls ``client_timeout`` on a
    frame is dropped.

    Each part ends with the next boundary at once, and a frame that no newer one follows within
    ``REPEAT_AFTER`` is sent once more: Chromium shows a part only when the next part begins, so a
    held pose (or the first frame) would otherwise never appear."""
    response = web.StreamResponse(headers={**HEADERS, "Pragma": "no-cache",
                                           "Content-Type": f"multipart/x-mixed-replace; boundary={BOUNDARY}"})
    await response.prepare(request)
    if request.method == "HEAD":
        return response
    feed, timeout = tablet.feed, tablet.client_timeout
    feed.clients += 1
    try:
        await asyncio.wait_for(response.write(f"--{BOUNDARY}\r\n".encode("ascii")), timeout)
        seen, repeated, last = 0, True, b""
        while not feed.closed:
            jpeg, newest = await feed.wait_newer(seen, timeout=0.5 if repeated else REPEAT_AFTER)
            if jpeg is None:
                if not repeated:
                    jpeg, repeated = last, True
                elif request.transport is None or request.transport.is_closing():
                    break  # the client hung up between frames
                else:
                    continue
            else:
                seen, repeated, last = newest, False, jpeg
            head = f"Content-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n".encode("ascii")
            await asyncio.wait_for(response.write(head + jpeg + f"\r\n--{BOUNDARY}\r\n".encode("ascii")), timeout)
    except (OSError, asyncio.TimeoutError) as exc:  # the client went away or stalled, or stop() closed it
        logger.debug("tablet stream to %s ended: %s", request.remote, exc)
    finally:
        feed.clients -= 1
    return response
