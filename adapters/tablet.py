"""The web page on Pepper's tablet: the live overlay as MJPEG, the rep count and the instruction.

The page shows a person exercising, which is private. Each :class:`TabletServer` makes an
unguessable token (``secrets.token_urlsafe``) and serves everything under ``/<token>/``:
:attr:`TabletServer.url` is what the tablet is told to show. A request without the token or with a
wrong one gets 403, nothing streamed, and is counted (:attr:`TabletServer.refused`) in the log;
:meth:`TabletServer.end` ends the session's page (streams close, its routes answer 410); every
answer says ``Cache-Control: no-store``. The routes and limits are in :mod:`adapters.tablet_handler`.
The page itself (``adapters/tablet_page/``) is ES5 with XMLHttpRequest: the tablet of a NAOqi 2.5
Pepper has Android 5's old WebView. It loads nothing from elsewhere (its CSP says so).

Frames are JPEG-encoded once per :meth:`TabletServer.update`; every stream client is sent the
latest frame when it is ready for one, so a slow client skips frames instead of queueing them.
Only the standard library's ``http.server`` is used (no extra dependency). It binds loopback
unless told otherwise (:mod:`adapters.netaddr` picks the address facing the robot).
"""
from __future__ import annotations

import base64
import hashlib
import hmac
import json
import logging
import secrets
import socket
import socketserver
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from http.server import HTTPServer
from importlib import resources
from typing import Any

import cv2
import numpy as np

from adapters.tablet_handler import BOUNDARY, MAX_HEADER_BYTES, MAX_REQUEST_LINE, REPEAT_AFTER, _Handler

logger = logging.getLogger(__name__)

__all__ = ["BOUNDARY", "MAX_HEADER_BYTES", "MAX_REQUEST_LINE", "REPEAT_AFTER", "Probe", "TabletServer"]

_CORE_STATUS_KEYS = frozenset({"frames", "rep", "instruction", "clients", "width", "height"})
REFUSALS_LOGGED = 20  # refused requests logged one by one; after that every 100th


def _asset(name: str) -> str:
    return resources.files("adapters").joinpath("tablet_page", name).read_text(encoding="utf-8")


def _csp_hash(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode("utf-8")).digest()).decode("ascii") + "'"


PAGE_STYLE, PAGE_SCRIPT = _asset("page.css"), _asset("page.js")
PAGE = _asset("page.html").replace("{{STYLE}}", PAGE_STYLE).replace("{{SCRIPT}}", PAGE_SCRIPT).encode("utf-8")
# 'unsafe-inline' only for browsers without CSP2 hashes (the old WebView); CSP2 browsers ignore it next to a hash.
PAGE_CSP = (
    "default-src 'none'; img-src 'self'; connect-src 'self'; base-uri 'none'; form-action 'none'; "
    f"frame-ancestors 'none'; script-src 'unsafe-inline' {_csp_hash(PAGE_SCRIPT)}; "
    f"style-src 'unsafe-inline' {_csp_hash(PAGE_STYLE)}"
)


class _Feed:
    """The latest frame and status, shared by the producer and every client thread."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._jpeg: bytes | None = None
        self._frames = 0
        self._size: tuple[int, int] | None = None
        self._rep: int | None = None
        self._instruction: str | None = None
        self._extra: dict[str, Any] = {}
        self._clients = 0
        self.closed = False

    def publish(self, jpeg: bytes | None, size: tuple[int, int] | None, rep: int | None,
                instruction: str | None, extra: dict[str, Any] | None) -> None:
        with self._cond:
            if jpeg is not None:
                self._jpeg, self._size = jpeg, size
                self._frames += 1
            if rep is not None:
                self._rep = rep
            if instruction is not None:
                self._instruction = instruction
            if extra is not None:
                self._extra = extra
            self._cond.notify_all()

    def wait_newer(self, seen: int, timeout: float) -> tuple[bytes | None, int]:
        """The latest JPEG once its frame number passes ``seen``; (None, seen) on timeout or close."""
        with self._cond:
            self._cond.wait_for(lambda: self.closed or self._frames > seen, timeout)
            if self.closed or self._frames <= seen:
                return None, seen
            return self._jpeg, self._frames

    def add_client(self, delta: int) -> None:
        with self._cond:
            self._clients += delta

    def snapshot(self) -> dict[str, Any]:
        with self._cond:
            status = dict(self._extra)
            status.update(
                frames=self._frames, rep=self._rep, instruction=self._instruction, clients=self._clients,
                width=self._size[0] if self._size else None, height=self._size[1] if self._size else None,
            )
            return status

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


@dataclass
class Probe:
    """A one-time check that a browser loaded the page: show :attr:`url`, then :meth:`wait`."""

    value: str
    url: str
    issued: float
    seconds: float | None = None  # from issue to the page's report
    user_agent: str | None = None
    client: str | None = None

    def __post_init__(self) -> None:
        self._event = threading.Event()

    def wait(self, timeout: float) -> bool:
        return self._event.wait(timeout)

    def _hit(self, user_agent: str, client: str) -> None:
        self.seconds = round(time.monotonic() - self.issued, 3)
        self.user_agent, self.client = user_agent, client
        self._event.set()


class _Server(HTTPServer):
    """A thread per connection, tracked so stop() can close their sockets and join them."""

    request_queue_size = 16

    def __init__(self, address: tuple[str, int], feed: _Feed, token: str, *, max_connections: int,
                 client_timeout: float) -> None:
        self.address_family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        self.feed = feed
        self.page = (PAGE, PAGE_CSP)
        self.max_connections = max_connections
        self.client_timeout = client_timeout
        self.refused = 0
        self.page_loads = 0
        self.ended = False
        self.stopping = False
        self._token = token.encode("ascii")
        self._probes: dict[str, Probe] = {}
        self._lock = threading.Lock()
        self._active: dict[threading.Thread, socket.socket] = {}
        super().__init__(address, _Handler)

    def server_bind(self) -> None:
        """Bind without HTTPServer's reverse DNS lookup of the host (hermetic, and instant)."""
        socketserver.TCPServer.server_bind(self)
        self.server_name, self.server_port = str(self.server_address[0]), int(self.server_address[1])

    def access(self, first_segment: str) -> str:
        """"ok", "ended" (the session's token after :meth:`TabletServer.end`) or "refused"."""
        if not hmac.compare_digest(first_segment.encode("utf-8", "replace"), self._token):
            return "refused"
        return "ended" if self.ended else "ok"

    def refuse(self, client: str) -> None:
        with self._lock:
            self.refused += 1
            n = self.refused
        if n <= REFUSALS_LOGGED or n % 100 == 0:
            logger.warning("tablet: refused a request from %s without the session's token (%d refused so far)",
                           client, n)

    def add_probe(self, probe: Probe) -> None:
        with self._lock:
            self._probes[probe.value] = probe

    def loaded(self, probe: str, user_agent: str, client: str) -> bool:
        """The page reports it loaded; a probe counts once. False for an unknown or used probe."""
        with self._lock:
            self.page_loads += 1
            if not probe:
                return True
            found = self._probes.pop(probe, None)
        if found is None:
            logger.warning("tablet: %s reported a page load with an unknown or used probe", client)
            return False
        found._hit(user_agent[:300], client)
        logger.info("tablet: the page loaded on %s after %.2f s (%s)", client, found.seconds, found.user_agent)
        return True

    def process_request(self, request: socket.socket, client_address: Any) -> None:
        with self._lock:
            if self.stopping or len(self._active) >= self.max_connections:
                full = True
            else:
                full = False
                thread = threading.Thread(target=self._serve, args=(request, client_address),
                                          name="tablet-client", daemon=True)
                self._active[thread] = request
        if full:
            logger.warning("tablet: %d connections open, refusing %s", self.max_connections, client_address[0])
            try:
                request.settimeout(1.0)
                request.sendall(b"HTTP/1.0 503 Service Unavailable\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
            except OSError:
                pass
            self.shutdown_request(request)
            return
        thread.start()

    def _serve(self, request: socket.socket, client_address: Any) -> None:
        try:
            self.finish_request(request, client_address)
        except Exception:
            logger.warning("tablet: error serving %s", client_address[0], exc_info=True)
        finally:
            with self._lock:
                self._active.pop(threading.current_thread(), None)
                self.shutdown_request(request)

    def close_clients(self, timeout: float) -> list[threading.Thread]:
        """Shut every open connection, join the threads; return those still alive."""
        with self._lock:
            active = dict(self._active)
            for sock in active.values():
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
        deadline = time.monotonic() + timeout
        for thread in active:
            thread.join(max(0.0, deadline - time.monotonic()))
        return [t for t in active if t.is_alive()]


class TabletServer:
    """Serves the tablet page, the MJPEG stream of overlay frames and a JSON status, under a token.

    Parameters
    ----------
    host : str, default="127.0.0.1"
        Address to bind; loopback unless the robot's tablet must reach it over the network.
    port : int, default=0
        0 picks a free port; read it from :attr:`port` or :attr:`url` after :meth:`start`.
    jpeg_quality : int, default=80
    max_connections : int, default=32
        Open connections beyond this get a 503.
    client_timeout : float, default=10.0
        Seconds a client may stall reading a request or receiving a frame before it is dropped.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, jpeg_quality: int = 80,
                 max_connections: int = 32, client_timeout: float = 10.0) -> None:
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"tablet port={port} must lie in [0, 65535]")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"tablet jpeg_quality={jpeg_quality} must lie in [1, 100]")
        if int(max_connections) < 1:
            raise ValueError(f"tablet max_connections={max_connections} must be at least 1")
        self.host = host
        self._requested_port = int(port)
        self._quality = int(jpeg_quality)
        self._max_connections = int(max_connections)
        self._client_timeout = float(client_timeout)
        self._token = secrets.token_urlsafe(24)
        self._feed = _Feed()
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> TabletServer:
        """Bind and serve in a background thread."""
        if self._server is not None:
            raise RuntimeError("tablet server already started")
        try:
            self._server = _Server((self.host, self._requested_port), self._feed, self._token,
                                   max_connections=self._max_connections, client_timeout=self._client_timeout)
        except OSError as exc:
            raise OSError(f"tablet: cannot listen on {self.host}:{self._requested_port}: {exc.strerror or exc}") from exc
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                                        name="tablet-server", daemon=True)
        self._thread.start()
        logger.info("tablet page at %s<token>/", self.base_url)
        return self

    @property
    def port(self) -> int:
        """The bound port (the ephemeral one when constructed with port=0)."""
        if self._server is None:
            raise RuntimeError("tablet server not started")
        return int(self._server.server_address[1])

    @property
    def base_url(self) -> str:
        """``http://HOST:PORT/`` (no token: what may be logged)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    @property
    def url(self) -> str:
        """The session's page, ``http://HOST:PORT/<token>/``: what the tablet is told to show."""
        return f"{self.base_url}{self._token}/"

    @property
    def refused(self) -> int:
        """Requests refused for want of the session's token."""
        return self._server.refused if self._server is not None else 0

    @property
    def page_loads(self) -> int:
        """Times the page reported that it loaded."""
        return self._server.page_loads if self._server is not None else 0

    def probe(self) -> Probe:
        """A one-time probe: show its URL on the tablet, then ``wait`` for the page to report back."""
        if self._server is None:
            raise RuntimeError("tablet server not started")
        value = secrets.token_urlsafe(16)
        probe = Probe(value, f"{self.url}?probe={value}", time.monotonic())
        self._server.add_probe(probe)
        return probe

    def update(self, frame_bgr: np.ndarray | None, *, rep: int | None = None, instruction: str | None = None,
               status_extra: Mapping[str, Any] | None = None) -> None:
        """Publish a new frame (JPEG-encoded here, once) and/or status; None leaves a value as it was.

        Thread-safe. ``status_extra`` replaces the previous extra keys of ``/status``; it must be
        JSON-serialisable and must not reuse the core keys.
        """
        jpeg = size = None
        if frame_bgr is not None:
            if (not isinstance(frame_bgr, np.ndarray) or frame_bgr.dtype != np.uint8
                    or frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3):
                raise ValueError(f"frame_bgr: expected a (H, W, 3) uint8 array, got {getattr(frame_bgr, 'shape', None)}")
            ok, buf = cv2.imencode(".jpg", frame_bgr, [cv2.IMWRITE_JPEG_QUALITY, self._quality])
            if not ok:
                raise ValueError("frame_bgr: JPEG encoding failed")
            jpeg, size = buf.tobytes(), (int(frame_bgr.shape[1]), int(frame_bgr.shape[0]))
        extra = None
        if status_extra is not None:
            extra = dict(status_extra)
            clash = sorted(_CORE_STATUS_KEYS & extra.keys())
            if clash:
                raise ValueError(f"status_extra: keys {clash} are reserved for the server")
            try:
                json.dumps(extra, allow_nan=False)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"status_extra: not JSON-serialisable: {exc}") from exc
        self._feed.publish(jpeg, size, None if rep is None else int(rep), instruction, extra)

    def status(self) -> dict[str, Any]:
        """What ``status`` would answer now."""
        return self._feed.snapshot()

    def end(self) -> None:
        """The session is over: streams stop now, the token's routes answer 410. Idempotent."""
        self._feed.close()
        if self._server is not None and not self._server.ended:
            self._server.ended = True
            logger.info("tablet: session page ended (%d page loads, %d requests refused)",
                        self._server.page_loads, self._server.refused)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop serving, close every connection and join every thread. Idempotent."""
        server, thread = self._server, self._thread
        if server is None or thread is None:
            return
        self.end()
        server.stopping = True
        server.shutdown()
        thread.join(timeout)
        stuck = server.close_clients(timeout)
        server.server_close()
        if thread.is_alive() or stuck:
            logger.warning("tablet: %d thread(s) still running after stop", len(stuck) + thread.is_alive())
        self._thread = None
        logger.info("tablet server stopped")

    def __enter__(self) -> TabletServer:  # noqa: PYI034 (typing.Self needs Python 3.11)
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
