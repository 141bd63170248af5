"""One camera, several consumers: a task pulls the robot's frames and every consumer shares them.

The pose loop and the tablet's live view both need the camera. Each asking the robot for frames
would subscribe twice and halve the rate a Wi-Fi link gives; instead a :class:`FrameFeed` is the
only caller of ``robot.get_frame()`` (one ``getImageRemote`` per frame): the pose loop awaits each
new frame with :meth:`FrameFeed.next`, the live view draws the latest with :meth:`FrameFeed.latest`.
Each frame is stamped with the time the robot's camera took it, on the local clock: the image's
own stamp (NAOqi's ALImage carries the robot's time) shifted by the robot-to-local clock offset
the feed keeps, so that neither the Wi-Fi transfer nor a request queued behind the link's frame
rate — 50-150 ms, varying frame to frame — ends up in the time between poses, which the phase
tracker reads as the person's tempo. A robot that gives no image time gets the time the frame
was asked for. Frames are numbered; the feed measures the rate they arrive at.
"""
from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from adapters.robot import FRAME_HEIGHT, FRAME_WIDTH, Robot, RobotConnectionError

logger = logging.getLogger(__name__)

NO_FRAME_WAIT_S = 0.05  # the robot had no image: ask again after this
ERROR_WAIT_S = 0.5  # a failed frame (robot busy, link being re-made): ask again after this
RATE_WINDOW = 30  # frames over which the rate is measured


def fit_frame(image: np.ndarray, width: int = FRAME_WIDTH, height: int = FRAME_HEIGHT, *,
              crop: bool = False) -> np.ndarray:
    """``image`` scaled into ``width`` x ``height`` keeping its aspect: whole, centred on black bars
    (a recording fitted into the coach's frame, a simulated camera's lower resolution), or with
    ``crop`` centre-cropped to that aspect first so that it fills the frame (a robot's camera image
    made the coach's 480x320 frame)."""
    h, w = image.shape[:2]
    if crop:
        if w * height > h * width:  # too wide: crop columns
            crop_w = round(h * width / height)
            x0 = (w - crop_w) // 2
            image = image[:, x0:x0 + crop_w]
        else:  # too tall: crop rows
            crop_h = round(w * height / width)
            y0 = (h - crop_h) // 2
            image = image[y0:y0 + crop_h]
        if image.shape[:2] != (height, width):
            image = _resized(image, width, height)
        return np.ascontiguousarray(image)
    scale = min(width / w, height / h)
    new_w, new_h = max(1, round(w * scale)), max(1, round(h * scale))
    out = np.zeros((height, width, 3), dtype=np.uint8)
    top, left = (height - new_h) // 2, (width - new_w) // 2
    out[top:top + new_h, left:left + new_w] = _resized(image, new_w, new_h)
    return out


def _resized(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area averaging when shrinking, linear when enlarging."""
    shrinking = image.shape[1] > width or (image.shape[1] == width and image.shape[0] > height)
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)


@dataclass(frozen=True)
class Frame:
    """A camera frame: its number in the feed (1-based), when it was taken (local monotonic s), the image."""

    seq: int
    taken: float
    image: np.ndarray


class FrameFeed:
    """Pulls ``robot.get_frame()`` in a task as fast as frames come; consumers share each frame."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.frames = 0
        self.errors = 0
        self.last_error: str | None = None
        self._first_at: float | None = None
        self._last_at: float | None = None
        self._latest: Frame | None = None
        self._arrivals: deque[float] = deque(maxlen=RATE_WINDOW)
        self._offset: float | None = None  # local minus robot clock, from the least delayed frame
        self._changed: asyncio.Condition | None = None
        self._task: asyncio.Task[None] | None = None

    def start(self) -> FrameFeed:
        """Start pulling frames on the running loop."""
        self._changed = asyncio.Condition()
        self._task = asyncio.get_running_loop().create_task(self._pull())
        return self

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None

    def latest(self) -> Frame | None:
        return self._latest

    async def next(self, after: int = 0) -> Frame:
        """The first frame numbered above ``after`` (waits for it)."""
        assert self._changed is not None, "FrameFeed not started"
        async with self._changed:
            await self._changed.wait_for(lambda: self._latest is not None and self._latest.seq > after)
            return self._latest

    @property
    def fps(self) -> float:
        """Frames a second over the last :data:`RATE_WINDOW` frames (0 before two)."""
        if len(self._arrivals) < 2:
            return 0.0
        span = self._arrivals[-1] - self._arrivals[0]
        return (len(self._arrivals) - 1) / span if span > 0 else 0.0

    @property
    def mean_fps(self) -> float:
        """Frames a second from the first frame to the last."""
        if self.frames < 2 or self._first_at is None or self._last_at == self._first_at:
            return 0.0
        return (self.frames - 1) / (self._last_at - self._first_at)

    def stats(self) -> dict[str, Any]:
        """What the report says about the camera feed."""
        return {"frames": self.frames, "fps": round(self.mean_fps, 2), "errors": self.errors,
                "last_error": self.last_error}

    def _local_time(self, robot_time: float | None, asked: float, arrived: float) -> float:
        """The local time a frame was taken at: its robot time plus the clock offset (the smallest
        arrival-minus-robot-time seen, i.e. the least delayed frame's; never later than it arrived)."""
        if robot_time is None:
            return asked
        offset = arrived - robot_time
        if self._offset is None or offset < self._offset:
            self._offset = offset
        return min(robot_time + self._offset, arrived)

    async def _pull(self) -> None:
        assert self._changed is not None
        while True:
            asked = time.monotonic()
            try:
                image = await self.robot.get_frame()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001 - the feed outlives a camera hiccup or a lost link
                self.errors += 1
                self.last_error = str(exc)
                level = logging.WARNING if self.errors <= 3 or isinstance(exc, RobotConnectionError) else logging.DEBUG
                logger.log(level, "camera: no frame (%s); %d failed so far", exc, self.errors)
                await asyncio.sleep(ERROR_WAIT_S)
                continue
            if image is None:
                await asyncio.sleep(NO_FRAME_WAIT_S)
                continue
            self.frames += 1
            self._last_at = time.monotonic()
            taken = self._local_time(self.robot.frame_time(), asked, self._last_at)
            if self._first_at is None:
                self._first_at = self._last_at
            self._arrivals.append(self._last_at)
            async with self._changed:
                self._latest = Frame(self.frames, taken, image)
                self._changed.notify_all()
