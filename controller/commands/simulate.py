"""``coach simulate SCRIPT.yaml``: a scripted coaching session in a simulated world, end to end.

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

Faults (``faults:`` in the script, :class:`sim.scenario.Fault`) are injected at rep boundaries: the
service stopped or killed and started again, the simulated Pepper stopped and a new one started on
the same port, the person stepping out. Each is logged in the report's ``faults`` with how long the
controller took to notice it and to recover.

SIGINT and SIGTERM (:class:`StopSignals`) ask the session to stop: Pepper says goodbye, the tablet
is hidden, awareness and autonomous life are restored, the service flushes the profile and the
report is written; the exit status is then 0 after SIGTERM and 130 after SIGINT (the shell's
convention for an interrupted command). A second signal, or a session that has not ended
``STOP_GRACE_S`` after the first, cancels what is left (the cleanup still runs).
"""
from __future__ import annotations

import argparse
import asyncio
import dataclasses
import logging
import signal
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from adapters.bus import ZenohBus
from adapters.frames import FrameFeed
from adapters.naoqi import NaoqiRobot
from adapters.robot import Robot
from adapters.tablet import TabletServer
from adapters.zenoh_config import default_config
from behaviours.loader import load_behaviour
from behaviours.schema import Behaviour
from controller.liveview import LiveView
from controller.report import write_report
from controller.session import CoachSession, SessionRecord
from controller.userdata import add_user_data_options, data_dir_of, save_history, session_exercise
from gwr.messages import key
from gwr.params import GWRParams
from gwr.profiles import profile_path
from gwr.service import FeedbackService
from gwr.store import load_model, profile_subnodes, save_model, save_profile
from gwr.subnode import SubnodeGWR
from sim.dataset import generate
from sim.pepper import FrameSource, SimulatedPepper
from sim.render import pose_camera
from sim.scenario import Scenario, load_scenario

logger = logging.getLogger(__name__)

TICK_S = 0.02  # real seconds between the feedback service's timer ticks
SERVICE_WAIT_S = 10.0  # a coach serve process needs a few seconds to import and load its model
STOP_GRACE_S = 15.0  # after a stop signal, the session has this long to say goodbye
FAULT_DETECT_S = 10.0  # longest wait for the controller to notice an injected fault
SERVE_LOG = "serve.log"
Observer = Callable[[dict[str, Any]], Awaitable[None] | None]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="run a scripted coaching session in the simulated world",
                       description="Simulated Pepper (qi on loopback), feedback service and controller over "
                                   "loopback Zenoh, a scripted user; writes DIR/report.json and DIR/report.html.")
    p.add_argument("script", type=Path, help="scenario YAML (see sim/scenarios/default.yaml)")
    add_common(p)
    p.set_defaults(func=run)


def add_common(p: argparse.ArgumentParser, out_default: str = "out/simulate") -> None:
    """Options shared with ``coach demo``."""
    p.add_argument("--behaviour", type=Path, help="behaviour YAML (default: the shipped squat coach)")
    p.add_argument("--model", type=Path, help="trained Subnode-GWR .npz (default: trained on the script's model avatar)")
    p.add_argument("--out", type=Path, default=Path(out_default), help=f"output directory (default {out_default})")
    add_user_data_options(p)


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.script)
    return report_and_exit(run_simulation(scenario, load_behaviour(args.behaviour), args.out, model_path=args.model,
                                          data_dir=data_dir_of(args), exercise=args.exercise, source="simulate"))


def report_and_exit(result: dict[str, Any]) -> int:
    """Print where the report is (the CLI's one line of output); 1 if the session had problems,
    130 if it was stopped by SIGINT (0 by SIGTERM, a normal stop)."""
    report = result["report"]
    stopped = report.get("stopped_by")
    camera = report.get("camera") or {}
    seen = f", camera {camera['resolution']} at {camera['fps']:.1f} fps" if camera.get("frames") else ""
    print(f"report: {result['json']} and {result['html']} ({len(report['reps'])} reps, "
          f"{result['seconds']:.1f} s{seen}{', stopped by ' + stopped if stopped else ''})")
    for problem in report.get("errors", []):
        print(f"  problem: {problem}")
    if not result["ok"]:
        return 1
    return 130 if stopped == "SIGINT" else 0


def with_coaching(behaviour: Behaviour, overrides: dict[str, Any]) -> Behaviour:
    """The behaviour with the script's coaching numbers."""
    if not overrides:
        return behaviour
    return dataclasses.replace(behaviour, coaching=dataclasses.replace(behaviour.coaching, **overrides))


def train_model(avatar: str, params: GWRParams | None = None) -> SubnodeGWR:
    """A Subnode-GWR trained on the correct performance of a simulated avatar (a fraction of a second)."""
    return SubnodeGWR(params or GWRParams(), random_state=0).fit(generate(avatar, "correct"))


def prepare_profiles(scenario: Scenario, model: SubnodeGWR, data_dir: Path, exercise: str = "squat") -> bool:
    """Make the user new or known as scripted; returns whether they are enrolled."""
    path = profile_path(data_dir, scenario.user)
    if scenario.new_user:
        path.unlink(missing_ok=True)  # a profile left by an earlier run of this script
        return False
    model.learn_user(scenario.user, generate(scenario.avatar, "correct"), exercise, force=True)
    save_profile(path, scenario.user, profile_subnodes(model, scenario.user), [])
    return True


@dataclasses.dataclass(frozen=True)
class Place:
    """Where a simulated session writes (report and logs; users' data) and what it coaches."""

    out: Path
    data_dir: Path
    exercise: str
    source: str  # how the session is recorded in the history: simulate | demo


class SimClock:
    """Monotonic seconds running ``scale`` times faster than real time."""

    def __init__(self, scale: float) -> None:
        self.scale, self._t0 = scale, time.monotonic()

    def __call__(self) -> float:
        return (time.monotonic() - self._t0) * self.scale


def run_simulation(scenario: Scenario, behaviour: Behaviour, out: Path, *, model_path: Path | None = None,
                   observer: Observer | None = None, data_dir: Path | None = None, exercise: str | None = None,
                   source: str = "simulate") -> dict[str, Any]:
    """Run the scripted session; write the report and append the session to the user's history in
    ``data_dir`` (default ``out``; the report's ``history`` names the record). Returns ``{"report",
    "json", "html", "ok", "seconds"}``."""
    model = load_model(model_path) if model_path is not None else train_model(scenario.model_avatar)
    exercise = session_exercise(exercise, behaviour, model)
    behaviour = with_coaching(behaviour, scenario.coaching)
    started = time.monotonic()
    place = Place(Path(out), Path(data_dir) if data_dir is not None else Path(out), exercise, source)
    try:
        return asyncio.run(_simulate(scenario, behaviour, place, model, model_path, observer, started))
    except asyncio.CancelledError:  # stopped by a signal before the session could end on its own
        raise KeyboardInterrupt from None


class StopSignals:
    """SIGINT/SIGTERM while a command runs: ask the session to end (farewell), then give up after a grace."""

    def __init__(self, grace_s: float = STOP_GRACE_S) -> None:
        self.grace_s = grace_s
        self.received: str | None = None
        self.session: CoachSession | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._main: asyncio.Task[Any] | None = None

    def __enter__(self) -> StopSignals:
        self._loop, self._main = asyncio.get_running_loop(), asyncio.current_task()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._loop.add_signal_handler(sig, self._on_signal, sig)
            except (RuntimeError, ValueError):  # not the main thread (tests running a command in a thread)
                logger.debug("cannot handle %s here", sig.name)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._loop.remove_signal_handler(sig)
            except (RuntimeError, ValueError):
                pass

    def _on_signal(self, sig: signal.Signals) -> None:
        first = self.received is None
        self.received = self.received or sig.name
        session = self.session
        if first and session is not None and session.running:
            logger.warning("%s: ending the session (again to stop at once)", sig.name)
            session.request_stop(sig.name)
            self._loop.call_later(self.grace_s, self._cancel)
        else:
            logger.warning("%s: stopping now", sig.name)
            self._cancel()

    def _cancel(self) -> None:
        if self._main is not None and not self._main.done():
            self._main.cancel()


class InProcessService:
    """The feedback service in this process, on its own Zenoh session, ticked by a task."""

    def __init__(self, bus: ZenohBus, model: SubnodeGWR, robot_id: str, data_dir: Path, clock: SimClock) -> None:
        self.bus, self.model, self.robot_id, self.data_dir, self.clock = bus, model, robot_id, data_dir, clock
        self.service: FeedbackService | None = None
        self.pids: list[int] = []

    def up(self) -> None:
        self.service = FeedbackService(self.bus, self.model, [self.robot_id], data_dir=self.data_dir,
                                       clock=self.clock).start()

    async def down(self) -> None:
        service, self.service = self.service, None
        if service is not None:
            await asyncio.to_thread(service.close)

    async def tick_forever(self) -> None:
        while True:
            if self.service is not None:
                self.service.tick()
            await asyncio.sleep(TICK_S)

    async def close(self) -> None:
        await self.down()


class ServiceProcess:
    """The feedback service as a ``coach serve`` subprocess connected to the controller's Zenoh session.

    ``down`` kills it with SIGKILL (nothing flushed: the fault a crash is); ``close`` stops it with
    SIGTERM, which flushes its profiles. Its output goes to ``log_dir/serve.log`` (default
    ``data_dir``).
    """

    def __init__(self, model_path: Path, robot_id: str, connect: list[str], data_dir: Path,
                 log_dir: Path | None = None) -> None:
        self.model_path, self.robot_id, self.connect, self.data_dir = model_path, robot_id, connect, data_dir
        self.log_dir = log_dir if log_dir is not None else data_dir
        self.process: subprocess.Popen[bytes] | None = None
        self.started = 0

    @property
    def pids(self) -> list[int]:
        return [self.process.pid] if self.process is not None and self.process.poll() is None else []

    def up(self) -> None:
        command = [sys.executable, "-m", "controller.cli", "serve", "--model", str(self.model_path),
                   "--robots", self.robot_id, "--data-dir", str(self.data_dir)]
        for endpoint in self.connect:
            command += ["--connect", endpoint]
        with open(self.log_dir / SERVE_LOG, "ab") as log:
            # its own session: a Ctrl-C in the terminal reaches the controller, which stops it in turn
            self.process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                            start_new_session=True)
        self.started += 1
        logger.info("coach serve started (pid %d)", self.process.pid)

    async def down(self) -> None:
        process, self.process = self.process, None
        if process is not None:
            process.kill()
            await asyncio.to_thread(process.wait)
            logger.info("coach serve (pid %d) killed", process.pid)

    async def tick_forever(self) -> None:
        await asyncio.Event().wait()  # the process keeps its own time

    async def close(self) -> None:
        process, self.process = self.process, None
        if process is None or process.poll() is not None:
            return
        process.terminate()
        try:
            await asyncio.wait_for(asyncio.to_thread(process.wait), 10.0)
        except asyncio.TimeoutError:
            logger.error("coach serve (pid %d) did not stop on SIGTERM; killed", process.pid)
            process.kill()
            await asyncio.to_thread(process.wait)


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
        for attempt in range(50):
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

    def stop(self) -> None:
        self.current.stop()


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
    stack: list[tuple[str, Callable[[], Any]]] = []  # what to undo, in reverse order
    tasks: list[asyncio.Task[Any]] = []
    world: dict[str, Any] = {"scenario": scenario, "user": user, "faults": [], "poses_out": 0, "out": out}
    with StopSignals() as signals:
        try:
            peppers = PepperSlot(pose_camera(user.avatar, lambda: user.joints))
            stack.append(("simulated Pepper", peppers.stop))
            tablet = TabletServer().start()
            stack.append(("tablet", tablet.stop))
            bus = ZenohBus(default_config(), loop=loop)
            stack.append(("controller bus", bus.close))
            if scenario.service == "process":
                service: InProcessService | ServiceProcess = ServiceProcess(model_path, robot_id, bus.locators(),
                                                                               data_dir, out)
            else:
                service_bus = ZenohBus(default_config(connect=bus.locators()))
                stack.append(("service bus", service_bus.close))
                service = InProcessService(service_bus, model, robot_id, data_dir, clock)
            service.up()
            stack.append(("feedback service", service.close))
            await wait_for_service(bus, robot_id)
            robot = NaoqiRobot(peppers.current.url)
            await robot.connect()
            stack.append(("robot", robot.close))
            await robot.prepare()
            feed = FrameFeed(robot).start()  # the live view's camera (stopped with the view)
            stack.append(("camera feed", feed.stop))
            view = LiveView(bus, tablet, feed, robot_id=robot_id).start()
            session = CoachSession(behaviour, robot, bus, robot_id=robot_id, user=scenario.user,
                                   exercise=place.exercise, enrolled=enrolled, tablet_url=tablet.url,
                                   on_view=view.update)
            signals.session = session
            bus.subscribe(key(robot_id, "events"), lambda _k, p: p.get("event") == "state" and user.hear(p["state"]))
            world.update(peppers=peppers, pepper=peppers.current, tablet=tablet, session=session, bus=bus,
                         robot=robot, service=service, clock=clock)
            tasks.append(loop.create_task(service.tick_forever()))
            tasks.append(loop.create_task(_pose_source(bus, robot_id, user, scenario, clock, world)))
            tasks.append(loop.create_task(_faults(scenario, world)))
            if observer is not None:
                tasks.append(loop.create_task(_observe(observer, world)))
            record = await coach(session, view, robot, tasks, scenario.timeout_s)
            signals.session = None
            await robot.close()
            await service.close()  # profiles flushed before the report says what was saved
            history = save_history(data_dir, record, place.source)
            result = finish(out, record, view, model, started, history=history and str(history),
                            scenario={"name": scenario.name, "path": scenario.path, "avatar": scenario.avatar,
                                      "reps": list(scenario.reps), "time_scale": scenario.time_scale,
                                      "service": scenario.service},
                            faults=world["faults"], stopped_by=signals.received,
                            camera={**robot.camera.report(), **feed.stats()},
                            simulated_pepper={"calls": peppers.calls(), "instances": len(peppers.instances),
                                              "link": peppers.current.link_name,
                                              "tablet_visible": peppers.current.tablet_visible,
                                              "awareness_enabled": peppers.current.awareness_enabled,
                                              "life_state": peppers.current.life_state,
                                              "abilities": dict(peppers.current.abilities)})
            result["world"] = world
            return result
        finally:
            for what, undo in reversed(stack):
                try:
                    result = undo()
                    if asyncio.iscoroutine(result):
                        await result
                except Exception as exc:  # noqa: BLE001 - keep stopping the rest
                    logger.error("stopping %s failed: %s", what, exc)


async def coach(session: CoachSession, view: LiveView, robot: Robot, tasks: list[asyncio.Task[Any]],
                timeout: float) -> SessionRecord:
    """Run the session; then stop the helper tasks and the live view, and give the robot back."""
    try:
        return await session.run(timeout=timeout)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await view.stop()
        try:
            await robot.restore()
        except Exception as exc:  # noqa: BLE001 - the report must still be written
            logger.error("robot settings not restored: %s", exc)
            session.record.errors.append(f"restore: {exc}")


def finish(out: Path, record: SessionRecord, view: LiveView, model: SubnodeGWR, started: float,
           **extra: Any) -> dict[str, Any]:
    """Write the report (the session record plus ``extra``); the result ``coach`` commands print."""
    report = record.to_report()
    report.update(extra)
    report["tablet_frames"] = view.frames_drawn
    seconds = time.monotonic() - started
    report["seconds"] = round(seconds, 3)
    json_path, html_path = write_report(out, report, view.traces, model.params_)
    ok = not record.errors and record.states[-1:] == ["idle"]
    return {"report": report, "json": json_path, "html": html_path, "ok": ok, "seconds": seconds}


async def wait_for_service(bus: ZenohBus, robot_id: str) -> None:
    """Until the controller's session sees the service's liveliness token (routes are then set up)."""
    seen = asyncio.Event()
    watch = bus.watch_liveliness(key(robot_id, "service"), lambda _k, alive: alive and seen.set())
    try:
        await asyncio.wait_for(seen.wait(), SERVICE_WAIT_S)
    except asyncio.TimeoutError:
        raise OSError(f"feedback service for {robot_id!r} not seen on the bus within {SERVICE_WAIT_S} s") from None
    finally:
        watch.close()


async def _pose_source(bus: ZenohBus, robot_id: str, user: Any, scenario: Scenario, clock: SimClock,
                       world: dict[str, Any]) -> None:
    """Publish the user's keypoints at ``fps`` in simulated time."""
    pose_key = key(robot_id, "pose")
    period = 1.0 / (scenario.fps * scenario.time_scale)
    loop = asyncio.get_running_loop()
    next_at = loop.time()
    seq = 0
    while True:
        frame = user.next_frame()
        bus.publish(pose_key, {"seq": seq, "stamp": clock(), "width": 480, "height": 320,
                               "keypoints": [[round(float(v), 3) for v in kp] for kp in frame]})
        seq += 1
        world["poses_out"] = seq
        next_at += period
        await asyncio.sleep(max(0.0, next_at - loop.time()))


async def until(predicate: Callable[[], bool], timeout: float, step: float = 0.01,
                since: float | None = None) -> float | None:
    """Seconds (since ``since``, default now) until ``predicate()`` holds (polled), or None after ``timeout``."""
    t0 = time.monotonic() if since is None else since
    while not predicate():
        if time.monotonic() - t0 > timeout:
            return None
        await asyncio.sleep(step)
    return round(time.monotonic() - t0, 3)


async def _faults(scenario: Scenario, world: dict[str, Any]) -> None:
    """Inject the script's faults, each at a rep boundary: the coach has counted every rep the user did."""
    session, user, clock = world["session"], world["user"], world["clock"]
    at_rest = "session_exercise_rep"
    for fault in sorted(scenario.faults, key=lambda f: (f.at_s or 0.0, f.after_rep)):
        await until(lambda f=fault: session.machine.state == at_rest and session.count >= f.after_rep
                    and session.count == user.reps_done and clock() >= (f.at_s or 0.0), float("inf"), 0.02)
        entry: dict[str, Any] = {"kind": fault.kind, "after_rep": session.count, "at_s": round(clock(), 2),
                                 "seconds": fault.seconds}
        logger.info("fault: %s for %.1f s after rep %d", fault.kind, fault.seconds, session.count)
        away = fault.seconds / scenario.time_scale
        injected = time.monotonic()
        if fault.kind == "service_down":
            await world["service"].down()
            entry["detected_s"] = await until(lambda: session.machine.state == "paused", FAULT_DETECT_S,
                                              since=injected)
            await asyncio.sleep(away)
            world["service"].up()
            entry["recovered_s"] = await until(lambda: session.machine.state != "paused", SERVICE_WAIT_S)
        elif fault.kind == "naoqi_drop":
            peppers = world["peppers"]
            await peppers.drop(away)
            world["pepper"] = peppers.current
            entry["recovered_s"] = await until(lambda: bool(peppers.current.calls), FAULT_DETECT_S)
        elif fault.kind == "person_leaves":
            user.leave_for(round(fault.seconds * scenario.fps))
            entry["detected_s"] = await until(lambda: session.machine.state == "session_waiting", FAULT_DETECT_S,
                                              since=injected)
            entry["recovered_s"] = await until(lambda: session.machine.state == at_rest, away + FAULT_DETECT_S)
        world["faults"].append(entry)
        logger.info("fault %s: %s", fault.kind, entry)


async def _observe(observer: Observer, world: dict[str, Any]) -> None:
    result = observer(world)
    if asyncio.iscoroutine(result):
        await result
