"""Autonomous Life during a session: the head (and the camera in it) stays still, and nothing takes focus.

The strategy, for a robot found in each Autonomous Life state:

- ``solitary`` (a Pepper left alone): the abilities that move the head (BasicAwareness,
  BackgroundMovement, ListeningMovement, SpeakingMovement) are switched off, then the state is set to
  ``disabled`` and the robot woken up (``ALMotion.wakeUp``). "disabled" also stops the Autonomous
  Launchpad, which in "solitary" may focus another activity when it sees a person -- and a person
  stands in front of the robot for the whole session. Restored: the abilities, then ``solitary``.
- ``disabled``: the abilities are switched off (they are on again when life restarts) and the robot
  woken up if it rests; restored: the abilities, and ``rest`` if it was resting.
- ``interactive`` or ``safeguard`` (an activity holds the robot, or its safety reflexes do): the
  state is left alone -- ``setState`` refuses both, so it could never be put back -- and only the
  abilities are switched off; a warning says an activity may still act during the session.

``setState`` is only ever asked for "disabled" or "solitary", the two states NAOqi lets a client set.
Every step tolerates a refusal (logged, kept in :attr:`Autonomy.problems`) and the next one runs;
only a lost link stops the sequence.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable
from typing import Any

from adapters.naoqi_link import NaoqiLink
from adapters.robot import RobotConnectionError, RobotError

logger = logging.getLogger(__name__)

STILL_ABILITIES = ("BasicAwareness", "BackgroundMovement", "ListeningMovement", "SpeakingMovement")
"""Autonomous abilities that move the head on their own; off during a session."""
SETTABLE_STATES = ("solitary", "disabled")


class Autonomy:
    """Saves, changes and restores what moves the robot on its own, through ``link``."""

    def __init__(self, link: NaoqiLink) -> None:
        self._link = link
        self.saved: dict[str, Any] | None = None
        self.problems: list[str] = []

    async def _step(self, what: str, call: Awaitable[Any], default: Any = None) -> Any:
        """Await one NAOqi call; a refusal is logged and kept, and ``default`` returned."""
        try:
            return await call
        except RobotConnectionError:
            raise
        except RobotError as exc:
            logger.warning("robot at %s: %s refused: %s", self._link.url, what, exc)
            self.problems.append(f"{what}: {exc}")
            return default

    async def _read(self) -> dict[str, Any]:
        call = self._link.call
        state = await self._step("ALAutonomousLife.getState", call("ALAutonomousLife", "getState"))
        abilities = {}
        for name in STILL_ABILITIES:
            enabled = await self._step(f"ability {name}",
                                       call("ALAutonomousLife", "getAutonomousAbilityEnabled", name))
            if enabled is not None:
                abilities[name] = bool(enabled)
        awareness = await self._step("ALBasicAwareness.isEnabled", call("ALBasicAwareness", "isEnabled"))
        awake = await self._step("ALMotion.robotIsWakeUp", call("ALMotion", "robotIsWakeUp"), True)
        return {"life_state": state, "abilities": abilities,
                "awareness": None if awareness is None else bool(awareness), "awake": bool(awake)}

    async def prepare(self) -> None:
        """Save the settings (once) and make the robot still for the session."""
        if self.saved is None:
            self.saved = await self._read()
            logger.info("robot at %s: saved %s", self._link.url, self.saved)
            if self.saved["life_state"] in ("interactive", "safeguard"):
                logger.warning("robot at %s: Autonomous Life is %r (an activity or the safety reflexes hold the "
                               "robot); left as it is, only the head-moving abilities are switched off",
                               self._link.url, self.saved["life_state"])
        await self.apply()

    async def apply(self) -> None:
        """The session's settings (again after a reconnect: a rebooted robot has its own)."""
        if self.saved is None:
            return
        call = self._link.call
        for name in self.saved["abilities"]:
            await self._step(f"ability {name} off",
                             call("ALAutonomousLife", "setAutonomousAbilityEnabled", name, False))
        await self._step("ALBasicAwareness.setEnabled(False)", call("ALBasicAwareness", "setEnabled", False))
        now = await self._step("ALAutonomousLife.getState", call("ALAutonomousLife", "getState"))
        if now == "solitary":
            await self._step("setState disabled", call("ALAutonomousLife", "setState", "disabled"))
        await self._step("ALMotion.wakeUp", call("ALMotion", "wakeUp"))

    async def restore(self) -> None:
        """Put back what :meth:`prepare` found, each step on its own."""
        saved, self.saved = self.saved, None
        if saved is None:
            return
        call = self._link.call
        for name, enabled in saved["abilities"].items():
            await self._step(f"ability {name} back", call("ALAutonomousLife", "setAutonomousAbilityEnabled", name,
                                                          enabled))
        if saved["awareness"] is not None:
            await self._step("ALBasicAwareness.setEnabled", call("ALBasicAwareness", "setEnabled", saved["awareness"]))
        state = saved["life_state"]
        now = await self._step("ALAutonomousLife.getState", call("ALAutonomousLife", "getState"))
        if state in SETTABLE_STATES and now != state:
            await self._step(f"setState {state}", call("ALAutonomousLife", "setState", state))
        if state == "disabled" and not saved["awake"]:
            await self._step("ALMotion.rest", call("ALMotion", "rest"))
        logger.info("robot at %s: restored %s", self._link.url, saved)
