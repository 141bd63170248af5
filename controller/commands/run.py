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

SIGINT/SIGTERM end the session as a head touch does (:class:`controller.lifecycle.StopSignals`):
farewell, tablet hidden, the robot's awareness and autonomous life restored, profile and report
written; exit status 0 after SIGTERM, 130 after SIGINT.
"""
from __future__ import annotations

import argparse
import asyncio
import logging
import time
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any

import numpy as np

from adapters.coach_frame import read_keypoints
from adapters.frames import FrameFeed
from adapters.naoqi import NaoqiRobot, redact_url
from adapters.naoqi_camera import parse_resolution
from adapters.netaddr import HEAD_TABLET_HOST
from adapters.robot import FRAME_HEIGHT, FRAME_WIDTH, RobotConnectionError, RobotError
from adapters.tablet import TabletServer
from adapters.zenoh_bus import ZenohBus
from adapters.zenoh_config import default_config
from behaviours.loader import load_behaviour
from behaviours.schema import Behaviour
from controller.errors import UsageError
from controller.host import (
    InProcessService,
    Place,
    coach,
    conclude,
    open_session,
    release,
    report_and_exit,
    undo_later,
    wait_for_service,
)
from controller.lifecycle import StopSignals
from controller.models import simulated_expert_model
from controller.robot_args import add_robot_arguments, check_robot_args
from controller.userdata import add_user_data_options, data_dir_of, session_exercise
from gwr.messages import Pose, key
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
    return "folder", read_keypoints(folder)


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
    model = load_model(args.model) if args.model is not None else simulated_expert_model("01")
    args.exercise = session_exercise(args.exercise, behaviour, model)
    kind, source = _pose_source(args)
    try:
        return report_and_exit(asyncio.run(_run(args, behaviour, model, kind, source)))
    except asyncio.CancelledError:  # a second signal, or a session that would not end
        raise KeyboardInterrupt from None
    finally:
        if kind == "camera":
            source.close()


async def _run(args: argparse.Namespace, behaviour: Behaviour, model: SubnodeGWR, kind: str,
               source: Any) -> dict[str, Any]:
    started = time.monotonic()
    place = Place(args.out, data_dir_of(args), args.exercise, "run")
    place.out.mkdir(parents=True, exist_ok=True)
    loop = asyncio.get_running_loop()
    robot_id = args.robot_id
    enrolled = enrolled_in(place.data_dir, args.user, args.exercise)
    async with AsyncExitStack() as stack:
        signals = stack.enter_context(StopSignals())
        robot = NaoqiRobot(args.robot, camera_resolution=args.camera_resolution)
        undo_later(stack, "robot", robot.close)
        try:
            await robot.connect()
        except Exception as exc:  # noqa: BLE001 - any failure to reach the robot is one line for the user
            raise OSError(f"--robot {redact_url(args.robot)}: {exc}") from None
        await robot.prepare()
        tablet_note = await _tablet_problem(robot, args.tablet_host)
        tablet = None
        if tablet_note is None:
            tablet = await TabletServer(host=args.tablet_host).open()  # on this loop
            undo_later(stack, "tablet", tablet.aclose)
        service_bus = ZenohBus(default_config())
        undo_later(stack, "service bus", service_bus.close)
        bus = ZenohBus(default_config(connect=service_bus.locators()), loop=loop)
        undo_later(stack, "controller bus", bus.close)
        service = InProcessService(service_bus, model, robot_id, place.data_dir)
        undo_later(stack, "feedback service", service.close)
        service.up()
        await wait_for_service(bus, robot_id)
        feed = None
        if kind == "camera" or tablet is not None:
            feed = FrameFeed(robot).start()
            undo_later(stack, "camera feed", feed.stop)
        wiring = open_session(behaviour, place, robot=robot, bus=bus, service=service, tablet=tablet, feed=feed,
                              signals=signals, robot_id=robot_id, user=args.user, enrolled=enrolled)
        session = wiring.session
        estimated: list[float] = []  # when each camera pose was published
        publish = wiring.run_beside(_camera(bus, robot_id, feed, source, estimated) if kind == "camera"
                                    else _replay(bus, robot_id, source))
        publish.add_done_callback(lambda t: not t.cancelled() and session.running
                                  and session.request_stop("poses ended"))
        record = await coach(wiring, SESSION_TIMEOUT_S)
        await release(wiring)
        extra = {"poses": _pose_rate(estimated)} if kind == "camera" else {}
        return conclude(wiring, place, record, model, started, robot=redact_url(args.robot), pose_source=kind, **extra,
                        tablet_page=_tablet_report(tablet, args.tablet_host, tablet_note),
                        robot_settings={"problems": list(robot.autonomy.problems)})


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
    return Pose.of(seq, time.monotonic() if stamp is None else stamp, keypoints, FRAME_WIDTH, FRAME_HEIGHT).to_dict()


async def _replay(bus: ZenohBus, robot_id: str, poses: np.ndarray) -> None:
    """Publish an OpenPose sequence at 30 fps, then return (the session then says goodbye)."""
    loop = asyncio.get_running_loop()
    pose_key, next_at = key(robot_id, "pose"), loop.time()
    for seq, keypoints in enumerate(poses):
        bus.publish(pose_key, _pose_message(seq, keypoints))
        next_at += 1.0 / REPLAY_FPS
        await asyncio.sleep(max(0.0, next_at - loop.time()))
    logger.info("pose replay finished (%d frames)", len(poses))


def _pose_rate(published: list[float]) -> dict[str, Any]:
    """Poses the estimator gave and their rate: below the camera's when the estimator cannot keep
    up (a busy machine), which the tempo and the stillness gate feel first."""
    span = published[-1] - published[0] if len(published) >= 2 else 0.0
    return {"estimated": len(published), "fps": round((len(published) - 1) / span, 2) if span > 0 else 0.0}


async def _camera(bus: ZenohBus, robot_id: str, feed: FrameFeed, estimator: Any, published: list[float]) -> None:
    """Estimate poses from the camera's frames and publish them, each newest frame once; the
    time of each publication is appended to ``published``."""
    pose_key, seq, seen = key(robot_id, "pose"), 0, 0
    while True:
        frame = await feed.next(seen)
        seen = frame.seq
        keypoints = await asyncio.to_thread(estimator.estimate, frame.image)
        bus.publish(pose_key, _pose_message(seq, keypoints, frame.taken))  # stamped when asked for
        published.append(time.monotonic())
        seq += 1
