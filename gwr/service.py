"""The feedback service: one process scores the poses of many robots on a message bus.

Transport-agnostic: it is given a bus object with ``publish(key, dict)``, ``subscribe(key_expr,
callback(key, dict))``, ``declare_queryable(key_expr, handler(key, dict) -> dict)`` and
``declare_token(key)`` (``adapters.bus`` provides Zenoh and in-memory ones); it never imports a
transport. Per robot id it keeps its own state; the wire contract is docs/wire-contract.md.

Per robot, in one of three modes (the per-robot state and its steps: :mod:`gwr.live`):

- ``idle``: no feedback; a ``positioning`` event (:mod:`gwr.positioning`) every
  ``POSITIONING_PERIOD_S`` from the latest pose;
- ``exercise`` (after ``start``): once the person stands still in a standing pose, Algorithm 2
  lines 1-2 select what to follow (the requesting user's own subnodes when they are enrolled,
  else the smallest first-frame ``d_pose`` over the parent and every user's subnodes, the body
  scaled to each); the median of those still frames is the person's own standing pose for the
  phase tracker (:mod:`gwr.phase`). Every pose then gets one ``feedback`` message, compared
  with the trajectory at its own phase, and a ``rep_done`` event closes each rep with its
  verdict (:mod:`gwr.verdict`);
- ``enroll``: from the still frames on, the poses are recorded until the tracker sees a full
  rep; the recording is learnt through Algorithm 2 (``learn_user``, forced: the user asked to be
  enrolled, and their baseline is read off its best rep aligned to the parent trajectory,
  :mod:`gwr.enrolment`); the profile is saved and ``enrollment_done`` emitted; back to idle.

"Stands still" (:class:`gwr.stillness.StillnessGate`): ``still_frames`` + 1 consecutive usable
frames (default 6, 0.2 s at 30 fps) whose mean joint speed, a least-squares slope over the pose
stamps so that keypoint jitter and a camera's frame rate do not count as motion, is below
``still_px_per_frame`` per 1/30 s (default 1.5; walking in at 3 m is about 4). Until the
selection, a pose of ``exercise`` gets feedback against the first step of what it would select
(no rep is tracked) and a pose of ``enroll`` is not recorded.

Events (``<prefix>/<robot>/events``, ``{"event": name, ...}``):

- ``selected`` when the selection is made: ``user`` (the requester, null for anonymous),
  ``followed`` (whose subnodes are followed, null: the parent trajectory), ``exercise``,
  ``mode``, ``seq`` (of the selection frame), ``first_frame_d_pose_px`` (mean joint error of the
  choice on that frame), ``max_joint_px``, ``learning_needed`` (Algorithm 2's trigger,
  :func:`gwr.subnode.learning_needed`: an enrolled user whose body changed should ``enroll``
  again; for a user on their own subnodes a joint must be ``OWN_BODY_JOINT_FACTOR`` × ``d_t,pose``
  off, not just ``d_t,pose``), ``learning_rule`` (the rule that decided, in words) and ``scale``;
- ``rep_done`` per rep (``exercise``), ``enrollment_done`` (``enroll``), ``positioning``
  (``idle``), ``person_lost``.

Every mode: ``person_lost`` once, after ``LOST_AFTER_S`` without a usable pose (at least
``MIN_USABLE_JOINTS`` confident joints); a rep in progress is then dropped, and the next usable
frame selects again. Time comes from ``tick(now)``, called by a timer in ``coach serve`` and by
hand in tests; arrival times from the injectable ``clock``.

Fleet scale: pose callbacks only enqueue; a worker takes everything pending at once, tracks each
robot's poses in order, and scores them all in one batched distance computation (each frame at
its phase and within the timing tolerance), keeping every robot's order. Controls travel
through the same queue, so a ``start`` affects exactly the poses sent after it. Without a worker
(``threaded=False``) every message is handled in the caller's thread.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from itertools import chain
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gwr.body25 import JOINTS, N_JOINTS
from gwr.feedback import joint_errors, red_joints, rescale
from gwr.live import ENROLL_BUFFER_FRAMES, STANDING_PLAUSIBLE_PX, Followed, RobotState
from gwr.messages import (
    DEFAULT_PREFIX,
    MAX_DIMENSION,
    ControlReply,
    ControlRequest,
    Event,
    MessageError,
    Pose,
    finite_number,
    key,
)
from gwr.filters import filter_many
from gwr.phase import PhaseReference, PhaseUpdate, interpolate, track_many
from gwr.positioning import check_positioning, usable
from gwr.profiles import Profiles
from gwr.scoring import candidate_phases, unlike_standing
from gwr.stillness import STILL_FRAMES, STILL_PX_PER_FRAME, StillnessGate, update_many
from gwr.subnode import SubnodeGWR, check_user_id, learning_needed

if TYPE_CHECKING:
    from typing import Self

logger = logging.getLogger(__name__)

LOST_AFTER_S = 1.0
POSITIONING_PERIOD_S = 0.4  # 2.5 Hz, above the contract's 2 Hz with a timer's slack
CONTROL_TIMEOUT_S = 5.0
INLINE_GAP_S = 0.002  # a pose this long after the previous one comes alone: handled on arrival
ENROLL_TAIL_S = 0.4  # recorded after the enrolment rep ends, before it is learnt
OWN_BODY_JOINT_FACTOR = 2.0  # a user on their own subnodes is learnt again when a joint is this × d_t,pose off
Scorer = Callable[..., np.ndarray]  # (observed, expected, params, *, roll) -> errors, like joint_errors


_NUMBER_TYPES = {int, float}


def _fast_pose(data: Any) -> tuple[Pose, np.ndarray] | None:
    """A plainly valid pose and its keypoints (25, 3) checked in a few vectorised steps, else None.

    Accepts a subset of what :meth:`Pose.from_dict` accepts (JSON ints and floats only, no
    integral floats for the integers); anything else goes to it, for its verdict and message.
    """
    if type(data) is not dict:
        return None
    try:
        seq, stamp, width, height, kps = (data["seq"], data["stamp"], data["width"], data["height"],
                                          data["keypoints"])
    except KeyError:
        return None
    if not (type(seq) is int and type(width) is int and type(height) is int
            and type(stamp) in _NUMBER_TYPES and finite_number(stamp)
            and 0 < width <= MAX_DIMENSION and 0 < height <= MAX_DIMENSION
            and type(kps) is list and len(kps) == N_JOINTS and set(map(type, kps)) == _LIST
            and set(map(type, chain.from_iterable(kps))) <= _NUMBER_TYPES):
        return None
    try:
        arr = np.array(kps, dtype=np.float64)
    except (ValueError, OverflowError):  # ragged
        return None
    if arr.shape != (N_JOINTS, 3):
        return None
    lo, hi = arr.min(axis=0).tolist(), arr.max(axis=0).tolist()
    # written so that a NaN fails every comparison
    if not (lo[0] >= -_LIMIT and lo[1] >= -_LIMIT and hi[0] <= _LIMIT and hi[1] <= _LIMIT
            and lo[2] >= 0.0 and hi[2] <= 1.0):
        return None
    return Pose(seq=seq, stamp=float(stamp), width=width, height=height, keypoints=kps), arr


_LIST = {list}
_LIMIT = 10 * MAX_DIMENSION


@dataclass
class _Frame:
    """One parsed pose on its way through a batch."""

    state: RobotState
    pose: Pose
    keypoints: np.ndarray  # (25, 3) filtered, in the model's frame
    raw: np.ndarray | None = None  # (25, 3) as received, in the model's frame (an enrolment records these)
    mode: str = "idle"  # the robot's mode when the pose arrived
    expected: np.ndarray | None = None  # trajectory followed (T, 25, 2); None: idle
    phase: float = 0.0  # where along it this pose is
    roll: float = 0.0
    scale: float = 1.0
    thresholds: np.ndarray | None = None
    user: str | None = None  # whose subnodes are followed (None: the parent's)
    update: PhaseUpdate | None = None  # None: nothing selected yet
    reps: int = 0  # the robot's reps when this pose was tracked
    tolerance: float = 0.0  # timing tolerance, trajectory steps (gwr.scoring.timing_tolerance)
    usable: bool = False  # enough confident joints to follow
    still: bool = False  # the stillness gate's verdict on it
    gated: bool = False  # the gate took it before tracking (the robot was not tracked yet)
    errors: np.ndarray | None = None  # (25,) its errors, once scored
    red: np.ndarray | None = None  # (25,) its red joints, once scored


class FeedbackService:
    """Scores ``<prefix>/<robot>/pose`` for each of ``robots`` and answers their control queries.

    Parameters
    ----------
    bus : object with publish / subscribe / declare_queryable / declare_token
    model : SubnodeGWR, fitted
        Its ``selection`` and ``learning_trigger`` are set to the product's choices below.
    robots : iterable of str
    prefix : str, default="coach"
    data_dir : path or None
        Profiles are read from and saved to ``data_dir/profiles/<user>.npz``; None: not saved.
    clock : callable returning seconds, default=time.monotonic
    threaded : bool, default=True
        Score in a worker thread (batched); False handles each message in the caller's thread.
    scorer : callable, default=gwr.feedback.joint_errors
        The batched distance computation (the torch backend plugs in here).
    still_frames : int, default=gwr.stillness.STILL_FRAMES
        Frame-to-frame steps the person must stand still over before the selection (0: select on
        the first usable frame).
    still_px_per_frame : float, default=gwr.stillness.STILL_PX_PER_FRAME
        Mean joint speed below which the person stands still.
    red_window : int, default=3
        ``joint_red`` in feedback is the majority of the raw verdicts of the last ``red_window``
        frames (1: each frame's own verdict); see :meth:`_debounced`.
    """

    def __init__(self, bus: Any, model: SubnodeGWR, robots: Iterable[str], *,
                 prefix: str = DEFAULT_PREFIX, data_dir: str | Path | None = None,
                 clock: Callable[[], float] = time.monotonic, threaded: bool = True,
                 scorer: Scorer = joint_errors, selection: str = "user",
                 learning_trigger: str = "any_joint", still_frames: int = STILL_FRAMES,
                 still_px_per_frame: float = STILL_PX_PER_FRAME, red_window: int = 3,
                 own_intake: bool = True) -> None:
        model._check_fitted()
        if not isinstance(red_window, int) or not 1 <= red_window <= 30:
            raise ValueError(f"red_window={red_window!r} must be an integer in 1..30")
        self.red_window = red_window
        self.bus, self.model, self.prefix = bus, model, prefix
        model.selection, model.learning_trigger = selection, learning_trigger
        self.params = model.params_
        self.data_dir = Path(data_dir) if data_dir is not None else None
        self.clock, self.threaded, self.scorer = clock, threaded, scorer
        robots = list(dict.fromkeys(robots))
        if not robots and own_intake:
            raise ValueError("robots: at least one robot id is needed")
        for r in robots:
            check_robot_id(r)
        StillnessGate(still_frames, still_px_per_frame)  # checks them once, with a clear message
        self._still = (still_frames, still_px_per_frame)
        self.own_intake = own_intake
        self.robots: dict[str, RobotState] = {}
        self._keys: dict[str, dict[str, str]] = {}
        for r in robots:
            self._new_robot(r)
        self._trajectories: dict[tuple[str, str | None], Followed] = {}
        self.profiles = Profiles(model, self.data_dir)
        self._lock = threading.RLock()
        self._queue: deque = deque()
        self._idle = False  # the worker waits for work
        self._inline = False  # a pose is being handled on the transport's thread
        self._last_arrival = -math.inf
        self._wake = threading.Condition()
        self._worker: threading.Thread | None = None
        self._running = False
        self._handles: list[Any] = []
        self._tokens: dict[str, Any] = {}

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> FeedbackService:
        """Subscribe, declare the control queryables and the liveliness tokens, start the worker.

        Without ``own_intake`` the caller delivers poses and controls (:meth:`submit_pose`,
        :meth:`submit_control`; :mod:`gwr.fleet` does, for the robots a replica owns) and only
        the service tokens are declared here.
        """
        self._running = True
        if self.threaded:
            self._worker = threading.Thread(target=self._work, name="feedback-service", daemon=True)
            self._worker.start()
        if self.own_intake:
            for robot, keys in self._keys.items():
                self._handles.append(self.bus.subscribe(keys["pose"], self._pose_callback(robot)))
                self._handles.append(self.bus.declare_queryable(keys["control"], self._control_callback(robot)))
        for robot, keys in self._keys.items():
            self._tokens[robot] = self.bus.declare_token(keys["service"])
        logger.info("feedback service up for %d robot(s): %s", len(self.robots), ", ".join(self.robots))
        return self

    def add_robot(self, robot: str) -> None:
        """Serve ``robot`` from now on (fresh state; its service token declared)."""
        with self._lock:
            if robot in self.robots:
                return
            self._new_robot(robot)
        if self._running:
            self._tokens[robot] = self.bus.declare_token(self._keys[robot]["service"])
        logger.info("%s: served here", robot)

    def remove_robot(self, robot: str) -> None:
        """Stop serving ``robot``: its token withdrawn, its state and anything queued for it dropped
        (a user's saved profile stays on disk; what an enrolment in progress recorded is lost)."""
        token = self._tokens.pop(robot, None)
        if token is not None:
            _withdraw(token)
        with self._lock:
            st = self.robots.pop(robot, None)
            self._keys.pop(robot, None)
        if st is not None:
            logger.info("%s: no longer served here (%d poses in)", robot, st.stats["poses_in"])

    def _new_robot(self, robot: str) -> None:
        check_robot_id(robot)
        self.robots[robot] = RobotState(robot, still=StillnessGate(*self._still))
        self._keys[robot] = {k: key(robot, k, self.prefix) for k in ("pose", "feedback", "events", "control", "service")}

    def close(self) -> None:
        """Withdraw the tokens, stop taking messages, finish what is queued, flush profiles."""
        for handle in list(self._tokens.values()) + self._handles:
            _withdraw(handle)
        self._tokens, self._handles = {}, []
        self._running = False
        with self._wake:
            self._wake.notify_all()
        if self._worker is not None:
            self._worker.join(timeout=10.0)
            self._worker = None
        self._drain()
        self.flush_profiles()
        logger.info("feedback service stopped")

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self, robot: str) -> dict[str, int]:
        """Counters of one robot: poses_in, feedback_out, dropped, events_out, reps, controls, ..."""
        with self._lock:
            return dict(self.robots[robot].stats)

    # ------------------------------------------------------------------ intake
    def _pose_callback(self, robot: str) -> Callable[[str, Any], None]:
        def on_pose(_key: str, payload: Any) -> None:
            self.submit_pose(robot, payload)
        return on_pose

    def _control_callback(self, robot: str) -> Callable[[str, Any], dict[str, Any]]:
        def on_control(_key: str, request: Any) -> dict[str, Any]:
            return self.submit_control(robot, request)
        return on_control

    def submit_pose(self, robot: str, payload: Any) -> None:
        """Take one pose payload (a dict as received) for ``robot``.

        When the worker waits for work, nothing is queued and the pose comes alone (none in the
        last ``INLINE_GAP_S``), the pose is handled right here on the caller's (the transport's)
        thread: one pose at 30 fps then costs no hand-off to the worker and no thread wake-up.
        Otherwise it is queued for the worker's next batch (a fleet's burst is cheaper batched);
        the worker, woken only when it waits, takes it after the pose in hand, so a robot's order
        holds.
        """
        now = self.clock()
        item = ("pose", robot, payload, now)
        if not self.threaded:
            self._process([item])
            return
        with self._wake:
            # inline only for a pose that comes alone: in a burst the worker's batch is cheaper
            alone, self._last_arrival = now - self._last_arrival >= INLINE_GAP_S, now
            inline = alone and self._idle and not self._queue and not self._inline
            if inline:
                self._inline = True
            else:
                self._queue.append(item)
                if self._idle:
                    self._wake.notify()
        if inline:
            try:
                self._process_safely([item])
            finally:
                with self._wake:
                    self._inline = False

    def submit_control(self, robot: str, request: Any) -> dict[str, Any]:
        """Handle one control request; always returns a reply dict."""
        if not self.threaded or not self._running:
            with self._lock:
                return self._control(robot, request)
        done: Future = Future()
        with self._wake:
            self._queue.append(("control", robot, request, done))
            self._wake.notify()
        try:
            return done.result(timeout=CONTROL_TIMEOUT_S)
        except FutureTimeout:  # the worker is stuck; the caller still gets a reply
            return ControlReply(False, f"service busy: no answer within {CONTROL_TIMEOUT_S:g} s").to_dict()

    def _work(self) -> None:
        while True:
            with self._wake:
                # Producers notify only while _idle is set; checking the queue and waiting happen
                # under the lock they notify with, so no wake-up is lost.
                self._idle = True
                while not self._queue and self._running:
                    self._wake.wait(0.5)
                self._idle = False
                if not self._queue and not self._running:
                    return
            self._drain()

    def _drain(self) -> None:
        """Process everything queued: runs of poses as one batch, controls in between, in order."""
        while True:
            with self._wake:
                items = list(self._queue)
                self._queue.clear()
            if not items:
                return
            self._process_safely(items)

    def _process_safely(self, items: list[tuple]) -> None:
        try:
            self._process(items)
        except Exception:  # the worker must outlive one bad batch; its poses are lost, counted
            logger.exception("feedback service: a batch of %d message(s) failed", len(items))
            with self._lock:
                for item in items:
                    if item[0] == "pose" and item[1] in self.robots:
                        self.robots[item[1]].stats["dropped"] += 1

    def _process(self, items: list[tuple]) -> None:
        run: list[tuple] = []
        with self._lock:
            for item in items:
                if item[0] == "pose":
                    run.append(item)
                    continue
                self._score(run)
                run = []
                _, robot, request, done = item
                try:
                    done.set_result(self._control(robot, request))
                except Exception as exc:  # never leave a query unanswered
                    logger.exception("control for %s failed", robot)
                    done.set_result(ControlReply(False, f"internal error: {exc}").to_dict())
            self._score(run)

    # ------------------------------------------------------------------ scoring
    def _rounds(self, items: list[tuple]) -> list[list[tuple]]:
        """A run of poses split into rounds, a round holding at most one pose per robot (the next
        pose of each): the robots of a round are independent, each robot's rounds in its order."""
        rounds: list[list[tuple]] = []
        seen: dict[str, int] = {}
        for item in items:
            k = seen.get(item[1], 0)
            seen[item[1]] = k + 1
            if k == len(rounds):
                rounds.append([])
            rounds[k].append(item)
        return rounds

    def _parse_round(self, items: list[tuple]) -> list[_Frame]:
        """One pose per robot: parse each, then filter and track them all at once (what the
        feedback needs; the rest waits for :meth:`_after_round`)."""
        parsed = [self._parse(r, p, t) for _, r, p, t in items]
        frames = [f for f in parsed if f is not None]
        live = [f for f in frames if f.mode != "idle" and f.usable]
        if live:
            filtered = filter_many([f.state.filter for f in live], np.stack([f.raw for f in live]),
                                   [f.pose.stamp for f in live])
            for f, kp in zip(live, filtered):
                f.keypoints = kp
        # the stillness gate decides the selection now; once a robot is tracked it only marks
        # the still frames the wobble is measured on, after the feedback is out
        waiting = [f for f in frames if f.mode != "idle" and f.state.tracker is None]
        for f, still in zip(waiting, update_many([f.state.still for f in waiting],
                                                 [f.keypoints if f.usable else None for f in waiting],
                                                 [f.pose.stamp for f in waiting])):
            f.still, f.gated = still, True
        tracked = [f for f in frames if f.mode != "idle" and self._gate(f)]
        if tracked:
            updates = track_many([f.state.tracker for f in tracked], np.stack([f.keypoints for f in tracked]),
                                 [f.pose.stamp for f in tracked])
            for f, update in zip(tracked, updates):
                f.update, f.phase, f.reps = update, update.phase, f.state.reps
                # causally only the time since the last frame is known: half of it, as a whole rep uses
                f.tolerance = 0.5 * update.dt * f.state.followed.reference.fps
        return frames

    def _after_round(self, frames: list[_Frame]) -> None:
        """What a round's feedback did not wait for, in pose order: the stillness gate of the
        tracked robots, the wobble and thresholds, the rep in progress and its verdict, enrolment."""
        later = [f for f in frames if f.mode != "idle" and not f.gated]
        for f, still in zip(later, update_many([f.state.still for f in later],
                                               [f.keypoints if f.usable else None for f in later],
                                               [f.pose.stamp for f in later])):
            f.still = still
        for f in frames:
            if f.update is not None:
                f.state.tracked(f.update, f.keypoints, f.still, self.params)
            if f.expected is None or f.mode != f.state.mode:
                continue
            if f.mode == "exercise":
                self._rep_so_far(f)
            else:
                self._enroll_frame(f)

    def _parse(self, robot: str, payload: Any, arrival: float) -> _Frame | None:
        """Validate one pose, scale it to the model's frame; the robot's arrival bookkeeping."""
        st = self.robots.get(robot)
        if st is None:  # no longer served here (another replica took it): not ours to answer
            return None
        st.stats["poses_in"] += 1
        fast = _fast_pose(payload)
        if fast is not None:
            pose, kp = fast
        else:  # not plainly valid: the contract's validator decides and says why
            try:
                pose = Pose.from_dict(payload)
            except (MessageError, OverflowError) as exc:  # OverflowError: an integer beyond float range
                st.stats["dropped"] += 1
                logger.warning("%s: pose dropped (%s); %d dropped so far", robot, exc, st.stats["dropped"])
                return None
            kp = np.array(pose.keypoints, dtype=np.float64)
        st.last_pose = (kp, pose.width, pose.height, arrival)
        if pose.width != self.params.width or pose.height != self.params.height:
            kp = kp.copy()
            kp[:, 0] *= self.params.width / pose.width
            kp[:, 1] *= self.params.height / pose.height
        is_usable = usable(kp)
        if is_usable:
            st.last_seen, st.lost = arrival, False
        frame = _Frame(st, pose, kp, raw=kp, mode=st.mode, usable=is_usable)
        if st.mode != "idle" and is_usable:
            st.recent_raw.append((kp, pose.stamp))
        return frame

    def _gate(self, frame: _Frame) -> bool:
        """The selection for a filtered pose past the stillness gate; True when it is to be tracked."""
        st, filtered, pose = frame.state, frame.keypoints, frame.pose
        if st.tracker is None and frame.still:
            self._select(st, pose.seq)
        frame.reps = st.reps
        if st.tracker is None:  # not standing still yet: what it would follow now, no rep tracked
            chosen = self.model.select(filtered[None], st.exercise, st.user or None) if frame.usable else None
            frame.expected = chosen.expected if chosen is not None else self.model.reference_poses(st.exercise)
            return False
        # a snapshot: a later pose of the same batch may see another selection
        frame.expected, frame.user = st.followed.expected, st.selection.user
        frame.roll, frame.scale, frame.thresholds = st.roll, st.scale, st.thresholds
        frame.phase = st.tracker.phase
        return frame.usable

    def _followed(self, exercise: str, user: str | None, expected: np.ndarray) -> Followed:
        """The prepared trajectory of ``(exercise, user)``, shared by robots; rebuilt when it changed."""
        cached = self._trajectories.get((exercise, user))
        if cached is None or cached.expected.shape != expected.shape or not np.array_equal(cached.expected, expected):
            cached = Followed(expected, PhaseReference(expected, fps=self.model.exercise_fps(exercise)))
            self._trajectories[(exercise, user)] = cached
        return cached

    def _select(self, st: RobotState, seq: int) -> None:
        """Algorithm 2 lines 1-2 once the person stands still; the phase tracker follows the choice."""
        window = st.still.window
        parent_first = self.model.reference_poses(st.exercise)[0]
        far = float(unlike_standing(window[-1:], parent_first, self.params)[0])
        if far > STANDING_PLAUSIBLE_PX:  # still, but not standing (the bottom of a squat)
            logger.debug("%s: still %.1f px from standing: not a standing pose", st.robot, far)
            return
        st.still.reset()  # after a person_lost, they must stand still again
        chosen = self.model.select(window, st.exercise, st.user or None)
        st.begin(chosen, self._followed(st.exercise, chosen.user, chosen.expected), window, self.params)
        own = bool(st.user) and chosen.user == st.user  # their body may have changed: a wider margin
        needed, reason = learning_needed(chosen, self.params, self.model.learning_trigger,
                                         joint_px=OWN_BODY_JOINT_FACTOR * self.params.d_pose_px if own else None)
        logger.info("%s: following %s for %s (%s)", st.robot, chosen.user or "the parent trajectory",
                    st.exercise, reason)
        self._emit(st, "selected", {
            "user": st.user or None, "followed": chosen.user, "exercise": st.exercise, "mode": st.mode,
            "seq": seq, "first_frame_d_pose_px": round(chosen.d_pose_px, 3),
            "max_joint_px": round(chosen.max_joint_px, 3) if math.isfinite(chosen.max_joint_px) else None,
            "learning_needed": bool(needed), "learning_rule": reason, "scale": round(st.scale, 4)})

    def _score(self, items: list[tuple]) -> None:
        """Handle a run of poses round by round: each round tracked, scored in one batched
        distance computation and its feedback published, then its bookkeeping; order kept."""
        for one_round in self._rounds(items):
            frames = self._parse_round(one_round)
            self._publish_feedback([f for f in frames if f.expected is not None and f.mode == "exercise"])
            self._after_round(frames)

    def _publish_feedback(self, active: list[_Frame]) -> None:
        """Score the frames of a round at their phases (within the timing tolerance) and publish."""
        if not active:
            return
        tol = np.maximum(self.params.timing_tolerance_steps, [f.tolerance for f in active])
        phases = candidate_phases(np.array([f.phase for f in active]), tol)  # (k, n)
        k, n = phases.shape
        obs = rescale(np.stack([f.keypoints for f in active]), np.array([f.scale for f in active]))
        expected = np.empty((k, n, N_JOINTS, 2))
        for rows in _same_trajectory(active):
            expected[:, rows] = interpolate(active[rows[0]].expected, phases[:, rows])
        roll = np.tile(np.array([f.roll for f in active]), k)
        errors = self.scorer(np.tile(obs, (k, 1, 1)), expected.reshape((-1,) + expected.shape[2:]), self.params,
                             roll=roll)
        errors = np.fmin.reduce(errors.reshape(k, n, -1), axis=0)
        default = np.full(N_JOINTS, self.params.d_pose_px)
        red = red_joints(errors, self.params, np.stack([default if f.thresholds is None else f.thresholds
                                                        for f in active]))
        present = ~np.isnan(errors)
        count = present.sum(axis=1)
        d = np.where(count > 0, np.where(present, errors, 0.0).sum(axis=1) / np.maximum(count, 1), 0.0)
        rounded = np.round(errors, 3).tolist()
        for i, f in enumerate(active):
            f.errors, f.red = errors[i], red[i]
            self._feedback(f, errors[i], red[i], rounded[i], float(d[i]), bool(count[i] == N_JOINTS))

    def _debounced(self, st: RobotState, red: np.ndarray) -> np.ndarray:
        """Red on the tablet: over the joint's threshold in most of the last ``red_window`` frames.

        One frame of keypoint jitter past the threshold would otherwise make joints flicker red;
        the majority vote costs one frame (33 ms at 30 fps) before a real error shows. The rep
        summaries use every frame's own verdict.
        """
        if self.red_window <= 1:
            return red
        recent = st.recent_red
        recent.append(red)
        if len(recent) > self.red_window:
            recent.popleft()
        if len(recent) == 1:
            return red
        votes = np.add.reduce(recent)  # counts (a sum of two bool arrays would be their "or")
        return votes >= min(len(recent), self.red_window // 2 + 1)

    def _feedback(self, f: _Frame, errors: np.ndarray, red: np.ndarray, rounded: list[float], d: float,
                  complete: bool) -> None:
        """Publish one pose's feedback (``rounded``: its errors to 3 decimals, ``d`` their mean,
        ``complete``: every joint seen)."""
        st, u = f.state, f.update
        shown = self._debounced(st, red)
        n_steps = len(f.expected)
        tempo = u.tempo if u is not None else 0.0
        message = {
            "seq": f.pose.seq, "frame": st.rep_frame if u is not None and u.in_rep else 0,
            "joint_error_px": (rounded if complete else [None if math.isnan(e) else e for e in rounded]),
            "joint_red": shown.tolist(), "flagged": [JOINTS[j] for j in np.flatnonzero(shown)],
            "d_pose_px": round(d, 3), "rep": f.reps,
            "phase": round(min(max(f.phase / max(n_steps - 1, 1), 0.0), 1.0), 4),
            "tempo": round(tempo, 4),
        }
        keys = self._keys.get(st.robot)
        if keys is None:
            return  # removed meanwhile
        self.bus.publish(keys["feedback"], message)
        st.stats["feedback_out"] += 1

    def _rep_so_far(self, f: _Frame) -> None:
        """Keep a tracked frame for its rep; a rep it finishes gets its verdict (``rep_done``)."""
        st, u = f.state, f.update
        if u is None:
            return
        st.rep_so_far(f.raw, f.pose.stamp, u)
        if u.finished and u.rep is not None:
            st.stats["reps"] = f.reps
            self._emit(st, "rep_done", {"rep": f.reps, "user": f.user, "exercise": st.exercise,
                                        **st.rep_verdict(self.params, u.rep.tempo, f.thresholds)})
            st.rep = []

    # ------------------------------------------------------------------ enrolment
    def _enroll_frame(self, f: _Frame) -> None:
        st, u = f.state, f.update
        if st.tracker is None:
            return  # not standing still yet: walking into place is no part of the baseline
        if not st.enroll_frames:  # the still frames the standing pose was taken from come first
            for raw, stamp in list(st.recent_raw)[:-1]:
                st.enroll_frames.append(raw)
                st.enroll_stamps.append(stamp)
        st.enroll_frames.append(f.raw)
        st.enroll_stamps.append(f.pose.stamp)
        if u is not None and u.finished and st.enroll_until is None:
            # a little standing after the rep, so that the baseline's own alignment sees it end
            st.enroll_until = u.clock + ENROLL_TAIL_S
        if st.enroll_until is None or u is None or u.clock < st.enroll_until:
            return
        st.enroll_until = None
        if len(st.enroll_frames) >= ENROLL_BUFFER_FRAMES:
            logger.warning("%s: enrolment recording too long; waiting for the next rep", st.robot)
            st.forget_person()
            return
        frames, stamps = np.array(st.enroll_frames), np.array(st.enroll_stamps)
        try:
            result = self.model.learn_user(st.user, frames, st.exercise, stamps=stamps, force=True)
        except ValueError as exc:  # no complete rep in what was recorded: record the next one
            logger.warning("%s: enrolment of %s not learnt from %d frames (%s); waiting for the next rep",
                           st.robot, st.user, len(frames), exc)
            st.enroll_frames.clear()
            st.enroll_stamps.clear()
            return
        self._trajectories.pop((st.exercise, st.user), None)
        self.profiles.record(st.user, {
            "event": "enrolled", "exercise": st.exercise, "triggered": result.triggered,
            "first_frame_d_pose_px": round(result.first_frame_d_pose_px, 3), "frames": int(len(frames))})
        saved = self.profiles.save(st.user)
        self._emit(st, "enrollment_done", {
            "user": st.user, "exercise": st.exercise, "triggered": result.triggered,
            "first_frame_d_pose_px": round(result.first_frame_d_pose_px, 3), "profile_saved": saved})
        st.reset("idle", st.user, st.exercise)

    # ------------------------------------------------------------------ profiles
    def flush_profiles(self) -> None:
        """Save every profile with unsaved changes (session history)."""
        with self._lock:
            self.profiles.flush()

    # ------------------------------------------------------------------ control
    def _control(self, robot: str, payload: Any) -> dict[str, Any]:
        st = self.robots.get(robot)
        if st is None:
            return ControlReply(False, f"robot {robot!r} is not served by this replica").to_dict()
        st.stats["controls"] += 1
        try:
            req = ControlRequest.from_dict(payload)
            if req.exercise not in self.model.trajectories_:
                raise ValueError(f"exercise: unknown {req.exercise!r} (learned: {', '.join(self.model.trajectories_)})")
            if req.user or req.cmd == "enroll":
                try:
                    check_user_id(req.user)
                except ValueError as exc:
                    raise ValueError(f"user: {exc}") from None
            reply = self._command(st, req)
        except ValueError as exc:  # MessageError included
            st.stats["control_errors"] += 1
            logger.warning("%s: control refused: %s", robot, exc)
            return ControlReply(False, str(exc)).to_dict()
        return reply.to_dict()

    def _command(self, st: RobotState, req: ControlRequest) -> ControlReply:
        if req.cmd == "stop":
            reps, was = st.reps, st.mode
            if was == "exercise" and st.user:
                self.profiles.record(st.user, {"event": "session", "exercise": st.exercise, "reps": reps})
            st.reset("idle", st.user, st.exercise)
            return ControlReply(True, fields={"reps": reps, "was": was})
        if req.user:
            self.profiles.ensure(req.user)
        st.reset("exercise" if req.cmd == "start" else "enroll", req.user, req.exercise)
        enrolled = bool(req.user) and req.user in self.model.subnodes_[req.exercise]
        logger.info("%s: %s user=%r exercise=%s", st.robot, req.cmd, req.user, req.exercise)
        return ControlReply(True, fields={"mode": st.mode, "enrolled": enrolled})

    # ------------------------------------------------------------------ time
    def tick(self, now: float | None = None) -> None:
        """Time-driven events: ``person_lost`` and the periodic ``positioning``."""
        now = self.clock() if now is None else now
        with self._lock:
            for st in self.robots.values():
                if st.last_seen is not None and not st.lost and now - st.last_seen >= LOST_AFTER_S:
                    st.lost = True
                    if st.tracker is not None and st.tracker.in_rep:
                        logger.info("%s: rep in progress dropped (person lost)", st.robot)
                    st.forget_person()
                    self._emit(st, "person_lost", {"seconds": round(now - st.last_seen, 3), "mode": st.mode})
                if (st.mode == "idle" and st.last_pose is not None
                        and now - st.last_pose[3] < LOST_AFTER_S
                        and now - st.last_positioning >= POSITIONING_PERIOD_S):
                    kp, width, height, _ = st.last_pose
                    st.last_positioning = now
                    self._emit(st, "positioning", check_positioning(kp, width, height).to_dict())

    def _emit(self, st: RobotState, name: str, fields: dict[str, Any]) -> None:
        keys = self._keys.get(st.robot)
        if keys is None:
            return  # removed meanwhile
        self.bus.publish(keys["events"], Event(name, fields).to_dict())
        st.stats["events_out"] += 1
        logger.debug("%s: event %s", st.robot, name)


def _withdraw(handle: Any) -> None:
    """Undeclare a subscription, queryable or token; a closing transport may already have dropped it."""
    withdraw = getattr(handle, "close", None) or getattr(handle, "undeclare", None)
    if callable(withdraw):
        try:
            withdraw()
        except Exception as exc:  # noqa: BLE001
            logger.debug("undeclaring failed: %s", exc)


def _same_trajectory(frames: list[_Frame]) -> list[list[int]]:
    """Indices of the frames grouped by the trajectory they follow (the same array object)."""
    groups: dict[int, list[int]] = {}
    for i, f in enumerate(frames):
        groups.setdefault(id(f.expected), []).append(i)
    return list(groups.values())


def check_robot_id(robot: str) -> str:
    """A robot id is one chunk of a key expression: ``coach/<robot>/pose``."""
    if not isinstance(robot, str) or not robot or "/" in robot or any(c in robot for c in "*$?#"):
        raise ValueError(f"robot id {robot!r} must be a non-empty key chunk without / * $ ? #")
    return robot


def check_robot_ids(text: str) -> list[str]:
    """``"r1,r2"`` → ``["r1", "r2"]``; refuses an empty list or an id that is not a key chunk."""
    robots = [check_robot_id(r.strip()) for r in text.split(",") if r.strip()]
    if not robots:
        raise ValueError("robots: give at least one robot id")
    return robots


__all__ = ["LOST_AFTER_S", "POSITIONING_PERIOD_S", "FeedbackService", "RobotState", "check_robot_id",
           "check_robot_ids"]
