"""The composition root every coaching command shares: what ``coach run`` and ``coach simulate``/``demo``
build the same way, so that each command only says what differs (where the robot and the poses
come from).

- :class:`~controller.lifecycle.StopSignals` (SIGINT/SIGTERM end the session as a head touch does)
  and :func:`~controller.lifecycle.tick_forever`, shared with ``coach serve``;
- :class:`InProcessService` and :class:`ServiceProcess`: the feedback service hosted in this process
  on its own Zenoh session (ticked by :func:`tick_forever`), or as a ``coach serve`` subprocess;
  :func:`wait_for_service` waits for its liveliness token.
- :func:`open_session`: the live view and the :class:`~controller.session.CoachSession` wired to the
  bus, the robot, the tablet and the stop signals.
- :func:`coach` runs the session and gives the robot back; :func:`release` closes the robot and the
  service; :func:`conclude` appends the session to the user's history and writes the report (:func:`finish`);
  :func:`report_and_exit` prints where it is and picks the exit status.

Everything that must be undone is entered on the command's :class:`contextlib.AsyncExitStack`
(:func:`undo_later`: a failing undo is logged and the others still run). Nothing here imports the
simulated world (:mod:`sim`): ``coach run`` on a real robot loads none of it.
"""
from __future__ import annotations

import asyncio
import logging
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable
from contextlib import AsyncExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from adapters.frames import FrameFeed
from adapters.naoqi import NaoqiRobot
from adapters.tablet import TabletServer
from adapters.zenoh_bus import ZenohBus
from behaviours.schema import Behaviour
from controller.lifecycle import StopSignals, tick_forever
from controller.liveview import LiveView
from controller.records import SessionRecord
from controller.report import write_report
from controller.session import CoachSession
from controller.userdata import save_history
from gwr.messages import key
from gwr.service import FeedbackService
from gwr.subnode import SubnodeGWR

logger = logging.getLogger(__name__)

SERVICE_WAIT_S = 10.0  # a coach serve process needs a few seconds to import and load its model
SERVE_LOG = "serve.log"


@dataclass(frozen=True)
class Place:
    """Where a session writes (report and logs; users' data), what it coaches, how it is recorded."""

    out: Path
    data_dir: Path
    exercise: str
    source: str  # how the session is recorded in the history: run | simulate | demo


def undo_later(stack: AsyncExitStack, what: str, undo: Callable[[], Any]) -> None:
    """Push ``undo`` (plain or coroutine function) on ``stack``; when it fails, log it and go on."""

    async def quietly() -> None:
        try:
            result = undo()
            if asyncio.iscoroutine(result):
                await result
        except Exception as exc:  # noqa: BLE001 - keep stopping the rest
            logger.error("stopping %s failed: %s", what, exc)
    stack.push_async_callback(quietly)


class ServiceHost(Protocol):
    """Where the feedback service runs: started, stopped (a fault), closed (flushed), ticked."""

    @property
    def pids(self) -> list[int]: ...

    def up(self) -> None: ...

    async def down(self) -> None: ...

    async def close(self) -> None: ...

    async def tick_forever(self) -> None: ...


class InProcessService:
    """The feedback service in this process, on its own Zenoh session, ticked by a task.

    ``clock`` is the service's time (default: seconds since this host was made); a simulated world
    that runs faster than real time hands in its own.
    """

    def __init__(self, bus: ZenohBus, model: SubnodeGWR, robot_id: str, data_dir: Path,
                 clock: Callable[[], float] | None = None) -> None:
        self.bus, self.model, self.robot_id, self.data_dir = bus, model, robot_id, data_dir
        t0 = time.monotonic()
        self.clock = clock if clock is not None else (lambda: time.monotonic() - t0)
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
        await tick_forever(lambda: self.service)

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


@dataclass
class Wiring:
    """The parts of one session, as :func:`open_session` connected them."""

    robot: NaoqiRobot
    bus: ZenohBus
    service: ServiceHost
    tablet: TabletServer | None
    feed: FrameFeed | None
    view: LiveView
    session: CoachSession
    signals: StopSignals
    tasks: list[asyncio.Task[Any]]

    def run_beside(self, coro: Awaitable[Any]) -> asyncio.Task[Any]:
        """A helper task of the session (poses, faults, ...), cancelled when the session has ended."""
        task = asyncio.get_running_loop().create_task(coro)
        self.tasks.append(task)
        return task


def open_session(behaviour: Behaviour, place: Place, *, robot: NaoqiRobot, bus: ZenohBus, service: ServiceHost,
                 tablet: TabletServer | None, feed: FrameFeed | None, signals: StopSignals, robot_id: str,
                 user: str, enrolled: bool) -> Wiring:
    """The live view (the feed's last consumer: it stops it) and the coaching session on the bus,
    the stop signals pointed at it, the service's clock running."""
    view = LiveView(bus, tablet, feed, robot_id=robot_id).start()
    session = CoachSession(behaviour, robot, bus, robot_id=robot_id, user=user, exercise=place.exercise,
                           enrolled=enrolled, tablet_url=tablet.url if tablet is not None else None,
                           on_view=view.update)
    signals.session = session
    wiring = Wiring(robot, bus, service, tablet, feed, view, session, signals, [])
    wiring.run_beside(service.tick_forever())
    return wiring


async def coach(wiring: Wiring, timeout: float) -> SessionRecord:
    """Run the session; then stop the helper tasks and the live view, and give the robot back."""
    session = wiring.session
    try:
        return await session.run(timeout=timeout)
    finally:
        wiring.signals.session = None
        for task in wiring.tasks:
            task.cancel()
        await asyncio.gather(*wiring.tasks, return_exceptions=True)
        await wiring.view.stop()
        try:
            await wiring.robot.restore()
        except Exception as exc:  # noqa: BLE001 - the report must still be written
            logger.error("robot settings not restored: %s", exc)
            session.record.errors.append(f"restore: {exc}")


async def release(wiring: Wiring) -> None:
    """Close the robot and the service: the profile is flushed before the report says what was saved."""
    await wiring.robot.close()
    await wiring.service.close()


def conclude(wiring: Wiring, place: Place, record: SessionRecord, model: SubnodeGWR, started: float,
             **extra: Any) -> dict[str, Any]:
    """After :func:`release`: append the session to the user's history, write the report."""
    history = save_history(place.data_dir, record, place.source)
    camera = {**wiring.robot.camera.report(), **(wiring.feed.stats() if wiring.feed is not None else {})}
    return finish(place.out, record, wiring.view, model, started, history=history and str(history), **extra,
                  stopped_by=wiring.signals.received, camera=camera)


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
