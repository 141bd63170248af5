"""The simulated world around a coaching session: Pepper's slot, the world's clock, the person's
poses on the bus, and the faults a script injects.

- :class:`SimClock`: seconds running ``time_scale`` times faster than real time (the feedback
  service's clock in a simulation, so its timers keep their meaning in frames);
- :class:`PepperSlot`: the simulated Pepper, which a fault stops and replaces by a new one on the
  same port;
- :func:`publish_poses`: the simulated user's keypoints on ``coach/<robot>/pose`` at the script's
  frame rate, in simulated time;
- :func:`inject_faults`: the script's faults (:class:`sim.scenario.Fault`), each at a rep boundary,
  logged with how long the coach took to notice it and to recover.

The coach is seen only through what it shows (:class:`Coach`: reps counted, the triggers its
active state waits for), so the simulated world imports nothing of the controller.
"""
from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Any, Protocol

from adapters.robot import FRAME_HEIGHT, FRAME_WIDTH
from gwr.messages import Pose, key
from sim.pepper import FrameSource, SimulatedPepper
from sim.scenario import Scenario
from sim.user import SimulatedUser

logger = logging.getLogger(__name__)

FAULT_DETECT_S = 10.0  # longest wait for the controller to notice an injected fault
RECOVER_S = 10.0  # longest wait for the controller to be back once the fault is over


class Coach(Protocol):
    """What the world sees of the coaching session."""

    @property
    def count(self) -> int: ...

    def waits_for(self, trigger: str) -> bool: ...


class ServiceSlot(Protocol):
    """The feedback service as a fault sees it."""

    def up(self) -> None: ...

    async def down(self) -> None: ...


CAMERA_BUFFER_S = 0.1  # real seconds a simulated camera frame may wait for the publisher before it is lost


class SimClock:
    """Monotonic seconds running ``scale`` times faster than real time."""

    def __init__(self, scale: float) -> None:
        self.scale, self._t0 = scale, time.monotonic()

    def __call__(self) -> float:
        return self.at(time.monotonic())

    def at(self, monotonic: float) -> float:
        """The simulated time at ``time.monotonic()`` reading ``monotonic``."""
        return (monotonic - self._t0) * self.scale


class PepperSlot:
    """The simulated Pepper, which a fault may stop and replace by a new one on the same port."""

    def __init__(self, frame_source: FrameSource | None = None) -> None:
        self.instances: list[SimulatedPepper] = [SimulatedPepper(frame_source=frame_source).start()]

    @property
    def current(self) -> SimulatedPepper:
        return self.instances[-1]

    async def drop(self, seconds: float) -> None:
        """Stop the robot, wait, start a new one on the same port (retried while the port is busy)."""
        old = self.current
        port = old.port
        await asyncio.to_thread(old.stop)
        await asyncio.sleep(seconds)
        for _attempt in range(50):
            try:
                self.instances.append(SimulatedPepper(port, frame_source=old.frame_source,
                                                      speech_seconds=old.speech_seconds).start())
                return
            except RuntimeError as exc:
                logger.debug("port %d not free yet (%s)", port, exc)
                await asyncio.sleep(0.1)
        raise OSError(f"simulated Pepper: port {port} stayed busy")

    def calls(self) -> list[str]:
        """Every NAOqi call of every instance, as ``Service.method``, in order."""
        return [f"{c.service}.{c.method}" for p in self.instances for c in p.calls]

    def said(self) -> list[str]:
        return [c.args[0] for p in self.instances for c in p.calls_to("ALTextToSpeech", "say")]

    def report(self) -> dict[str, Any]:
        """What the report says of the simulated Pepper: its calls and the settings it was left in."""
        pepper = self.current
        return {"calls": self.calls(), "instances": len(self.instances), "link": pepper.link_name,
                "tablet_visible": pepper.tablet_visible, "awareness_enabled": pepper.awareness_enabled,
                "life_state": pepper.life_state, "abilities": dict(pepper.abilities)}

    def stop(self) -> None:
        self.current.stop()


async def publish_poses(bus: Any, robot_id: str, user: SimulatedUser, scenario: Scenario, clock: SimClock,
                        world: dict[str, Any]) -> None:
    """Publish the user's keypoints at ``scenario.fps`` in simulated time (``world["poses_out"]`` counts).

    The user moves one frame a period, so each frame is stamped with the time it is due, as a
    camera stamps the time it took a frame (stamped when sent, a starved machine's late burst of
    frames read as a person moving faster); a frame more than ``CAMERA_BUFFER_S`` late is dropped,
    as a camera whose reader fell behind loses frames (``world["poses_dropped"]`` counts), so the
    frames sent keep pace with the wall clock (a person stepping out is away as long as scripted)."""
    pose_key = key(robot_id, "pose")
    period = 1.0 / (scenario.fps * scenario.time_scale)
    due = time.monotonic()
    seq = 0
    while True:
        frame = user.next_frame()
        if time.monotonic() - due <= CAMERA_BUFFER_S:
            bus.publish(pose_key, Pose.of(seq, clock.at(due), frame, FRAME_WIDTH, FRAME_HEIGHT).to_dict())
            world["poses_out"] = world.get("poses_out", 0) + 1
        else:
            world["poses_dropped"] = world.get("poses_dropped", 0) + 1
        seq += 1
        due += period
        await asyncio.sleep(max(0.0, due - time.monotonic()))


async def until(predicate: Callable[[], bool], timeout: float, step: float = 0.01,
                since: float | None = None) -> float | None:
    """Seconds (since ``since``, default now) until ``predicate()`` holds (polled), or None after ``timeout``."""
    t0 = time.monotonic() if since is None else since
    while not predicate():
        if time.monotonic() - t0 > timeout:
            return None
        await asyncio.sleep(step)
    return round(time.monotonic() - t0, 3)


async def inject_faults(scenario: Scenario, world: dict[str, Any]) -> None:
    """Inject the script's faults, each at a rep boundary: the coach waits for the next rep and has
    counted every rep the user did. ``world`` holds ``session``, ``user``, ``clock``, ``service``,
    ``peppers``; each fault's entry is appended to ``world["faults"]``.

    A fault is noticed when the coach waits for what ends it (``service_back``, ``person_back``),
    and over when it waits for a rep again."""
    session: Coach = world["session"]
    user: SimulatedUser = world["user"]
    clock: SimClock = world["clock"]

    def at_rest() -> bool:
        return session.waits_for("rep_done")

    for fault in sorted(scenario.faults, key=lambda f: (f.at_s or 0.0, f.after_rep)):
        await until(lambda f=fault: at_rest() and session.count >= f.after_rep
                    and session.count == user.reps_done and clock() >= (f.at_s or 0.0), float("inf"), 0.02)
        entry: dict[str, Any] = {"kind": fault.kind, "after_rep": session.count, "at_s": round(clock(), 2),
                                 "seconds": fault.seconds}
        logger.info("fault: %s for %.1f s after rep %d", fault.kind, fault.seconds, session.count)
        away = fault.seconds / scenario.time_scale
        injected = time.monotonic()
        if fault.kind == "service_down":
            service: ServiceSlot = world["service"]
            await service.down()
            entry["detected_s"] = await until(lambda: session.waits_for("service_back"), FAULT_DETECT_S,
                                              since=injected)
            await asyncio.sleep(away)
            service.up()
            entry["recovered_s"] = await until(lambda: not session.waits_for("service_back"), RECOVER_S)
        elif fault.kind == "naoqi_drop":
            peppers: PepperSlot = world["peppers"]
            await peppers.drop(away)
            world["pepper"] = peppers.current
            entry["recovered_s"] = await until(lambda: bool(peppers.current.calls), FAULT_DETECT_S)
        elif fault.kind == "person_leaves":
            user.leave_for(round(fault.seconds * scenario.fps))
            entry["detected_s"] = await until(lambda: session.waits_for("person_back"), FAULT_DETECT_S,
                                              since=injected)
            entry["recovered_s"] = await until(at_rest, away + FAULT_DETECT_S)
        world["faults"].append(entry)
        logger.info("fault %s: %s", fault.kind, entry)
