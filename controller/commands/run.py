"""``coach run --robot tcp://HOST:9559``: a real coaching session on a Pepper (or anything speaking NAOqi).

Poses come from the robot's camera through the pose estimator (``--pose-source camera``) or are
replayed at 30 fps from an OpenPose ``--write_json`` folder. The feedback service runs in this
process on its own loopback Zenoh session. The session ends when the poses end (farewell) or when
the robot's head is touched; the report is written like the simulated one's.

The camera is subscribed once, by one :class:`~adapters.frames.FrameFeed` that the pose loop and the
tablet's live view share, at ``--camera-resolution`` (``auto``: measured, the largest giving 10 fps).
The tablet page is served on the address facing the robot (:mod:`adapters.netaddr`) under a
per-session token; on a robot without ``ALTabletService``, or whose tablet has no Wi-Fi to reach
it, the session goes on with speech and gestures, and says so.

SIGINT/SIGTERM end the session as a head touch does (``coach simulate``'s :class:`StopSignals`):
farewell, tablet hidden, the robot's awareness and autonomous life restored, profile and report
written; exit status 0 after SIGTERM, 130 after SIGINT.
"""
from __future__ import annotations

import argparse
import asyncio
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from adapters.bus import ZenohBus
from adapters.frames import FrameFeed
from adapters.naoqi import NaoqiRobot, redact_url
from adapters.naoqi_camera import parse_resolution
from adapters.netaddr import HEAD_TABLET_HOST
from adapters.openpose import read_sequence
from adapters.robot import FRAME_HEIGHT, FRAME_WIDTH, RobotConnectionError, RobotError
from adapters.tablet import TabletServer
from adapters.zenoh_config import default_config
from behaviours.loader import load_behaviour
from controller.cli import UsageError
from controller.commands.simulate import (
    InProcessService,
    SimClock,
    StopSignals,
    coach,
    finish,
    report_and_exit,
    train_model,
    wait_for_service,
)
from controller.liveview import LiveView
from controller.robot_args import add_robot_arguments, check_robot_args
from controller.session import CoachSession
from controller.userdata import add_user_data_options, data_dir_of, save_history, session_exercise
from gwr.messages import key
from gwr.profiles import enrolled_in
from gwr.store import load_model
from gwr.subnode import SubnodeGWR, check_user_id

logger = logging.getLogger(__name__)

REPLAY_FPS = 30.0
SESSION_TIMEOUT_S = 3600.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="a coaching session on a real Pepper (NAOqi over qi)",
                       description="Coach one person on a Pepper: poses from its camera (pose estimator) or an "
                                   "OpenPose folder replayed at 30 fps; ends when the poses end or on a head touch.")
    add_robot_arguments(p)
    p.add_argument("--pose-source", default="camera", help="'camera' or an OpenPose --write_json folder")
    p.add_argument("--user", default="friend", help="user id (profile file name; spoken as the name)")
    p.add_argument("--model", type=Path, help="trained Subnode-GWR .npz (default: trained on simulated avatar 01)")
    p.add_argument("--camera-resolution", default="auto",
                   help="auto (the largest giving 10 fps, measured), qqvga, qvga, vga or 4vga")
    p.add_argument("--robot-id", default="pepper", help="robot id in the key expressions")
    p.add_argument("--behaviour", type=Path, help="behaviour YAML (default: the shipped squat coach)")
    p.add_argument("--out", type=Path, default=Path("out/run"), help="output directory (report, profiles)")
    add_user_data_options(p)
    p.set_defaults(func=run)


def _pose_source(args: argparse.Namespace) -> tuple[str, Any]:
    """Check the pose source before anything starts; one-line errors."""
    if args.pose_source == "camera":
        try:
            from adapters.pose_estimator import EstimatorUnavailable, make_estimator
        except ImportError as exc:
            raise UsageError(f"--pose-source camera: the pose estimator is unavailable ({exc})") from None
        try:
            return "camera", make_estimator("camera")
        except EstimatorUnavailable as exc:
            raise UsageError(f"--pose-source camera: {exc}") from None
    folder = Path(args.pose_source)
    if not folder.is_dir():
        raise UsageError(f"--pose-source {folder}: not 'camera' and not a directory")
    return "folder", read_sequence(folder).keypoints


def run(args: argparse.Namespace) -> int:
    try:
        check_user_id(args.user)
    except ValueError as exc:
        raise UsageError(f"--user: {exc}") from None
    try:
        args.camera_resolution = parse_resolution(args.camera_resolution)
    except ValueError as exc:
        raise UsageError(f"--camera-resolution: {exc}") from None
    _, args.tablet_host = check_robot_args(args)
    behaviour = load_behaviour(args.behaviour)
    model = load_model(args.model) if args.model is not None else train_model("01")
    args.exercise = session_exercise(args.exercise, behaviour, model)
    kind, source = _pose_source(args)
    try:
        return report_and_exit(asyncio.run(_run(args, behaviour, model, kind, source)))
    except asyncio.CancelledError:  # a second signal, or a session that would not end
        raise KeyboardInterrupt from None
    finally:
        if kind == "camera":
            source.close()


async def _run(args: argparse.Namespace, behaviour: Any, model: SubnodeGWR, kind: str, source: Any) -> dict[str, Any]:
    started = time.monotonic()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    loop = asyncio.get_running_loop()
    robot_id = args.robot_id
    enrolled = enrolled_in(data_dir_of(args), args.user, args.exercise)
    service_bus = bus = service = tablet = feed = None
    robot = NaoqiRobot(args.robot, camera_resolution=args.camera_resolution)
    tasks: list[asyncio.Task[Any]] = []
    with StopSignals() as signals:
        try:
            try:
                await robot.connect()
            except Exception as exc:  # noqa: BLE001 - any failure to reach the robot is one line for the user
                raise OSError(f"--robot {redact_url(args.robot)}: {exc}") from None
            await robot.prepare()
            tablet_note = await _tablet_problem(robot, args.tablet_host)
            if tablet_note is None:
                tablet = TabletServer(host=args.tablet_host).start()
            service_bus = ZenohBus(default_config())
            bus = ZenohBus(default_config(connect=service_bus.locators()), loop=loop)
            service = InProcessService(service_bus, model, robot_id, data_dir_of(args), SimClock(1.0))
            service.up()
            await wait_for_service(bus, robot_id)
            feed = FrameFeed(robot).start() if kind == "camera" or tablet is not None else None
            view = LiveView(bus, tablet, feed, robot_id=robot_id).start()
            session = CoachSession(behaviour, robot, bus, robot_id=robot_id, user=args.user, exercise=args.exercise,
                                   enrolled=enrolled, tablet_url=tablet.url if tablet is not None else None,
                                   on_view=view.update)
            signals.session = session
            tasks.append(loop.create_task(service.tick_forever()))
            publish = loop.create_task(_camera(bus, robot_id, feed, source) if kind == "camera"
                                       else _replay(bus, robot_id, source))
            tasks.append(publish)
            publish.add_done_callback(lambda t: not t.cancelled() and session.running
                                      and session.request_stop("poses ended"))
            record = await coach(session, view, robot, tasks, SESSION_TIMEOUT_S)
            signals.session = None
            await robot.close()
            await service.close()  # the profile is flushed before the report is written
            history = save_history(data_dir_of(args), record, "run")
            camera = {**robot.camera.report(), **(feed.stats() if feed is not None else {})}
            return finish(out, record, view, model, started, robot=redact_url(args.robot), pose_source=kind,
                          history=history and str(history), stopped_by=signals.received, camera=camera,
                          tablet_page=_tablet_report(tablet, args.tablet_host, tablet_note),
                          robot_settings={"problems": list(robot.autonomy.problems)})
        finally:
            if feed is not None:
                await feed.stop()
            await robot.close()
            if service is not None:
                await service.close()
            for closing in (bus, service_bus):
                if closing is not None:
                    closing.close()
            if tablet is not None:
                tablet.stop()


async def _tablet_problem(robot: NaoqiRobot, host: str) -> str | None:
    """Why the tablet cannot show the live view (said once in the log), or None when it can."""
    if not await robot.has_tablet():
        return "the robot has no ALTabletService"
    try:
        wifi = await robot.tablet_wifi()
    except RobotConnectionError:
        raise
    except RobotError as exc:  # a tablet that cannot say: try to show the page all the same
        logger.warning("the tablet's Wi-Fi status is unknown (%s); showing the live view all the same", exc)
        return None
    if wifi != "CONNECTED" and host != HEAD_TABLET_HOST:
        logger.warning("the tablet's Wi-Fi is %s: it cannot load the live view from %s; connect the tablet to "
                       "the robot's network (its settings), or run the coach on the robot; the session goes on "
                       "with speech and gestures", wifi, host)
        return f"the tablet's Wi-Fi is {wifi}"
    return None


def _tablet_report(tablet: TabletServer | None, host: str, note: str | None) -> dict[str, Any]:
    if tablet is None:
        return {"host": host, "shown": False, "why_not": note}
    return {"host": host, "shown": True, "page_loads": tablet.page_loads, "refused": tablet.refused}


def _pose_message(seq: int, keypoints: np.ndarray, stamp: float | None = None) -> dict[str, Any]:
    """``stamp``: when the frame was taken (now when not given); the service follows reps by it."""
    return {"seq": seq, "stamp": time.monotonic() if stamp is None else stamp,
            "width": FRAME_WIDTH, "height": FRAME_HEIGHT,
            "keypoints": [[round(float(v), 3) for v in kp] for kp in keypoints]}


async def _replay(bus: ZenohBus, robot_id: str, poses: np.ndarray) -> None:
    """Publish an OpenPose sequence at 30 fps, then return (the session then says goodbye)."""
    loop = asyncio.get_running_loop()
    pose_key, next_at = key(robot_id, "pose"), loop.time()
    for seq, keypoints in enumerate(poses):
        bus.publish(pose_key, _pose_message(seq, keypoints))
        next_at += 1.0 / REPLAY_FPS
        await asyncio.sleep(max(0.0, next_at - loop.time()))
    logger.info("pose replay finished (%d frames)", len(poses))


async def _camera(bus: ZenohBus, robot_id: str, feed: FrameFeed, estimator: Any) -> None:
    """Estimate poses from the camera's frames and publish them, each newest frame once."""
    pose_key, seq, seen = key(robot_id, "pose"), 0, 0
    while True:
        frame = await feed.next(seen)
        seen = frame.seq
        keypoints = await asyncio.to_thread(estimator.estimate, frame.image)
        bus.publish(pose_key, _pose_message(seq, keypoints, frame.taken))  # stamped when asked for
        seq += 1
