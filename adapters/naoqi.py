"""The :class:`~adapters.robot.Robot` interface over NAOqi, through libqi-python's ``qi`` module.

The link (URLs, login, backoff, retries) is :mod:`adapters.naoqi_link`, the camera
:mod:`adapters.naoqi_camera`, Autonomous Life :mod:`adapters.naoqi_autonomy`; this module puts them
together with speech, gestures, the tablet and the head's touch sensors. A speech or gesture call
that may already have reached the robot when the link dropped is not repeated (it could say a
sentence twice): it fails with :class:`~adapters.robot.RobotConnectionError` and the caller decides.

The tablet: some NAOqi 2.9 robots have no ``ALTabletService``; then showing a page is skipped with
one warning and the session goes on with speech and gestures.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Mapping
from typing import Any

import numpy as np

from adapters.naoqi_autonomy import Autonomy
from adapters.naoqi_camera import DEFAULT_RESOLUTION, NaoqiCamera
from adapters.naoqi_link import (
    ENV_TOKEN,
    ENV_USER,
    RETRY_UNSENT,
    NaoqiLink,
    QiCallError,
    quiet_qi_logs,
    redact_url,
    split_url,
)
from adapters.robot import (
    HEAD_TOUCH_KEYS,
    Gesture,
    Robot,
    RobotError,
    TouchCallback,
    check_body_language,
    validate_gesture,
    validate_url,
)

logger = logging.getLogger(__name__)

__all__ = ["ENV_TOKEN", "ENV_USER", "NaoqiRobot", "quiet_qi_logs", "redact_url", "split_url"]

TABLET = "ALTabletService"


class NaoqiRobot(Robot):
    """Pepper through NAOqi at ``url`` (``tcp://HOST:9559``, or ``tcps://nao:PASSWORD@HOST:9503`` on 2.9).

    ``camera_resolution``: an ALVideoDevice resolution (kQVGA by default) or None to choose by
    measuring the link (see :mod:`adapters.naoqi_camera`). Link options: see
    :class:`~adapters.naoqi_link.NaoqiLink`.
    """

    def __init__(self, url: str, *, user: str | None = None, token: str | None = None,
                 loop: asyncio.AbstractEventLoop | None = None, attempts: int = 5, backoff: float = 0.2,
                 max_backoff: float = 5.0, connect_timeout: float = 10.0,
                 touch_keys: tuple[str, ...] = HEAD_TOUCH_KEYS, camera_resolution: int | None = DEFAULT_RESOLUTION,
                 camera_fps: int = 15) -> None:
        self.link = NaoqiLink(url, user=user, token=token, loop=loop, attempts=attempts, backoff=backoff,
                              max_backoff=max_backoff, connect_timeout=connect_timeout)
        self.camera = NaoqiCamera(self.link, resolution=camera_resolution, fps=camera_fps)
        self.autonomy = Autonomy(self.link)
        self._touch_keys = tuple(touch_keys)
        self._touch_callbacks: list[TouchCallback] = []
        self._touch_links: list[tuple[Any, Any]] = []  # (ALMemory subscriber, signal link id)
        self._tablet_url: str | None = None  # shown again after a reconnect
        self._tablet_missing = False
        self._prepared = False
        self.link.on_connected.append(self._after_connect)
        self.link.before_drop.append(self._forget_touch)

    @property
    def url(self) -> str:
        """The robot URL with no credentials in it."""
        return self.link.url

    def __repr__(self) -> str:
        return f"NaoqiRobot({self.url!r}, auth={'on' if self.link.authenticated else 'off'})"

    async def connect(self) -> None:
        """Open the link, trying ``attempts`` times with exponential backoff."""
        await self.link.connect()

    async def _after_connect(self) -> None:
        """Re-establish what a fresh NAOqi link lacks: touch subscriptions, the still posture, and
        the tablet page (a restarted robot shows nothing)."""
        self._touch_links.clear()
        await self._subscribe_touch()
        if self._prepared:
            try:
                await self.autonomy.apply()
            except RobotError as exc:
                logger.warning("robot at %s: could not re-apply session settings: %s", self.url, exc)
        if self._tablet_url is not None:
            try:
                await self.link.call(TABLET, "showWebview", self._tablet_url)
            except RobotError as exc:
                logger.warning("robot at %s: could not show the tablet page again: %s", self.url, exc)

    async def _forget_touch(self) -> None:
        self._touch_links.clear()

    # -- speech, gestures, tablet -------------------------------------------------------------

    async def say(self, text: str, language: str | None = None) -> None:
        _check_text(text)
        args = (text,) if language is None else (text, language)
        await self.link.call("ALTextToSpeech", "say", *args, retry=RETRY_UNSENT)

    async def animated_say(self, text: str, language: str | None = None, *,
                           body_language: str = "disabled") -> None:
        _check_text(text)
        configuration = {"bodyLanguageMode": check_body_language(body_language)}
        if language is not None:  # ALAnimatedSpeech speaks in the TTS language
            await self.link.call("ALTextToSpeech", "setLanguage", language)
        await self.link.call("ALAnimatedSpeech", "say", text, configuration, retry=RETRY_UNSENT)

    async def gesture(self, spec: Mapping[str, Any] | Gesture) -> None:
        g = validate_gesture(spec)
        if g.animation is not None:
            await self.link.call("ALAnimationPlayer", "run", g.animation, retry=RETRY_UNSENT)
            return
        await self.link.call("ALMotion", "angleInterpolation", list(g.names), [list(a) for a in g.angles],
                             [list(t) for t in g.times], True, retry=RETRY_UNSENT)

    async def has_tablet(self) -> bool:
        """Whether the robot has ``ALTabletService`` (some NAOqi 2.9 robots do not)."""
        present = await self.link.has_service(TABLET)
        if not present:
            self._warn_no_tablet()
        return present

    def _warn_no_tablet(self) -> None:
        if not self._tablet_missing:
            self._tablet_missing = True
            logger.warning("robot at %s has no %s: no live view on its tablet; the session goes on with speech "
                           "and gestures", self.url, TABLET)

    async def tablet_wifi(self) -> str | None:
        """``ALTabletService.getWifiStatus()`` (IDLE, SCANNING, DISCONNECTED, CONNECTED); None without a tablet."""
        if not await self.has_tablet():
            return None
        return str(await self.link.call(TABLET, "getWifiStatus"))

    async def show_tablet(self, url: str) -> None:
        validate_url(url)
        if self._tablet_missing or not await self.has_tablet():
            return
        if await self.link.call(TABLET, "showWebview", url) is False:
            raise RobotError(f"ALTabletService.showWebview refused {url!r}")
        self._tablet_url = url

    async def hide_tablet(self) -> None:
        self._tablet_url = None
        if self._tablet_missing or not await self.has_tablet():
            return
        await self.link.call(TABLET, "hideWebview")

    # -- camera, robot facts ----------------------------------------------------------------------

    async def get_frame(self) -> np.ndarray | None:
        return await self.camera.frame()

    def frame_time(self) -> float | None:
        return self.camera.last_image_time

    async def languages(self) -> list[str]:
        """The TTS languages installed on the robot."""
        return [str(lang) for lang in await self.link.call("ALTextToSpeech", "getAvailableLanguages")]

    async def battery(self) -> int:
        """The battery charge in percent."""
        return int(await self.link.call("ALBattery", "getBatteryCharge"))

    async def system_version(self) -> str:
        return str(await self.link.call("ALSystem", "systemVersion"))

    # -- touch ------------------------------------------------------------------------------------

    def on_touch(self, callback: TouchCallback) -> None:
        self._touch_callbacks.append(callback)

    async def _subscribe_touch(self) -> None:
        for key in self._touch_keys:
            try:
                subscriber = await self.link.call("ALMemory", "subscriber", key)
                link = await self.link.wait(subscriber.signal.connect(self._touch_handler(key), _async=True), key)
            except (RobotError, QiCallError, AttributeError) as exc:
                logger.warning("robot at %s: cannot subscribe to %s: %s", self.url, key, exc)
                continue
            self._touch_links.append((subscriber, link))

    def _touch_handler(self, key: str) -> Any:
        def on_value(value: Any) -> None:  # runs on a qi thread
            if value and not self.link.closed:
                try:
                    self.link.loop.call_soon_threadsafe(self._dispatch_touch, key)
                except RuntimeError:
                    pass
        return on_value

    def _dispatch_touch(self, key: str) -> None:
        for callback in list(self._touch_callbacks):
            try:
                callback(key)
            except Exception:
                logger.exception("touch callback %r failed on %s", callback, key)

    # -- session settings -----------------------------------------------------------------------

    async def prepare(self) -> None:
        self._prepared = True
        await self.autonomy.prepare()

    async def restore(self) -> None:
        self._prepared = False
        await self.autonomy.restore()

    async def close(self) -> None:
        """Restore session settings and release the camera (each on its own, best effort), then close."""
        if self.link.closed:
            return
        try:
            if self.link.connected() and self._prepared:
                try:
                    await self.restore()
                except RobotError as exc:
                    logger.warning("robot at %s: settings not restored: %s", self.url, exc)
        finally:
            try:
                await self.camera.release()
            except (RobotError, QiCallError) as exc:
                logger.warning("robot at %s: camera subscription not released: %s", self.url, exc)
            finally:
                await self._close_link()

    async def _close_link(self) -> None:
        if self.link.connected():
            for subscriber, link in self._touch_links:
                try:
                    await self.link.wait(subscriber.signal.disconnect(link, _async=True), "disconnect")
                except (QiCallError, RuntimeError) as exc:
                    logger.debug("robot at %s: touch unsubscribe: %s", self.url, exc)
        await self.link.close()
        self._touch_callbacks.clear()
        self._touch_links.clear()  # drop the remote objects now, not at interpreter shutdown
        logger.info("closed the link to robot at %s", self.url)


def _check_text(text: str) -> None:
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"speech text must be a non-empty string, got {text!r}")
