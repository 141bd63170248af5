"""The web page on Pepper's tablet: the live overlay as MJPEG, the rep count and the instruction.

The page shows a person exercising, which is private. Each :class:`TabletServer` makes an
unguessable token (``secrets.token_urlsafe``) and serves everything under ``/<token>/``:
:attr:`TabletServer.url` is what the tablet is told to show. A request without the token or with a
wrong one gets 403, nothing streamed, and is counted (:attr:`TabletServer.refused`) in the log;
:meth:`TabletServer.end` ends the session's page (streams close, its routes answer 410); every
answer says ``Cache-Control: no-store``. The routes and limits are in :mod:`adapters.tablet_handler`.
The page itself (``adapters/tablet_page/``, files of the package) is ES5 with XMLHttpRequest: the
tablet of a NAOqi 2.5 Pepper has Android 5's old WebView. It loads nothing from elsewhere (its CSP
says so).

The server is aiohttp on an asyncio loop: the controller's (``await open()`` ... ``await aclose()``,
or ``async with``), or, for a caller without one, a loop of its own in a thread (``start()`` ...
``stop()``, or ``with``). :meth:`TabletServer.update` JPEG-encodes a frame in the caller's thread and
may be called from any thread; :meth:`TabletServer.publish` does it in a worker thread, off the
loop. Every stream client is sent the latest frame when it is ready for one, so a slow client skips
frames instead of queueing them. It binds loopback unless told otherwise (:mod:`adapters.netaddr`
picks the address facing the robot).
"""
from __future__ import annotations

import asyncio
import base64
import concurrent.futures
import hashlib
import hmac
import json
import logging
import secrets
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from typing import Any

import cv2
import numpy as np
from aiohttp import web

from adapters.tablet_handler import BOUNDARY, MAX_HEADER_BYTES, MAX_REQUEST_LINE, REPEAT_AFTER, GatedServer

logger = logging.getLogger(__name__)

__all__ = ["BOUNDARY", "MAX_HEADER_BYTES", "MAX_REQUEST_LINE", "PAGE_SCRIPT", "REPEAT_AFTER", "Probe",
           "TabletServer"]

_CORE_STATUS_KEYS = frozenset({"frames", "rep", "instruction", "clients", "width", "height"})
REFUSALS_LOGGED = 20  # refused requests logged one by one; after that every 100th
STOP_GRACE_S = 1.0  # streams and requests under way get this long when the server stops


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
    """The latest frame and status: written from any thread, waited for by the streams on the loop."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._jpeg: bytes | None = None
        self._frames = 0
        self._size: tuple[int, int] | None = None
        self._rep: int | None = None
        self._instruction: str | None = None
        self._extra: dict[str, Any] = {}
        self.clients = 0  # changed on the loop only
        self.closed = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._changed: asyncio.Event | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop, self._changed = loop, asyncio.Event()

    def publish(self, jpeg: bytes | None, size: tuple[int, int] | None, rep: int | None,
                instruction: str | None, extra: dict[str, Any] | None) -> None:
        with self._lock:
            if jpeg is not None:
                self._jpeg, self._size = jpeg, size
                self._frames += 1
            if rep is not None:
                self._rep = rep
            if instruction is not None:
                self._instruction = instruction
            if extra is not None:
                self._extra = extra
        self._wake()

    def _wake(self) -> None:
        """Tell the streams (on the loop) that something changed."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is loop:
            self._notify()
        else:
            try:
                loop.call_soon_threadsafe(self._notify)
            except RuntimeError:  # the loop closed in between
                pass

    def _notify(self) -> None:
        if self._changed is not None:
            self._changed.set()
            self._changed = asyncio.Event()

    async def wait_newer(self, seen: int, timeout: float) -> tuple[bytes | None, int]:
        """The latest JPEG once its frame number passes ``seen``; (None, seen) on timeout or close."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                if self.closed:
                    return None, seen
                if self._frames > seen:
                    return self._jpeg, self._frames
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self._changed is None:
                return None, seen
            try:
                await asyncio.wait_for(self._changed.wait(), remaining)
            except asyncio.TimeoutError:
                return None, seen

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            status = dict(self._extra)
            status.update(
                frames=self._frames, rep=self._rep, instruction=self._instruction, clients=self.clients,
                width=self._size[0] if self._size else None, height=self._size[1] if self._size else None,
            )
            return status

    def close(self) -> None:
        with self._lock:
            self.closed = True
        self._wake()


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


class TabletServer:
    """Serves the tablet page, the MJPEG stream of overlay frames and a JSON status, under a token.

    Parameters
    ----------
    host : str, default="127.0.0.1"
        Address to bind; loopback unless the robot's tablet must reach it over the network.
    port : int, default=0
        0 picks a free port; read it from :attr:`port` or :attr:`url` once serving.
    jpeg_quality : int, default=80
    max_connections : int, default=32
        Open connections beyond this get a 503.
    client_timeout : float, default=10.0
        Seconds a client may stall sending its request or receiving a frame before it is dropped.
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
        self.max_connections = int(max_connections)
        self.client_timeout = float(client_timeout)
        self.page = (PAGE, PAGE_CSP)
        self.feed = _Feed()
        self.ended = False
        self.stopping = False
        self._token = secrets.token_urlsafe(24)
        self._lock = threading.Lock()
        self._refused = 0
        self._page_loads = 0
        self._probes: dict[str, Probe] = {}
        self._server: GatedServer | None = None
        self._runner: web.ServerRunner | None = None
        self._port: int | None = None
        self._thread: threading.Thread | None = None
        self._thread_loop: asyncio.AbstractEventLoop | None = None

    # ------------------------------------------------------------------ serving on a loop
    async def open(self) -> TabletServer:
        """Bind and serve on the running loop (the controller's)."""
        if self._runner is not None:
            raise RuntimeError("tablet server already started")
        self.feed.bind(asyncio.get_running_loop())
        self._server = GatedServer(self)
        runner = web.ServerRunner(self._server, shutdown_timeout=STOP_GRACE_S)
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.host, self._requested_port, backlog=16)
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            raise OSError(f"tablet: cannot listen on {self.host}:{self._requested_port}: "
                          f"{exc.strerror or exc}") from exc
        self._runner, self._port = runner, int(runner.addresses[0][1])
        logger.info("tablet page at %s<token>/", self.base_url)
        return self

    async def aclose(self) -> None:
        """Stop serving: end the page, close every connection. Idempotent."""
        runner, self._runner = self._runner, None
        if runner is None:
            return
        self.end()
        self.stopping = True
        await runner.cleanup()
        logger.info("tablet server stopped")

    async def __aenter__(self) -> TabletServer:  # noqa: PYI034
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    # ------------------------------------------------------------------ serving on a loop of its own
    def start(self) -> TabletServer:
        """Bind and serve on a loop of its own, in a background thread (for callers without a loop)."""
        if self._runner is not None or self._thread is not None:
            raise RuntimeError("tablet server already started")
        loop = asyncio.new_event_loop()
        ready: concurrent.futures.Future[None] = concurrent.futures.Future()

        def serve() -> None:
            asyncio.set_event_loop(loop)
            try:
                loop.run_until_complete(self.open())
            except BaseException as exc:  # noqa: BLE001 - handed to start()
                ready.set_exception(exc)
                loop.close()
                return
            ready.set_result(None)
            loop.run_forever()
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()

        self._thread_loop = loop
        self._thread = threading.Thread(target=serve, name="tablet-server", daemon=True)
        self._thread.start()
        try:
            ready.result()
        except BaseException:
            self._thread.join()
            self._thread = self._thread_loop = None
            raise
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the server :meth:`start` started, close every connection, end its thread. Idempotent."""
        thread, loop = self._thread, self._thread_loop
        if thread is None or loop is None:
            return
        try:
            asyncio.run_coroutine_threadsafe(self.aclose(), loop).result(timeout)
        except concurrent.futures.TimeoutError:
            logger.warning("tablet: the server did not stop within %.1f s", timeout)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(timeout)
        self._thread = self._thread_loop = None

    def __enter__(self) -> TabletServer:  # noqa: PYI034
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ where and who
    @property
    def port(self) -> int:
        """The bound port (the ephemeral one when constructed with port=0)."""
        if self._port is None:
            raise RuntimeError("tablet server not started")
        return self._port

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
        return self._refused

    @property
    def page_loads(self) -> int:
        """Times the page reported that it loaded."""
        return self._page_loads

    @property
    def connections(self) -> int:
        """Connections open now."""
        return self._server.open_connections if self._server is not None else 0

    def has_token(self, first_segment: str) -> bool:
        """Whether a request's first path segment is the session's token (compared in constant time)."""
        return hmac.compare_digest(first_segment.encode("utf-8", "replace"), self._token.encode("ascii"))

    def refuse(self, client: str) -> None:
        with self._lock:
            self._refused += 1
            n = self._refused
        if n <= REFUSALS_LOGGED or n % 100 == 0:
            logger.warning("tablet: refused a request from %s without the session's token (%d refused so far)",
                           client, n)

    def probe(self) -> Probe:
        """A one-time probe: show its URL on the tablet, then ``wait`` for the page to report back."""
        if self._port is None:
            raise RuntimeError("tablet server not started")
        value = secrets.token_urlsafe(16)
        probe = Probe(value, f"{self.url}?probe={value}", time.monotonic())
        with self._lock:
            self._probes[probe.value] = probe
        return probe

    def loaded(self, probe: str, user_agent: str, client: str) -> bool:
        """The page reports it loaded; a probe counts once. False for an unknown or used probe."""
        with self._lock:
            self._page_loads += 1
            if not probe:
                return True
            found = self._probes.pop(probe, None)
        if found is None:
            logger.warning("tablet: %s reported a page load with an unknown or used probe", client)
            return False
        found._hit(user_agent[:300], client)
        logger.info("tablet: the page loaded on %s after %.2f s (%s)", client, found.seconds, found.user_agent)
        return True

    # ------------------------------------------------------------------ what is shown
    def update(self, frame_bgr: np.ndarray | None, *, rep: int | None = None, instruction: str | None = None,
               status_extra: Mapping[str, Any] | None = None) -> None:
        """Publish a new frame (JPEG-encoded here, once, in the caller's thread) and/or status; None
        leaves a value as it was.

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
        self.feed.publish(jpeg, size, None if rep is None else int(rep), instruction, extra)

    async def publish(self, frame_bgr: np.ndarray | None, **status: Any) -> None:
        """:meth:`update` in a worker thread: the JPEG encoding stays off the event loop."""
        await asyncio.to_thread(self.update, frame_bgr, **status)

    def status(self) -> dict[str, Any]:
        """What ``status`` would answer now."""
        return self.feed.snapshot()

    def end(self) -> None:
        """The session is over: streams stop now, the token's routes answer 410. Idempotent."""
        self.feed.close()
        if not self.ended:
            self.ended = True
            logger.info("tablet: session page ended (%d page loads, %d requests refused)",
                        self._page_loads, self._refused)
