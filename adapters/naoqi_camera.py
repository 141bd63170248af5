"""Pepper's top camera over NAOqi: one subscription at a time, released whatever happens.

``ALVideoDevice`` keeps a subscription until it is unsubscribed, even after the client has gone,
and gives at most six per name (``pepper_coach``, ``pepper_coach_1`` .. ``_5``); then
``subscribeCamera`` answers an empty handle. So :class:`NaoqiCamera`:

- holds at most one handle, and a lock makes concurrent callers share it;
- before subscribing, releases every ``pepper_coach*`` subscription a session left on the robot
  (``getSubscribers``), and treats an empty handle as the error it is;
- is released by :meth:`NaoqiCamera.release` (the robot's ``close`` calls it in a ``finally`` of
  its own), and before a link is replaced while the old one still answers; after a reconnect the
  next frame subscribes again with a fresh handle.

Resolution: kQVGA (320x240) by default; ``None`` measures the link for about a second per
resolution, largest first, and takes the largest that delivers at least ``min_fps`` (over Wi-Fi
kVGA gives ~2.5 fps, kQVGA ~11). Frames are fetched in BGR, centre-cropped to the paper's 3:2 and
resized to 480x320, so pixel thresholds keep their meaning whatever the resolution.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from adapters.frames import fit_frame
from adapters.naoqi_link import RETRY_NEVER, RETRY_UNSENT, NaoqiLink, QiCallError
from adapters.robot import RobotConnectionError, RobotError

logger = logging.getLogger(__name__)

CAMERA_NAME = "pepper_coach"
K_TOP_CAMERA, K_RGB_COLOR_SPACE, K_BGR_COLOR_SPACE = 0, 11, 13
K_QQVGA, K_QVGA, K_VGA, K_4VGA = 0, 1, 2, 3
RESOLUTION_NAMES = {"qqvga": K_QQVGA, "qvga": K_QVGA, "vga": K_VGA, "4vga": K_4VGA}
RESOLUTION_SIZES = {K_QQVGA: (160, 120), K_QVGA: (320, 240), K_VGA: (640, 480), K_4VGA: (1280, 960)}
AUTO_CANDIDATES = (K_VGA, K_QVGA, K_QQVGA)  # largest first; k4VGA is never worth its bandwidth here
DEFAULT_RESOLUTION = K_QVGA
DEFAULT_FPS = 15
MIN_FPS = 10.0
PROBE_S = 1.0


RESOLUTION_CONSTANTS = {K_QQVGA: "kQQVGA", K_QVGA: "kQVGA", K_VGA: "kVGA", K_4VGA: "k4VGA"}


def resolution_label(resolution: int) -> str:
    """``"kQVGA 320x240"``."""
    width, height = RESOLUTION_SIZES[resolution]
    return f"{RESOLUTION_CONSTANTS[resolution]} {width}x{height}"


def parse_resolution(text: str) -> int | None:
    """``"auto"`` -> None, ``"qvga"`` -> kQVGA...; ValueError naming the choices."""
    key = text.strip().lower()
    if key == "auto":
        return None
    if key not in RESOLUTION_NAMES:
        raise ValueError(f"camera resolution {text!r} must be auto or one of {', '.join(RESOLUTION_NAMES)}")
    return RESOLUTION_NAMES[key]


def image_time(reply: Any) -> float | None:
    """When the robot took the image of a getImageRemote reply (its clock, seconds), or None."""
    try:
        seconds, micros = float(reply[4]), float(reply[5])
    except (TypeError, ValueError, IndexError):
        return None
    stamp = seconds + micros * 1e-6
    return stamp if np.isfinite(stamp) and stamp > 0 else None


def decode_image(reply: Any) -> np.ndarray | None:
    """ALVideoDevice.getImageRemote's reply -> ``(H, W, 3)`` BGR uint8, or None when it has no image.

    The reply is ``[width, height, layers, colorspace, ts_s, ts_us, data, camera id, fov...]``.
    """
    if reply is None:
        return None
    if not isinstance(reply, (list, tuple)) or len(reply) < 7:
        raise RobotError(f"ALVideoDevice.getImageRemote: unexpected reply of type {type(reply).__name__}")
    width, height, layers, color_space, data = reply[0], reply[1], reply[2], reply[3], reply[6]
    if isinstance(data, str):  # libqi hands back non-buffer strings decoded; undo it
        data = data.encode("utf-8", "surrogateescape")
    if layers != 3 or color_space not in (K_RGB_COLOR_SPACE, K_BGR_COLOR_SPACE):
        raise RobotError(f"ALVideoDevice: image has {layers} layers, colour space {color_space}; expected BGR")
    if len(data) != width * height * layers:
        raise RobotError(f"ALVideoDevice: image data is {len(data)} bytes, expected {width}x{height}x{layers}")
    image = np.frombuffer(bytes(data), dtype=np.uint8).reshape(height, width, layers)
    return image[:, :, ::-1] if color_space == K_RGB_COLOR_SPACE else image


@dataclass(frozen=True)
class Measurement:
    """Frames one subscription delivered at ``resolution`` in ``seconds``, and their arrival times.

    With three frames or more the rate is one over the median time between arrivals: what the link
    delivers, unmoved by the first frame's latency or by a frame held up now and then on a busy
    machine; below that, frames over the whole measurement."""

    resolution: int
    frames: int
    seconds: float
    arrivals: tuple[float, ...] = ()

    @property
    def fps(self) -> float:
        gaps = np.diff(self.arrivals)
        if len(gaps) >= 2 and float(np.median(gaps)) > 0:
            return 1.0 / float(np.median(gaps))
        return self.frames / self.seconds if self.seconds > 0 else 0.0


class NaoqiCamera:
    """The top camera of the robot behind ``link``; ``resolution=None`` chooses by measuring."""

    def __init__(self, link: NaoqiLink, *, resolution: int | None = DEFAULT_RESOLUTION, fps: int = DEFAULT_FPS,
                 min_fps: float = MIN_FPS, probe_s: float = PROBE_S) -> None:
        if resolution is not None and resolution not in RESOLUTION_SIZES:
            raise ValueError(f"camera resolution {resolution} must be one of {sorted(RESOLUTION_SIZES)} or None")
        if not 1 <= fps <= 30:
            raise ValueError(f"camera fps={fps} must lie in [1, 30]")
        self._link = link
        self.resolution, self.fps, self.min_fps, self.probe_s = resolution, fps, min_fps, probe_s
        self.measurements: list[Measurement] = []
        self.released_stale: list[str] = []
        self.handle: str | None = None
        self.last_image_time: float | None = None  # the robot's time of the last frame (ALImage stamp)
        self._lock = asyncio.Lock()
        self._generation = 0  # the link's generation the handle was made on
        self._pending: asyncio.Future[str] | None = None
        link.before_drop.append(self._release_on_old_link)

    async def _subscribe(self, resolution: int) -> str:
        """Subscribe (stale ones released first) and keep the handle, even when the caller is cancelled
        while the robot answers: the subscription exists on the robot then, and must be released."""
        task = asyncio.ensure_future(self._subscribe_now(resolution))
        self._pending = task
        return await asyncio.shield(task)

    async def _subscribe_now(self, resolution: int) -> str:
        """A ``subscribeCamera`` whose answer was lost with the link may have subscribed on the robot:
        it is never simply repeated; the next pass releases what it made, before and after."""
        for attempt in (0, 1):
            await self._release_stale()
            try:
                handle = await self._link.call("ALVideoDevice", "subscribeCamera", CAMERA_NAME, K_TOP_CAMERA,
                                               resolution, K_BGR_COLOR_SPACE, self.fps, retry=RETRY_UNSENT)
            except RobotConnectionError:
                if attempt:
                    raise
                logger.warning("robot at %s: the link went while subscribing to the camera; subscribing again",
                               self._link.url)
                continue
            if not handle:
                raise RobotError(f"ALVideoDevice.subscribeCamera on {self._link.url} gave no handle: the camera "
                                 f"has too many subscribers (NAOqi allows six per name); restart NAOqi if it "
                                 f"persists")
            self.handle, self._generation = str(handle), self._link.generation
            if attempt:  # the lost call may have reached the robot only now
                await self._release_stale(keep=self.handle)
            logger.info("subscribed to the top camera of %s as %r (%s)", self._link.url, self.handle,
                        resolution_label(resolution))
            return self.handle
        raise AssertionError("unreachable")

    async def _release_stale(self, final: bool = False, keep: str | None = None) -> None:
        """Unsubscribe every ``pepper_coach*`` subscription on the robot but ``keep`` (none is in use)."""
        stale = [str(h) for h in await self._link.call("ALVideoDevice", "getSubscribers")
                 if str(h).startswith(CAMERA_NAME) and str(h) != keep]
        for handle in stale:
            await self._link.call("ALVideoDevice", "unsubscribe", handle)
        if stale and not final:
            self.released_stale.extend(stale)
            logger.warning("robot at %s: released %d camera subscription(s) left by earlier sessions or lost calls: %s",
                           self._link.url, len(stale), ", ".join(stale))
        elif stale:
            logger.info("robot at %s: released %s", self._link.url, ", ".join(stale))

    async def _unsubscribe(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None and not pending.done():  # a subscription the robot may be making now
            await asyncio.wait([pending], timeout=self._link.connect_timeout)
        handle, self.handle = self.handle, None
        if handle is not None and self._link.connected():
            await self._link.call("ALVideoDevice", "unsubscribe", handle)
            logger.info("released the camera subscription %r on %s", handle, self._link.url)

    def report(self) -> dict[str, Any]:
        """What the session report says about the camera: the resolution and what was measured."""
        return {"resolution": None if self.resolution is None else resolution_label(self.resolution),
                "measured_fps": {resolution_label(m.resolution): round(m.fps, 2) for m in self.measurements},
                "released_stale": list(self.released_stale)}

    async def _release_on_old_link(self) -> None:
        handle, self.handle = self.handle, None
        if handle is not None:
            await self._link.call_once("ALVideoDevice", "unsubscribe", handle)

    async def release(self) -> None:
        """Unsubscribe (if the link is up), and any ``pepper_coach*`` a cut-short call left; the next
        frame subscribes again."""
        async with self._lock:
            await self._unsubscribe()
            if self._link.connected():
                await self._release_stale(final=True)

    async def frame(self) -> np.ndarray | None:
        """The next frame as a 480x320 BGR image (None when the robot has none)."""
        async with self._lock:
            if self.resolution is None:
                self.resolution = await self._choose()
            for attempt in (0, 1):
                await self._link.ensure()
                if self.handle is not None and self._generation != self._link.generation:
                    self.handle = None  # made on a link since replaced: stale, released by the next subscription
                if self.handle is None:
                    await self._subscribe(self.resolution)
                try:
                    reply = await self._link.call("ALVideoDevice", "getImageRemote", self.handle, retry=RETRY_NEVER)
                except RobotConnectionError:
                    self.handle = None  # the link was re-made: its subscription, if any, is stale now
                    if attempt:
                        raise
                    continue
                image = decode_image(reply)
                if image is None:
                    return None
                self.last_image_time = image_time(reply)
                return fit_frame(image, crop=True)
        raise AssertionError("unreachable")

    async def measure(self, resolution: int, seconds: float) -> Measurement:
        """Pull frames at ``resolution`` for about ``seconds`` on a subscription of its own."""
        async with self._lock:
            return await self._measure(resolution, seconds)

    async def _measure(self, resolution: int, seconds: float) -> Measurement:
        await self._unsubscribe()
        handle = await self._subscribe(resolution)
        arrivals: list[float] = []
        started = time.monotonic()
        try:
            while time.monotonic() - started < seconds:
                reply = await self._link.call("ALVideoDevice", "getImageRemote", handle, retry=RETRY_NEVER)
                if decode_image(reply) is not None:
                    arrivals.append(time.monotonic())
        finally:
            try:
                await self._unsubscribe()
            except (RobotError, QiCallError) as exc:
                logger.warning("robot at %s: %s", self._link.url, exc)
        result = Measurement(resolution, len(arrivals), time.monotonic() - started, tuple(arrivals))
        self.measurements.append(result)
        logger.info("camera at %s: %.1f fps (%d frames)", resolution_label(resolution), result.fps, result.frames)
        return result

    async def _choose(self) -> int:
        """The largest resolution delivering ``min_fps``, else the fastest one (lock held)."""
        tried = []
        for resolution in AUTO_CANDIDATES:
            tried.append(await self._measure(resolution, self.probe_s))
            if tried[-1].fps >= self.min_fps:
                break
        best = next((m for m in tried if m.fps >= self.min_fps), max(tried, key=lambda m: m.fps))
        if best.fps < self.min_fps:
            logger.warning("camera at %s: no resolution gives %.0f fps; taking %s at %.1f fps", self._link.url,
                           self.min_fps, resolution_label(best.resolution), best.fps)
        return best.resolution
