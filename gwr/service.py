"""The feedback service: one process scores the poses of many robots on a message bus.

Transport-agnostic: it is given a bus object with ``publish(key, dict)``, ``subscribe_batch(key_expr,
callback([(key, dict), ...]), direct=True)``, ``declare_queryable(key_expr, handler(key, dict) ->
dict or None, may_decline=True)`` and ``declare_token(key)`` (``adapters.bus`` provides Zenoh and
in-memory ones); it never imports a transport. Per robot id it keeps its own state; the wire contract is docs/wire-contract.md.

Per robot, in one of three modes (the per-robot state and its steps: :mod:`gwr.live`; the controls
that switch them: :mod:`gwr.control`):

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
(no rep is tracked) and a pose of ``enroll`` is not recorded. The poses just before a control
count towards it when the first pose after it stands where they stood (every joint within
``d_t,pose``): a person asked to squat who starts at once need not stand still again.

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
hand in tests; arrival times from the injectable ``clock``. The second is counted up to the
arrival of the oldest pose still waiting to be scored: a service behind by a second is not a
person gone.

Fleet scale: the poses of every robot come through one subscription (``<prefix>/*/pose``, the
robots not served here ignored; one robot alone: its own key), a burst at a time as the transport
received them, and controls through one queryable (``<prefix>/*/control``, declining the robots
not served here). A burst is handled on the transport's thread when the worker waits for work;
otherwise it is queued and the worker takes everything pending at once (:mod:`gwr.handoff`);
controls travel through the same queue, so a ``start`` affects exactly the poses sent after it.
The service tracks each robot's poses in order and scores them all in one batched distance
computation (each frame at its phase and within the timing tolerance), keeping every robot's
order (:mod:`gwr.rounds`; the wire checks: :mod:`gwr.intake`). Without a worker
(``threaded=False``) every message is handled in the caller's thread.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gwr.control import answer
from gwr.feedback import joint_errors
from gwr.handoff import Handoff
from gwr.intake import check_robot_id, check_robot_ids
from gwr.live import Followed, RobotState
from gwr.messages import (
    DEFAULT_PREFIX,
    ControlReply,
    Event,
    PersonLost,
    Positioning,
    ServiceEvent,
    key,
)
from gwr.positioning import check_positioning
from gwr.profiles import Profiles
from gwr.rounds import PoseRounds, Scorer
from gwr.stillness import STILL_FRAMES, STILL_PX_PER_FRAME, StillnessGate
from gwr.subnode import SubnodeGWR

if TYPE_CHECKING:
    from typing import Self

logger = logging.getLogger(__name__)

LOST_AFTER_S = 1.0
POSITIONING_PERIOD_S = 0.4  # 2.5 Hz, above the contract's 2 Hz with a timer's slack


class FeedbackService(PoseRounds):
    """Scores ``<prefix>/<robot>/pose`` for each of ``robots`` and answers their control queries.

    Parameters
    ----------
    bus : object with publish / subscribe_batch / declare_queryable (may_decline) / declare_token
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
        self._handoff = Handoff(self._process_safely, name="feedback-service")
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
            self._handoff.start()
        if self.own_intake:
            # one subscription and one queryable for the whole fleet: one receiving thread, not one
            # per robot (300 threads fought over the GIL); a robot alone keeps to its own keys
            robot = next(iter(self.robots)) if len(self.robots) == 1 else "*"
            self._handles.append(self.bus.subscribe_batch(key(robot, "pose", self.prefix), self._on_poses, direct=True,
                                                          keep=lambda k: k.rsplit("/", 2)[-2] in self.robots))
            self._handles.append(self.bus.declare_queryable(key(robot, "control", self.prefix),
                                                            self._on_control, may_decline=True))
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
        """Withdraw the tokens, stop taking messages, finish what is queued, flush profiles (a
        delivery still under way is handled in its own thread: :meth:`gwr.handoff.Handoff.close`)."""
        for handle in list(self._tokens.values()) + self._handles:
            _withdraw(handle)
        self._tokens, self._handles = {}, []
        self._running = False
        self._handoff.close()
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
    def _on_poses(self, burst: list[tuple[str, Any]]) -> None:
        """The pose subscription's bursts: those of the robots served here, in arrival order."""
        robots = self.robots
        poses = [(robot, payload) for robot, payload in ((k.rsplit("/", 2)[-2], p) for k, p in burst)
                 if robot in robots]
        if poses:
            self.submit_poses(poses)

    def _on_control(self, key_expr: str, request: Any) -> dict[str, Any] | None:
        robot = key_expr.rsplit("/", 2)[-2]
        if robot not in self.robots:
            return None  # another service's robot: it answers
        return self.submit_control(robot, request)

    def submit_pose(self, robot: str, payload: Any) -> None:
        """Take one pose payload (a dict as received) for ``robot``: :meth:`submit_poses`."""
        self.submit_poses([(robot, payload)])

    def submit_poses(self, poses: list[tuple[str, Any]]) -> None:
        """Take a burst of ``(robot, payload)`` pairs (dicts as received), in arrival order: handled
        right here when the worker waits for work, else queued for its next batch
        (:meth:`gwr.handoff.Handoff.submit_poses`); a robot's order holds either way."""
        now = self.clock()
        items = [("pose", robot, payload, now) for robot, payload in poses]
        if self.threaded:
            self._handoff.submit_poses(items, now)
        else:
            self._process(items)

    def submit_control(self, robot: str, request: Any) -> dict[str, Any]:
        """Handle one control request, in order with the poses queued before it; always returns
        a reply dict."""
        if self.threaded and self._running:
            return self._handoff.ask(robot, request)
        with self._lock:
            return self._control(robot, request)

    def _drain(self) -> None:
        """Process everything queued, in the caller's thread."""
        self._handoff.drain()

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
        """Messages in order: runs of poses as one batch each, controls in between."""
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

    # ------------------------------------------------------------------ profiles
    def flush_profiles(self) -> None:
        """Save every profile with unsaved changes (session history)."""
        with self._lock:
            self.profiles.flush()

    # ------------------------------------------------------------------ control
    def _control(self, robot: str, payload: Any) -> dict[str, Any]:
        """One control request, checked and applied (:func:`gwr.control.answer`; under the lock)."""
        return answer(self.robots.get(robot), robot, payload, self.model, self.profiles)

    # ------------------------------------------------------------------ time
    def tick(self, now: float | None = None) -> None:
        """Time-driven events: ``person_lost`` and the periodic ``positioning``."""
        now = self.clock() if now is None else now
        with self._lock:
            handled = self._handoff.handled_until(now)  # a backlog is not a person gone
            for st in self.robots.values():
                if st.last_seen is not None and not st.lost and handled - st.last_seen >= LOST_AFTER_S:
                    st.lost = True
                    if st.tracker is not None and st.tracker.in_rep:
                        logger.info("%s: rep in progress dropped (person lost)", st.robot)
                    st.forget_person()
                    self._emit(st, PersonLost(seconds=round(now - st.last_seen, 3), mode=st.mode))
                if (st.mode == "idle" and st.last_pose is not None
                        and now - st.last_pose[3] < LOST_AFTER_S
                        and now - st.last_positioning >= POSITIONING_PERIOD_S):
                    kp, width, height, _ = st.last_pose
                    st.last_positioning = now
                    self._emit(st, Event(Positioning.NAME, check_positioning(kp, width, height).to_dict()))

    def _emit(self, st: RobotState, event: ServiceEvent | Event) -> None:
        """Publish one of the contract's events (:mod:`gwr.messages`; ``positioning`` as the
        :mod:`gwr.positioning` check writes it)."""
        keys = self._keys.get(st.robot)
        if keys is None:
            return  # removed meanwhile
        payload = event.to_dict()
        self.bus.publish(keys["events"], payload)
        st.stats["events_out"] += 1
        logger.debug("%s: event %s", st.robot, payload["event"])


def _withdraw(handle: Any) -> None:
    """Undeclare a subscription, queryable or token; a closing transport may already have dropped it."""
    withdraw = getattr(handle, "close", None) or getattr(handle, "undeclare", None)
    if callable(withdraw):
        try:
            withdraw()
        except Exception as exc:  # noqa: BLE001
            logger.debug("undeclaring failed: %s", exc)


__all__ = ["LOST_AFTER_S", "POSITIONING_PERIOD_S", "FeedbackService", "RobotState", "check_robot_id",
           "check_robot_ids"]
