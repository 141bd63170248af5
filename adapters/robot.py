"""The robot interface the controller talks to, and an in-memory robot for its unit tests.

The controller never imports NAOqi: it holds a :class:`Robot` (``NaoqiRobot`` on a real or simulated
Pepper, :class:`FakeRobot` in unit tests) and awaits its coroutines from its asyncio loop. Gestures are
arm-only keyframe specs (:mod:`adapters.gestures`), checked by :func:`validate_gesture` before any
backend moves. Frames are the paper's 480x320 (``FRAME_WIDTH`` x ``FRAME_HEIGHT``, :mod:`gwr.params`).
"""

from __future__ import annotations

import abc
import asyncio
import logging
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from typing import Self

import numpy as np

from adapters.gestures import (
    ARM_JOINT_LIMITS,
    ARM_JOINTS,
    GESTURE_ANIMATION_PREFIX,
    Gesture,
    GestureError,
    validate_gesture,
)
from gwr.params import FRAME_HEIGHT, FRAME_WIDTH

__all__ = ["ARM_JOINTS", "ARM_JOINT_LIMITS", "BODY_LANGUAGE_MODES", "FRAME_HEIGHT", "FRAME_WIDTH",
           "GESTURE_ANIMATION_PREFIX", "HEAD_TOUCH_KEYS", "FakeRobot", "Gesture", "GestureError", "Robot",
           "RobotConnectionError", "RobotError", "TouchCallback", "check_body_language", "grey_frame",
           "validate_gesture", "validate_url"]

logger = logging.getLogger(__name__)

TouchCallback = Callable[[str], None]
"""Called on the event loop with the sensor name (e.g. ``"FrontTactilTouched"``) when it is pressed."""

HEAD_TOUCH_KEYS = ("FrontTactilTouched", "MiddleTactilTouched", "RearTactilTouched")
"""ALMemory keys of Pepper's three head tactile sensors (value 1.0 pressed, 0.0 released)."""

BODY_LANGUAGE_MODES = ("disabled", "random", "contextual")
"""ALAnimatedSpeech ``bodyLanguageMode`` values; ``"disabled"`` keeps the body still while speaking."""

class RobotError(RuntimeError):
    """A robot call failed (the robot refused it or it could not be delivered)."""


class RobotConnectionError(RobotError):
    """The robot could not be reached, or the link dropped while a call was under way."""


def check_body_language(mode: str) -> str:
    """Return ``mode`` if it is an ALAnimatedSpeech body language mode, else raise ValueError."""
    if mode not in BODY_LANGUAGE_MODES:
        raise ValueError(f"body_language {mode!r} must be one of {BODY_LANGUAGE_MODES}")
    return mode


def grey_frame(width: int = FRAME_WIDTH, height: int = FRAME_HEIGHT) -> np.ndarray:
    """A plain mid-grey BGR frame, the default picture of a simulated camera."""
    return np.full((height, width, 3), 128, dtype=np.uint8)


class Robot(abc.ABC):
    """What the coaching controller may ask of Pepper. Every method is a coroutine for its event loop.

    Speech and gestures return when the robot has finished them, so a caller that wants to keep
    its state machine responsive runs them as tasks. Touch callbacks are called on the loop.
    """

    async def connect(self) -> None:
        """Reach the robot (a no-op for robots that need no link)."""

    @abc.abstractmethod
    async def say(self, text: str, language: str | None = None) -> None:
        """Speak ``text`` without moving."""

    @abc.abstractmethod
    async def animated_say(self, text: str, language: str | None = None, *,
                           body_language: str = "disabled") -> None:
        """Speak ``text``; ``body_language`` is an ALAnimatedSpeech mode (see BODY_LANGUAGE_MODES)."""

    @abc.abstractmethod
    async def gesture(self, spec: Mapping[str, Any] | Gesture) -> None:
        """Play an arm gesture (see :func:`validate_gesture`); refused before any motion if invalid."""

    @abc.abstractmethod
    async def show_tablet(self, url: str) -> None:
        """Show the web page at ``url`` on the tablet."""

    @abc.abstractmethod
    async def hide_tablet(self) -> None:
        """Hide the tablet's web view."""

    @abc.abstractmethod
    async def get_frame(self) -> np.ndarray | None:
        """The latest top-camera frame, ``(FRAME_HEIGHT, FRAME_WIDTH, 3)`` BGR uint8, or None."""

    def frame_time(self) -> float | None:
        """When the robot's camera took the last frame :meth:`get_frame` returned, on the robot's
        clock (seconds), when the robot says; None otherwise (the caller then stamps it itself)."""
        return None

    @abc.abstractmethod
    def on_touch(self, callback: TouchCallback) -> None:
        """Call ``callback(sensor)`` on the loop whenever a head tactile sensor is pressed."""

    @abc.abstractmethod
    async def prepare(self) -> None:
        """Save awareness/autonomous-life settings and make the robot stand still for the session."""

    @abc.abstractmethod
    async def restore(self) -> None:
        """Put back what :meth:`prepare` changed."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Release the camera and the link; the robot is unusable afterwards."""

    async def __aenter__(self) -> Self:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


def validate_url(url: str) -> str:
    """Return ``url`` if the tablet can load it (http or https), else raise ValueError."""
    if not isinstance(url, str) or not url.startswith(("http://", "https://")):
        raise ValueError(f"tablet url {url!r} must start with http:// or https://")
    return url


class FakeRobot(Robot):
    """An in-memory robot that records every call, for unit tests of the controller.

    ``calls`` holds ``(method, args, monotonic time)``; ``frame_source`` gives the camera picture;
    :meth:`touch` presses a head sensor. ``awareness``/``life_state`` mimic the settings that
    :meth:`prepare` and :meth:`restore` change on a real Pepper.
    """

    def __init__(self, frame_source: Callable[[], np.ndarray | None] | None = None) -> None:
        self.frame_source = frame_source or grey_frame
        self.calls: list[tuple[str, tuple[Any, ...], float]] = []
        self.tablet_url: str | None = None
        self.awareness = True
        self.life_state = "solitary"
        self.closed = False
        self._callbacks: list[TouchCallback] = []
        self._saved: tuple[bool, str] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    def _record(self, method: str, *args: Any) -> None:
        if self.closed:
            raise RobotError(f"{method}: robot is closed")
        self.calls.append((method, args, time.monotonic()))

    def methods(self) -> list[str]:
        """Names of the calls made so far, in order."""
        return [c[0] for c in self.calls]

    async def connect(self) -> None:
        self._loop = asyncio.get_running_loop()

    async def say(self, text: str, language: str | None = None) -> None:
        self._record("say", text, language)

    async def animated_say(self, text: str, language: str | None = None, *,
                           body_language: str = "disabled") -> None:
        self._record("animated_say", text, language, check_body_language(body_language))

    async def gesture(self, spec: Mapping[str, Any] | Gesture) -> None:
        self._record("gesture", validate_gesture(spec))

    async def show_tablet(self, url: str) -> None:
        self._record("show_tablet", validate_url(url))
        self.tablet_url = url

    async def hide_tablet(self) -> None:
        self._record("hide_tablet")
        self.tablet_url = None

    async def get_frame(self) -> np.ndarray | None:
        self._record("get_frame")
        return self.frame_source()

    def on_touch(self, callback: TouchCallback) -> None:
        self._callbacks.append(callback)

    def touch(self, sensor: str = "FrontTactilTouched") -> None:
        """Press a head sensor: callbacks run on the loop (thread-safe), as NaoqiRobot's do."""
        loop = self._loop
        for cb in list(self._callbacks):
            if loop is not None and not loop.is_closed():
                loop.call_soon_threadsafe(cb, sensor)
            else:
                cb(sensor)

    async def prepare(self) -> None:
        self._record("prepare")
        if self._saved is None:
            self._saved = (self.awareness, self.life_state)
        self.awareness = False

    async def restore(self) -> None:
        self._record("restore")
        if self._saved is not None:
            self.awareness, self.life_state = self._saved
            self._saved = None

    async def close(self) -> None:
        self.closed = True
        self._callbacks.clear()
