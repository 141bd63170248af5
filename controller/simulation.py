"""A scripted coaching session in a simulated world, end to end (``coach simulate`` and ``coach demo``).

Everything real except the person and the robot's body: the simulated Pepper serves NAOqi over qi
on loopback and the controller reaches it through :class:`~adapters.naoqi.NaoqiRobot`; the feedback
service and the controller each have their own Zenoh session on loopback; the tablet page is served
by a :class:`~adapters.tablet.TabletServer` the robot's tablet is pointed at. The simulated user
(:mod:`sim.user`) is fed the states the coach enters and its keypoints are published on
``coach/<robot>/pose`` at the script's frame rate, ``time_scale`` times faster than real time (the
feedback service's clock runs at the same pace, so its timers keep their meaning in frames).
The simulated Pepper's camera shows the user rendered (:func:`sim.render.pose_camera`) in the pose
published last, so the tablet's overlay is drawn over the body it was measured on.
With ``service: process`` the feedback service is a ``coach serve`` subprocess instead (real time).

Faults (``faults:`` in the script) are injected at rep boundaries by :func:`sim.world.inject_faults`.
The session's parts, its stop signals and its report are :mod:`controller.host`'s, as for ``coach run``.
"""
from __future__ import annotations

import argparse
import asyncio
import dataclasses
import logging
import time
from collections.abc import Awaitable, Callable
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any

from adapters.frames import FrameFeed
from adapters.naoqi import NaoqiRobot
from adapters.tablet import TabletServer
from adapters.zenoh_bus import ZenohBus
from adapters.zenoh_config import default_config
from behaviours.schema import Behaviour
from controller.host import (
    InProcessService,
    Place,
    ServiceHost,
    ServiceProcess,
    coach,
    conclude,
    open_session,
    release,
    undo_later,
    wait_for_service,
)
from controller.lifecycle import StopSignals
from controller.models import simulated_expert_model
from controller.userdata import add_user_data_options, session_exercise
from gwr.messages import key
from gwr.profiles import profile_path
from gwr.store import load_model, profile_subnodes, save_model, save_profile
from gwr.subnode import SubnodeGWR
from sim.dataset import generate
from sim.render import pose_camera
from sim.scenario import Scenario
from sim.world import PepperSlot, SimClock, inject_faults, publish_poses

logger = logging.getLogger(__name__)

Observer = Callable[[dict[str, Any]], Awaitable[None] | None]


def add_simulation_options(p: argparse.ArgumentParser, out_default: str = "out/simulate") -> None:
    """The options of ``coach simulate`` and ``coach demo``."""
    p.add_argument("--behaviour", type=Path, help="behaviour YAML (default: the shipped squat coach)")
    p.add_argument("--model", type=Path, help="trained Subnode-GWR .npz (default: trained on the script's model avatar)")
    p.add_argument("--out", type=Path, default=Path(out_default), help=f"output directory (default {out_default})")
    add_user_data_options(p)


def with_coaching(behaviour: Behaviour, overrides: dict[str, Any]) -> Behaviour:
    """The behaviour with the script's coaching numbers."""
    if not overrides:
        return behaviour
    return dataclasses.replace(behaviour, coaching=dataclasses.replace(behaviour.coaching, **overrides))


def prepare_profiles(scenario: Scenario, model: SubnodeGWR, data_dir: Path, exercise: str = "squat") -> bool:
    """Make the user new or known as scripted; returns whether they are enrolled."""
    path = profile_path(data_dir, scenario.user)
    if scenario.new_user:
        path.unlink(missing_ok=True)  # a profile left by an earlier run of this script
        return False
    model.learn_user(scenario.user, generate(scenario.avatar, "correct"), exercise, force=True)
    save_profile(path, scenario.user, profile_subnodes(model, scenario.user), [])
    return True


def run_simulation(scenario: Scenario, behaviour: Behaviour, out: Path, *, model_path: Path | None = None,
                   observer: Observer | None = None, data_dir: Path | None = None, exercise: str | None = None,
                   source: str = "simulate") -> dict[str, Any]:
    """Run the scripted session; write the report and append the session to the user's history in
    ``data_dir`` (default ``out``; the report's ``history`` names the record). Returns ``{"report",
    "json", "html", "ok", "seconds", "world"}``."""
    model = load_model(model_path) if model_path is not None else simulated_expert_model(scenario.model_avatar)
    exercise = session_exercise(exercise, behaviour, model)
    behaviour = with_coaching(behaviour, scenario.coaching)
    started = time.monotonic()
    place = Place(Path(out), Path(data_dir) if data_dir is not None else Path(out), exercise, source)
    try:
        return asyncio.run(_simulate(scenario, behaviour, place, model, model_path, observer, started))
    except asyncio.CancelledError:  # stopped by a signal before the session could end on its own
        raise KeyboardInterrupt from None


async def _simulate(scenario: Scenario, behaviour: Behaviour, place: Place, model: SubnodeGWR,
                    model_path: Path | None, observer: Observer | None, started: float) -> dict[str, Any]:
    out, data_dir = place.out, place.data_dir
    out.mkdir(parents=True, exist_ok=True)
    if scenario.service == "process" and model_path is None:
        model_path = save_model(model, out / "model.npz")  # before any user is learnt into it
    enrolled = prepare_profiles(scenario, model, data_dir, place.exercise)
    loop = asyncio.get_running_loop()
    clock = SimClock(scenario.time_scale)
    robot_id, user = scenario.robot, scenario.make_user()
    world: dict[str, Any] = {"scenario": scenario, "user": user, "faults": [], "poses_out": 0, "out": out}
    async with AsyncExitStack() as stack:
        signals = stack.enter_context(StopSignals())
        peppers = PepperSlot(pose_camera(user.avatar, lambda: user.joints))
        undo_later(stack, "simulated Pepper", peppers.stop)
        tablet = await TabletServer().open()  # on this loop
        undo_later(stack, "tablet", tablet.aclose)
        bus = ZenohBus(default_config(), loop=loop)
        undo_later(stack, "controller bus", bus.close)
        service: ServiceHost
        if scenario.service == "process":
            service = ServiceProcess(model_path, robot_id, bus.locators(), data_dir, out)
        else:
            service_bus = ZenohBus(default_config(connect=bus.locators()))
            undo_later(stack, "service bus", service_bus.close)
            service = InProcessService(service_bus, model, robot_id, data_dir, clock)
        service.up()
        undo_later(stack, "feedback service", service.close)
        await wait_for_service(bus, robot_id)
        robot = NaoqiRobot(peppers.current.url)
        await robot.connect()
        undo_later(stack, "robot", robot.close)
        await robot.prepare()
        feed = FrameFeed(robot).start()  # the live view's camera (stopped with the view)
        undo_later(stack, "camera feed", feed.stop)
        wiring = open_session(behaviour, place, robot=robot, bus=bus, service=service, tablet=tablet, feed=feed,
                              signals=signals, robot_id=robot_id, user=scenario.user, enrolled=enrolled)
        session = wiring.session
        bus.subscribe(key(robot_id, "events"), lambda _k, p: p.get("event") == "state" and user.hear(p["state"]))
        world.update(peppers=peppers, pepper=peppers.current, tablet=tablet, session=session, bus=bus,
                     robot=robot, service=service, clock=clock)
        wiring.run_beside(publish_poses(bus, robot_id, user, scenario, clock, world))
        wiring.run_beside(inject_faults(scenario, world))
        if observer is not None:
            wiring.run_beside(_observe(observer, world))
        record = await coach(wiring, scenario.timeout_s)
        await release(wiring)
        result = conclude(wiring, place, record, model, started,
                          scenario={"name": scenario.name, "path": scenario.path, "avatar": scenario.avatar,
                                    "reps": list(scenario.reps), "time_scale": scenario.time_scale,
                                    "service": scenario.service},
                          faults=world["faults"], simulated_pepper=peppers.report())
        result["world"] = world
        return result


async def _observe(observer: Observer, world: dict[str, Any]) -> None:
    result = observer(world)
    if asyncio.iscoroutine(result):
        await result
