"""The tablet server's HTTP handler: the session's page under its token, strict limits, plain errors.

Routes, all under ``/<token>/`` (the session's unguessable token, given to the tablet in the URL it
is told to show): ``/<token>/`` the page, ``stream.mjpg`` the live view, ``status`` the rep count
and instruction, ``loaded`` the page's report that it loaded (with ``?probe=`` the one-time probe of
``coach doctor``). Anything without the token, or with a wrong one, is 403 with nothing streamed,
counted and logged (but ``/favicon.ico``, which browsers ask for by themselves, is a plain 404);
after the session ended the token's routes answer 410. Only GET and HEAD, no
request bodies, request line and headers capped at 8 KiB, one request per connection (HTTP/1.0).
"""
from __future__ import annotations

import io
import json
import logging
import select
import socket
from collections.abc import Mapping
from http.server import BaseHTTPRequestHandler
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs

if TYPE_CHECKING:
    from adapters.tablet import _Server

logger = logging.getLogger(__name__)

MAX_REQUEST_LINE = 8192
MAX_HEADER_BYTES = 8192
BOUNDARY = "frame"
REPEAT_AFTER = 0.2  # seconds before a held frame is sent again (see _Handler._stream)
PAGE_ROUTES = ("", "stream.mjpg", "status", "loaded")  # below /<token>/


class _Handler(BaseHTTPRequestHandler):
    """One request per connection (HTTP/1.0), the session's routes, strict limits."""

    server: _Server
    server_version = "pepper-coach-tablet"
    protocol_version = "HTTP/1.0"

    def version_string(self) -> str:
        return self.server_version

    def setup(self) -> None:
        self.timeout = self.server.client_timeout
        super().setup()

    def handle(self) -> None:
        self.close_connection = True
        self.command, self.request_version, self.requestline, self.path = "", "HTTP/1.0", "", ""
        try:
            self._handle_request()
        except (TimeoutError, ConnectionError) as exc:
            logger.debug("tablet client %s: %s", self.client_address[0], exc)

    def _handle_request(self) -> None:
        raw = self.rfile.readline(MAX_REQUEST_LINE + 1)
        if not raw:
            return
        if len(raw) > MAX_REQUEST_LINE:
            self.send_error(414, f"request line longer than {MAX_REQUEST_LINE} bytes")
            return
        self.raw_requestline = raw
        header_block = self._read_header_block()
        if header_block is None:
            self.send_error(431, f"request headers longer than {MAX_HEADER_BYTES} bytes")
            return
        socket_file, self.rfile = self.rfile, io.BytesIO(header_block)
        try:
            parsed = self.parse_request()
        finally:
            self.rfile = socket_file
        if not parsed:
            return
        if self.request_version == "HTTP/0.9":
            self.send_error(400, "HTTP/0.9 requests are not served")
            return
        self._dispatch()

    def _read_header_block(self) -> bytes | None:
        """Header lines up to the blank line, or None once they pass the cap."""
        lines, total = [], 0
        while True:
            line = self.rfile.readline(MAX_HEADER_BYTES + 1 - total)
            total += len(line)
            if total > MAX_HEADER_BYTES:
                return None
            lines.append(line)
            if line in (b"\r\n", b"\n", b""):
                return b"".join(lines)

    def _dispatch(self) -> None:
        if self.command not in ("GET", "HEAD"):
            self._send(405, b"only GET and HEAD\n", "text/plain; charset=utf-8", {"Allow": "GET, HEAD"})
            return
        length = (self.headers.get("Content-Length") or "0").strip()
        if self.headers.get("Transfer-Encoding") is not None or length != "0":
            self.send_error(413, "request bodies are not accepted")
            return
        # The target as sent: parse_request folds a leading "//" into "/", which is not a route here.
        target = self.requestline.split()[1]
        path, _, query = target.partition("?")
        first, slash, route = path[1:].partition("/") if path.startswith("/") else ("", "", "")
        access = self.server.access(first)
        if path == "/favicon.ico":  # browsers ask for it on their own: no page there, and no intruder
            self.send_error(404)
        elif access == "refused":
            self.server.refuse(self.client_address[0])
            self.send_error(403)
        elif access == "ended":
            self.send_error(410, "the session has ended")
        elif not slash:
            self._send(301, b"", "text/plain; charset=utf-8", {"Location": f"/{first}/"})
        elif route not in PAGE_ROUTES:
            self.send_error(404)
        elif route == "":
            page, csp = self.server.page
            self._send(200, page, "text/html; charset=utf-8", {"Content-Security-Policy": csp})
        elif route == "status":
            body = json.dumps(self.server.feed.snapshot(), allow_nan=False).encode("utf-8")
            self._send(200, body, "application/json")
        elif route == "loaded":
            probe = (parse_qs(query).get("probe") or [""])[0]
            ok = self.server.loaded(probe, self.headers.get("User-Agent") or "", self.client_address[0])
            self._send(204 if ok else 403, b"", "text/plain; charset=utf-8")
        else:
            self._stream()

    def _headers(self, code: int, content_type: str, extra: Mapping[str, str]) -> None:
        self.send_response(code)
        self.send_header("Content-Type", content_type)
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        self.send_header("Connection", "close")
        for name, value in extra.items():
            self.send_header(name, value)
        self.end_headers()

    def _send(self, code: int, body: bytes, content_type: str, extra: Mapping[str, str] | None = None) -> None:
        self._headers(code, content_type, {"Content-Length": str(len(body)), **(extra or {})})
        if self.command != "HEAD":
            self.wfile.write(body)

    def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
        """Plain-text errors (the standard HTML page would echo request text back)."""
        reason = self.responses.get(code, ("error",))[0]
        logger.debug("tablet %s: %d %s", self.client_address[0], code, message or reason)
        text = f"{code} {reason}" + (f": {message}" if message else "") + "\n"
        self._send(code, text.encode("utf-8", "replace"), "text/plain; charset=utf-8")

    def _stream(self) -> None:
        self._headers(200, f"multipart/x-mixed-replace; boundary={BOUNDARY}", {"Pragma": "no-cache"})
        if self.command == "HEAD":
            return
        feed = self.server.feed
        feed.add_client(+1)
        try:
            # Each part ends with the next boundary at once, and a frame that no newer one follows
            # within REPEAT_AFTER is sent once more: Chromium shows a part only when the next part
            # begins, so a held pose (or the first frame) would otherwise never appear.
            self.wfile.write(f"--{BOUNDARY}\r\n".encode("ascii"))
            seen, repeated, last = 0, True, b""
            while not feed.closed:
                jpeg, newest = feed.wait_newer(seen, timeout=0.5 if repeated else REPEAT_AFTER)
                if jpeg is None:
                    if not repeated:
                        jpeg, repeated = last, True
                    elif self._peer_closed():
                        break
                    else:
                        continue
                else:
                    seen, repeated, last = newest, False, jpeg
                head = f"Content-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n".encode("ascii")
                self.wfile.write(head + jpeg + f"\r\n--{BOUNDARY}\r\n".encode("ascii"))
        except OSError as exc:  # the client went away, or stop() shut its socket
            logger.debug("tablet stream to %s ended: %s", self.client_address[0], exc)
        finally:
            feed.add_client(-1)

    def _peer_closed(self) -> bool:
        """Between frames, notice a client that hung up (else it holds a thread until the next frame)."""
        readable, _, _ = select.select([self.connection], [], [], 0)
        if not readable:
            return False
        try:
            return self.connection.recv(1, socket.MSG_PEEK) == b""
        except OSError:
            return True

    def log_request(self, code: int | str = "-", size: int | str = "-") -> None:
        """The request line holds the session's token: log the route only."""
        parts = self.requestline.split()[1].partition("?")[0].split("/", 2) if self.requestline else []
        route = parts[2] if len(parts) > 2 else ""
        logger.debug("tablet %s: %s /<token>/%s %s", self.client_address[0], self.command, route, code)

    def log_message(self, format: str, *args: Any) -> None:
        logger.debug("tablet %s: " + format, self.client_address[0], *args)
