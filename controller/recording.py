"""``coach record --robot URL``: the expert's demonstration recorded live on a Pepper.

The behaviour file (``behaviours/record_demonstration.yaml``, the same format as the coaching
behaviour, validated by :mod:`behaviours.loader`) says what Pepper says and does: greet, ask the
expert to step into view until framed well (:func:`gwr.positioning.check_positioning` on each
pose, the ``{move}`` phrases), to stand still and then to perform the exercise N times, count
each rep aloud, and say whether the reps were consistent. :class:`RecordingSession` is the code
behind it, the model of a :class:`~controller.machine.CoachMachine`, acting only through the
:class:`~adapters.robot.Robot`.

The camera is subscribed once, by a :class:`~adapters.frames.FrameFeed` (``coach run``'s, at
``--camera-resolution``); one task takes each newest frame, runs the pose estimator, draws the
skeleton on that frame for the tablet (:func:`adapters.overlay.draw_overlay` into a
:class:`~adapters.tablet.TabletServer`, served on the address facing the robot under a per-session
token) and hands the pose to the session, which keeps the
demonstration (:class:`gwr.live_demo.LiveDemonstration`: from the moment the expert stands still,
reps found by the rule the recording is judged by). The recording ends after N reps or a touch of
Pepper's head; the reps are then compared (:mod:`controller.recorded`), Pepper says the verdict,
and the exercise is learnt and the model written as ``coach record --from`` does.
"""
from __future__ import annotations

import argparse
import asyncio
import logging
import math
from collections.abc import Awaitable, Callable
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from adapters.frames import FrameFeed
from adapters.naoqi import NaoqiRobot, redact_url
from adapters.naoqi_camera import parse_resolution
from adapters.overlay import draw_overlay
from adapters.pose_estimator import EstimatorUnavailable, PoseEstimator, make_estimator
from adapters.robot import FRAME_HEIGHT, FRAME_WIDTH, Robot
from adapters.tablet import TabletServer
from behaviours.loader import load_behaviour
from behaviours.schema import Behaviour, StateSpec, issue_phrase
from controller.errors import UsageError
from controller.machine import CoachMachine
from controller.recorded import analyse_demonstration, learn_and_save, refusal, report
from controller.robot_args import check_robot_args
from controller.phrases import NAOQI_LANGUAGES, NO_ISSUE, move_phrase, plural_key
from controller.pump import TriggerPump
from gwr.demonstration import Demonstration, DemonstrationParams
from gwr.enrolment import NoRepError
from gwr.live_demo import STEADY_FPS, LiveDemonstration
from gwr.positioning import check_positioning, usable
from gwr.subnode import SubnodeGWR

logger = logging.getLogger(__name__)

RECORD_TIMEOUT_S = 600.0
LOST_AFTER_S = 1.0  # nobody seen for this long: person_lost
POSITIONED_FRAMES = 3  # framed well in this many poses in a row: positioned
CLOSE_GRACE_S = 5.0


def record_behaviour_path() -> Path:
    """The shipped recording behaviour."""
    return Path(str(resources.files("behaviours") / "record_demonstration.yaml"))


def add_live_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a live recording (``--robot``)."""
    live = p.add_argument_group("live on a Pepper (--robot)")
    live.add_argument("--behaviour", type=Path, help="the recording's behaviour YAML "
                                                     "(default: behaviours/record_demonstration.yaml)")
    live.add_argument("--language", help="the language Pepper speaks (default: the behaviour's coaching.language)")
    live.add_argument("--tablet-host", default=None,
                      help="address of this machine the tablet loads the page from (default: the one facing the robot)")
    live.add_argument("--camera-resolution", default="auto",
                      help="auto (the largest giving 10 fps, measured), qqvga, qvga, vga or 4vga")
    live.add_argument("--timeout", type=float, default=RECORD_TIMEOUT_S,
                      help=f"end the recording after this many seconds (default {RECORD_TIMEOUT_S:g})")


class RecordingSession:
    """The live recording of one demonstration: the model of the recording behaviour's machine.

    Parameters
    ----------
    behaviour : Behaviour
        The recording behaviour (its conditions are this class's properties).
    robot : Robot
    judge : callable(keypoints at STEADY_FPS) -> (Demonstration or None, refusal or None)
        Compares the recorded reps (None: no complete rep) and says why they cannot be learnt.
    reps : int
        Reps to ask for.
    language : str or None
    tablet_url : str or None
        The live view, shown on the tablet during the recording.
    """

    def __init__(self, behaviour: Behaviour, robot: Robot,
                 judge: Callable[[np.ndarray], tuple[Demonstration | None, str | None]], *,
                 reps: int, language: str | None = None, tablet_url: str | None = None) -> None:
        self.behaviour, self.robot, self.judge = behaviour, robot, judge
        self.reps = int(reps)
        self.language = language or behaviour.coaching.language
        if self.language not in behaviour.languages:
            raise ValueError(f"language {self.language!r} is not one of the behaviour's "
                             f"({', '.join(behaviour.languages)})")
        self.tablet_url = tablet_url
        self.machine = CoachMachine(self, behaviour)
        self.demo = LiveDemonstration(DemonstrationParams())
        self.count = 0
        self.visible = self.positioned = False
        self.placed = False  # framed well, or wholly in view when the positioning hint gave up
        self._in_view = False  # every joint in the frame on the latest pose
        self.moves: list[str] = []
        self.states: list[str] = []
        self.said: list[str] = []
        self.errors: list[str] = []
        self.stopped_by: str | None = None
        self.result: Demonstration | None = None
        self.refused: str | None = None
        self.camera: dict[str, Any] = {}  # the camera feed's figures, once over
        self._framed = 0
        self._last_seen = -math.inf
        self._pending = 0  # reps found, not yet counted aloud
        self._entry = 0
        self._choices: dict[str, int] = {}
        self.pump = TriggerPump(self.machine, self.errors)
        self._finished = asyncio.Event()
        self._speech = asyncio.Lock()
        self._recording = asyncio.Lock()  # the demonstration is updated and read one at a time
        self._judging = False

    # ------------------------------------------------------------------ conditions (behaviour)
    @property
    def is_positioned(self) -> bool:
        return self.positioned

    @property
    def in_view(self) -> bool:
        return self._in_view

    @property
    def demo_started(self) -> bool:
        return self.demo.started

    @property
    def all_reps_done(self) -> bool:
        return self.count >= self.reps

    @property
    def no_reps(self) -> bool:
        return self.result is None

    @property
    def one_rep(self) -> bool:
        return self.result is not None and len(self.result.reps) == 1

    @property
    def reps_usable(self) -> bool:
        return self.result is not None and self.refused is None

    @property
    def reps_consistent(self) -> bool:
        consistency = self.result.consistency_px if self.result is not None else None
        return self.reps_usable and consistency is not None and consistency <= DemonstrationParams().warn_px

    # ------------------------------------------------------------------ running
    async def run(self, timeout: float) -> None:
        """Greet, record, judge, say goodbye; return once back in ``idle`` (or after ``timeout`` s)."""
        self.pump.start()
        self.robot.on_touch(self._on_touch)
        if self.tablet_url is not None:
            self._spawn(self.robot.show_tablet(self.tablet_url), "tablet")
        self.enqueue("start")
        try:
            await asyncio.wait_for(self._finished.wait(), timeout)
        except asyncio.TimeoutError:
            await self.give_up(f"the recording did not end within {timeout:g} s (state {self.machine.state})")
        finally:
            await self.machine.close()
            await self.pump.close(CLOSE_GRACE_S)
            if self.tablet_url is not None:
                await self.robot.hide_tablet()

    async def give_up(self, reason: str) -> None:
        """End at once (out of time): what was recorded is judged all the same, nothing more is said."""
        self.errors.append(reason)
        if not self._judging:
            self._judging = True
            await self._judge()
        self._finished.set()

    def enqueue(self, item: str | Callable[[], str | None]) -> None:
        self.pump.put(item)

    def _spawn(self, coro: Awaitable[Any], what: str) -> asyncio.Task[Any]:
        return self.pump.spawn(coro, what)

    def _on_touch(self, sensor: str) -> None:
        logger.info("head touched (%s): ending the recording", sensor)
        self.stopped_by = f"touch {sensor}"
        self.enqueue("stop")

    # ------------------------------------------------------------------ poses (on the loop)
    async def pose(self, keypoints: np.ndarray, stamp: float) -> None:
        """The next estimated pose (25, 3) taken at ``stamp`` s (monotonic)."""
        if usable(keypoints):
            self._last_seen = stamp
            if not self.visible:
                self.visible = True
                self.enqueue("person_seen")
            verdict = check_positioning(keypoints, FRAME_WIDTH, FRAME_HEIGHT)
            self.moves = verdict.moves
            self._in_view = not verdict.missing
            self._framed = self._framed + 1 if verdict.ok else 0
            if self._framed >= POSITIONED_FRAMES and not self.positioned:
                self.positioned = self.placed = True
                self.enqueue("positioned")
        elif self.visible and stamp - self._last_seen > LOST_AFTER_S:
            self.visible = self.positioned = self.placed = self._in_view = False
            self._framed = 0
            self.enqueue("person_lost")
        if self._judging or not (self.demo.started or "recording" in self.machine.answers() and self.placed):
            return
        async with self._recording:
            was = self.demo.started
            new = await asyncio.to_thread(self.demo.update, keypoints, stamp)
            if self.demo.started and not was:
                self.enqueue("recording")
            for _ in range(new):
                self._pending += 1
                self.enqueue(self._next_rep)

    def _next_rep(self) -> str | None:
        """Count one found rep when the machine waits for one."""
        if not self._pending or "rep_done" not in self.machine.answers():
            return None
        self._pending -= 1
        self.count += 1
        logger.info("rep %d found", self.count)
        return "rep_done"

    # ------------------------------------------------------------------ entry hooks
    def on_state(self, name: str, spec: StateSpec) -> None:
        """Every state entered: record, log; start its speech and gesture."""
        self._entry += 1
        self.states.append(name)
        logger.info("state %s", name)
        if spec.say is None and spec.gesture is None:
            return
        text = self._phrase(spec.say) if spec.say is not None else None
        self._spawn(self._perform(name, self._entry, text, spec.gesture, spec.done), f"{name} speech")

    def on_enter_recording_greet(self) -> None:
        if self.visible:
            self.enqueue("person_seen")

    def on_enter_recording_positioning(self) -> None:
        if self.positioned:
            self.enqueue("positioned")

    def on_enter_recording_still(self) -> None:
        self.placed = self.placed or self._in_view  # entered on the hint's timeout: recorded where they stand

    def on_enter_recording_demonstrate_rep(self) -> None:
        self.enqueue(self._next_rep)

    def on_enter_check(self) -> None:
        self._judging = True  # the demonstration ends here
        self._spawn(self._check(), "comparing the reps")

    def on_enter_idle(self) -> None:
        self._finished.set()

    async def _check(self) -> None:
        await self._judge()
        self.enqueue("checked")

    async def _judge(self) -> None:
        """Compare the reps recorded (off the loop)."""
        async with self._recording:
            steady = self.demo.steady()
        if len(steady) >= 2:
            self.result, self.refused = await asyncio.to_thread(self.judge, steady)

    # ------------------------------------------------------------------ speaking
    def _values(self) -> dict[str, Any]:
        values: dict[str, Any] = {"user": "", "count": self.count, "reps": self.reps,
                                  "remaining": max(self.reps - self.count, 0), "main_issue": "", "progress": ""}
        worst = self.result.worst_part() if self.result is not None else None
        if worst is not None:
            values["count"] = len(self.result.reps)
        values["joint"] = self._issue_name(worst[0] if worst is not None else NO_ISSUE, values)
        phrase = move_phrase(self.moves, self.visible)
        values["move"] = self._render(phrase, values) if phrase in self.behaviour.phrases else ""
        return values

    def _phrase(self, key: str) -> str:
        values = self._values()
        return " ".join(self._render(plural_key(self.behaviour, key, self.language, values), values).split())

    def _issue_name(self, issue: str, values: dict[str, Any]) -> str:
        """How ``{joint}`` names the body part: the behaviour's phrase ``joint_<part>``, or its name."""
        key = issue_phrase(issue)
        return self._render(key, values) if key in self.behaviour.phrases else issue

    def _render(self, key: str, values: dict[str, Any]) -> str:
        choice = self._choices.get(key, 0)
        self._choices[key] = choice + 1
        return self.behaviour.phrases[key].render(self.language, values, choice)

    async def _perform(self, state: str, entry: int, text: str | None, gesture: str | None,
                       done: str | None) -> None:
        """Say and gesture together, one state after the other; then report completion if still there."""
        async with self._speech:
            jobs = []
            if text:
                self.said.append(text)
                jobs.append(self.robot.say(text, NAOQI_LANGUAGES.get(self.language)))
            if gesture is not None:
                jobs.append(self.robot.gesture(self.behaviour.gestures[gesture]))
            for result in await asyncio.gather(*jobs, return_exceptions=True):
                if isinstance(result, BaseException):
                    logger.error("%s: robot call failed: %s", state, result)
                    self.errors.append(f"{state}: {result}")
        if done is not None and entry == self._entry and self.machine.state == state:
            self.enqueue(done)


async def _poses(feed: FrameFeed, estimator: PoseEstimator, session: RecordingSession,
                 tablet: TabletServer | None) -> None:
    """Each newest camera frame through the estimator to the session, the skeleton drawn on it for the
    tablet (the frame estimated is the frame shown)."""
    seen = 0
    while True:
        frame = await feed.next(seen)
        seen = frame.seq
        keypoints = await asyncio.to_thread(estimator.estimate, frame.image)
        await session.pose(keypoints, frame.taken)  # stamped when asked for
        if tablet is not None:
            instruction = "" if session.positioned or not session.moves else ", ".join(session.moves)
            tablet.update(draw_overlay(frame.image, keypoints, rep=session.count or None, instruction=instruction),
                          rep=session.count, instruction=instruction)


def record_live(args: argparse.Namespace, model: SubnodeGWR | None) -> int:
    """``coach record --robot``: record, judge and learn a demonstration live (module docstring)."""
    behaviour = load_behaviour(args.behaviour or record_behaviour_path())
    reps = args.reps or behaviour.coaching.reps
    _, args.tablet_host = check_robot_args(args)
    try:
        args.camera_resolution = parse_resolution(args.camera_resolution)
    except ValueError as exc:
        raise UsageError(f"--camera-resolution: {exc}") from None
    if args.language is not None and args.language not in behaviour.languages:
        raise UsageError(f"--language {args.language!r}: {behaviour.path} speaks {', '.join(behaviour.languages)}")
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise UsageError(f"--timeout {args.timeout:g}: must be a number of seconds > 0")
    try:
        estimator = make_estimator("camera")
    except EstimatorUnavailable as exc:
        raise UsageError(f"--robot: the pose estimator is unavailable ({exc})") from None
    source = f"live on {redact_url(args.robot)}"

    def judge(steady: np.ndarray) -> tuple[Demonstration | None, str | None]:
        try:
            demo = analyse_demonstration(args, model, steady, STEADY_FPS, source)
        except (NoRepError, ValueError) as exc:
            logger.info("%s", exc)
            return None, None
        return demo, refusal(demo, source)

    try:
        session = asyncio.run(_live(args, behaviour, estimator, judge, reps))
    finally:
        estimator.close()
    if session.result is None:
        raise ValueError(f"{source}: no complete rep found ({session.count} counted; the expert must leave "
                         "standing, go through the exercise and come back to standing while in view)")
    if session.refused is not None:
        raise ValueError(session.refused)
    result = learn_and_save(args, model, session.result, source)
    result.live = {"reps_counted": session.count, "reps_asked": reps, "states": session.states,
                   "said": session.said, "stopped_by": session.stopped_by, "errors": session.errors,
                   "camera": session.camera}
    report(result, args.json)
    return 0


async def _live(args: argparse.Namespace, behaviour: Behaviour, estimator: PoseEstimator,
                judge: Callable[[np.ndarray], tuple[Demonstration | None, str | None]], reps: int) -> RecordingSession:
    robot = NaoqiRobot(args.robot, camera_resolution=args.camera_resolution)
    tablet: TabletServer | None = None
    feed: FrameFeed | None = None
    poses: asyncio.Task[None] | None = None
    try:
        try:
            await robot.connect()
        except Exception as exc:  # noqa: BLE001 - any failure to reach the robot is one line for the user
            raise OSError(f"--robot {redact_url(args.robot)}: {exc}") from None
        await robot.prepare()
        if await robot.has_tablet():
            tablet = TabletServer(host=args.tablet_host).start()
        else:
            logger.warning("the robot has no ALTabletService: the recording goes on with speech and gestures")
        session = RecordingSession(behaviour, robot, judge, reps=reps, language=args.language,
                                   tablet_url=tablet.url if tablet is not None else None)
        feed = FrameFeed(robot).start()  # the one camera subscription
        poses = asyncio.get_running_loop().create_task(_poses(feed, estimator, session, tablet))
        await session.run(args.timeout)
        session.camera = {**robot.camera.report(), **feed.stats()}
        logger.info("recording: states %s; said %s", session.states, session.said)
        return session
    finally:
        if poses is not None:
            poses.cancel()
            await asyncio.gather(poses, return_exceptions=True)
        if feed is not None:
            await feed.stop()
        await robot.close()
        if tablet is not None:
            tablet.stop()
