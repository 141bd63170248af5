"""One robot's live session inside the feedback service: its mode, its person, its phase tracker.

Per pose (:meth:`RobotState.observe`), in order:

1. the keypoints are filtered (:class:`gwr.filters.OneEuroFilter`, stamps from the pose);
2. outside ``idle``, until a standing pose is taken, the stillness gate waits for the person to
   stand still (:mod:`gwr.stillness`) in a pose that looks like standing (a person who is still
   at the bottom of a squat is not standing: :data:`STANDING_PLAUSIBLE_PX`); then Algorithm 2
   lines 1-2 select what to follow (the requesting user's subnodes when enrolled, else the
   smallest first-frame ``d_pose``), the body scale and the camera roll are taken, and a
   :class:`gwr.phase.PhaseTracker` starts on the selected trajectory;
3. the tracker places the pose along the trajectory; the caller scores it there (batched over
   robots) and hands the errors back to :meth:`RobotState.finish` for the rep verdict.

The per-joint red threshold (:func:`gwr.feedback.joint_thresholds`) follows the person's
wobble, measured on their still frames outside reps (the selection window first, then every
still stretch between reps, the last ``NOISE_FRAMES`` of them). Wobble measured over less than
``NOISE_MIN_S`` of standing, or in fewer than ``NOISE_MIN_FRAMES`` frames, is no measure yet: an
estimator's wobble drifts over seconds, and the 0.2-1 s of a selection window and a short stand
read a real person's at a half to two thirds of what the next rest does, so a first rep judged on
it alone was red for noise. Until then each joint's wobble counts as the ``max_noise_px`` cap. Someone who stood where they stand now when a control came (an enrolment
followed by ``start``) keeps the wobble measured before it.
"""
from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from itertools import groupby, islice
from typing import Any

import numpy as np

from gwr.body25 import JOINTS
from gwr.depth import Bottom
from gwr.feedback import body_scale, joint_thresholds, red_joints, sequence_roll
from gwr.filters import (
    OneEuroFilter,
    pooled_noise_floor,
    smooth_sequence,
    smooth_sequences,
)
from gwr.params import GWRParams
from gwr.phase import PhaseReference, PhaseTracker, PhaseUpdate, align, refine
from gwr.positioning import confident
from gwr.refine import refine_many
from gwr.scoring import (
    ORIGIN_SEARCH_S,
    frame_errors,
    origin_search,
    starts_in_motion,
    timing_tolerance,
)
from gwr.spikes import SpikeGuard
from gwr.stillness import REFERENCE_FPS, STILL_FRAMES, StillnessGate, standing_pose
from gwr.subnode import Selection
from gwr.swaps import SwapGuard
from gwr.verdict import rep_summary

logger = logging.getLogger(__name__)

ENROLL_BUFFER_FRAMES = 3000  # 100 s at 30 fps: the longest baseline an enrolment can record
NOISE_FRAMES = 90  # still frames outside reps kept to measure the wobble
NOISE_MIN_S = 2.0  # seconds of still frames below which the wobble is not yet measured
NOISE_MIN_FRAMES = 20  # and frames: a slow camera's few frames of two seconds are no measure either
STANDING_PLAUSIBLE_PX = 30.0  # a still pose farther than this from standing (scaled) is not standing
LEAD_FRAMES = 40  # frames kept before a rep, where its trajectory's first step is looked for
ORIGIN_CANDIDATES = 10  # poses of those tried as the origin (every k-th), once per tracker


@dataclass
class Followed:
    """A trajectory prepared for tracking, shared by every robot that follows it."""

    expected: np.ndarray  # (T, 25, 2) px
    reference: PhaseReference
    in_motion: bool = field(init=False)  # its first step is already on the way down
    bottom: Bottom = field(init=False)  # its bottom continued, for a person who goes deeper

    def __post_init__(self) -> None:
        self.in_motion = starts_in_motion(self.expected, self.reference.fps)
        self.bottom = Bottom(self.expected)


@dataclass
class RobotState:
    """Everything the service knows about one robot."""

    robot: str
    mode: str = "idle"  # idle | exercise | enroll
    user: str = ""
    exercise: str = "squat"
    still: StillnessGate = field(default_factory=StillnessGate)
    filter: OneEuroFilter = field(default_factory=OneEuroFilter)
    swaps: SwapGuard = field(default_factory=SwapGuard)  # left/right labels the estimator swapped, put back
    spikes: SpikeGuard = field(default_factory=SpikeGuard)  # joints off their path for a frame, missing
    selection: Selection | None = None
    followed: Followed | None = None
    tracker: PhaseTracker | None = None
    standing: np.ndarray | None = None  # (25, 3) the person's own standing pose
    roll: float = 0.0  # camera roll measured on the standing pose, held
    scale: float = 1.0  # the person's standing height over the trajectory's
    thresholds: np.ndarray | None = None  # (25,) red threshold per joint
    noise_frames: deque = field(default_factory=lambda: deque(maxlen=NOISE_FRAMES))
    noise_runs: deque = field(default_factory=lambda: deque(maxlen=NOISE_FRAMES))  # run id of each
    noise_dt: deque = field(default_factory=lambda: deque(maxlen=NOISE_FRAMES))  # seconds each stands for
    rep: list[tuple[np.ndarray, float, float, float]] = field(default_factory=list)  # pose as received, clock, phase, stamp
    rep_frame: int = 0  # frames since the rep in progress started
    lead: deque = field(default_factory=lambda: deque(maxlen=LEAD_FRAMES))  # (pose, clock) before the rep
    recent_red: deque = field(default_factory=deque)  # raw red joints of the last frames (debounce)
    red_votes: np.ndarray = field(default_factory=lambda: np.zeros(25, np.uint8))  # recent_red's sum, per joint
    recent_raw: deque = field(default_factory=lambda: deque(maxlen=STILL_FRAMES + 2))  # (pose, stamp) received
    before_control: list[tuple[np.ndarray, float]] = field(default_factory=list)  # recent_raw at the last control
    wobble_before: list[tuple[np.ndarray, int, float]] = field(default_factory=list)  # noise frames then
    enroll_frames: deque = field(default_factory=lambda: deque(maxlen=ENROLL_BUFFER_FRAMES))
    enroll_stamps: deque = field(default_factory=lambda: deque(maxlen=ENROLL_BUFFER_FRAMES))
    enroll_until: float | None = None  # tracker clock at which the enrolment recording stops
    last_pose: tuple[np.ndarray, int, int, float] | None = None  # keypoints, width, height, arrival
    last_seen: float | None = None  # arrival of the last usable pose
    lost: bool = False
    last_positioning: float = -np.inf
    reps_before: int = 0  # reps of this start before the person was lost
    stats: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        ("poses_in", "feedback_out", "dropped", "events_out", "reps", "controls", "control_errors"), 0))
    _run: int = 0
    _noise_kept: int = 0  # still frames ever kept for the wobble (the absolute index of the next one)
    _noise_floors: dict = field(default_factory=dict)  # run -> (first frame, frames, its pooled floor)
    _wobble_measured: bool = False  # NOISE_MIN_S in NOISE_MIN_FRAMES of still frames are kept

    @property
    def reps(self) -> int:
        return self.reps_before + (self.tracker.reps if self.tracker is not None else 0)

    def reset(self, mode: str, user: str, exercise: str) -> None:
        """A control (start, enroll, stop): a new session, perhaps the same person standing there.

        The person's last poses before it are kept aside (:meth:`stood_before`): someone who stood
        still while Pepper asked for a squat and starts at once is not asked to stand still again
        (the control reaches the service a moment after they heard it)."""
        before = [] if self.lost else list(self.recent_raw)
        wobble = [] if self.lost else list(zip(self.noise_frames, self.noise_runs, self.noise_dt))
        self.forget_person()
        self.mode, self.user, self.exercise = mode, user, exercise
        self.reps_before = 0
        self.before_control, self.wobble_before = before, wobble

    def stood_before(self, keypoints: np.ndarray, same_px: float) -> None:
        """The first usable pose after a control: when every joint seen in it is within ``same_px``
        of where it stood just before the control (the median of those poses), those poses count
        towards the stillness gate, one frame short of its window, so this pose can complete it,
        and the wobble measured before the control counts as measured."""
        before, self.before_control = self.before_control, []
        wobble, self.wobble_before = self.wobble_before, []
        if not before or not self.still.frames:
            return
        standing = standing_pose(np.stack([kp for kp, _ in before]))
        seen = confident(keypoints) & confident(standing)
        if not seen.any() or np.max(np.hypot(*(keypoints[seen, :2] - standing[seen, :2]).T)) > same_px:
            return  # another pose than before (another person, or the same standing otherwise)
        for kp, stamp in before[-self.still.frames:]:
            self.still.update(kp, stamp)
        for frame, run, dt in wobble:
            self._keep_noise(frame, dt, run)
        since = list(self.recent_raw)  # this pose (received after the control)
        self.recent_raw.clear()
        self.recent_raw.extend(before + since)  # in the order received: an enrolment starts with them

    def forget_person(self) -> None:
        """The person is gone (or a new start): select again on their next still frames."""
        if self.tracker is not None:
            self.reps_before += self.tracker.reps
        self.selection = self.followed = self.tracker = self.standing = self.thresholds = None
        self.rep, self.rep_frame = [], 0
        self.lead.clear()
        self.enroll_frames.clear()
        self.enroll_stamps.clear()
        self.enroll_until = None
        self.noise_frames.clear()
        self.noise_runs.clear()
        self.noise_dt.clear()
        self._noise_floors.clear()
        self._wobble_measured = False
        self.still.reset()
        self.filter.reset()
        self.swaps = SwapGuard()
        self.spikes = SpikeGuard()
        self.recent_red.clear()
        self.red_votes[:] = 0
        self.recent_raw.clear()
        self.before_control, self.wobble_before = [], []

    # ------------------------------------------------------------------ per pose
    def begin(self, chosen: Selection, followed: Followed, window: np.ndarray, params: GWRParams,
              frame_s: float = 1.0 / 30.0) -> None:
        """Start following ``chosen`` from the still ``window`` (k, 25, 3) of filtered frames,
        ``frame_s`` seconds apart."""
        standing = standing_pose(window)
        self.selection, self.followed, self.standing = chosen, followed, standing
        self.scale = body_scale(standing, followed.expected[0], params)
        self.roll = sequence_roll(standing, followed.expected[0], params)
        self.tracker = PhaseTracker(followed.reference, standing, self.scale)
        self._run += 1
        for frame in window:
            self._keep_noise(frame, frame_s)
        self.update_thresholds(params)

    def _keep_noise(self, frame: np.ndarray, dt: float, run: int | None = None) -> None:
        self.noise_frames.append(frame)
        self.noise_runs.append(self._run if run is None else run)
        self.noise_dt.append(dt)
        self._noise_kept += 1

    def update_thresholds(self, params: GWRParams) -> None:
        """The per-joint red thresholds from the wobble of the still frames kept.

        One run at a time, each measured from its own median; a run whose frames are the ones it
        had last time (the same first frame and count: frames only leave from the oldest end)
        keeps the floor measured then."""
        noise = np.full(25, np.nan)
        if self.noise_runs:
            floors, pooled = {}, []
            at = 0  # runs are kept in order, each a stretch of the frames
            first = self._noise_kept - len(self.noise_runs)
            for run, stretch in groupby(self.noise_runs):
                n = sum(1 for _ in stretch)
                key = (first + at, n)
                known = self._noise_floors.get(run)
                floor = known[1] if known is not None and known[0] == key else pooled_noise_floor(
                    np.array(list(islice(self.noise_frames, at, at + n))), np.ones(n, bool))
                floors[run] = (key, floor)
                pooled.append(floor)
                at += n
            self._noise_floors = floors
            with np.errstate(invalid="ignore"):
                noise = np.sqrt(np.nanmean(np.stack(pooled) ** 2, axis=0))
        self._wobble_measured = self._wobble_kept()
        if not self._wobble_measured:
            noise = np.full(25, params.max_noise_px)
        self.thresholds = joint_thresholds(params, noise)

    def _wobble_kept(self) -> bool:
        """Enough still frames kept to measure the wobble (every one kept counts, at any rate)."""
        n = len(self.noise_dt)
        return n >= NOISE_MIN_FRAMES and (n == self.noise_dt.maxlen or sum(self.noise_dt) >= NOISE_MIN_S)

    def tracked(self, update: PhaseUpdate, filtered: np.ndarray, still: bool, params: GWRParams) -> PhaseUpdate:
        """Take the tracker's verdict on one filtered pose; keep the pose for the wobble when still
        outside a rep (a new run after each rep); a rep that starts takes the thresholds measured so far."""
        if update.started:
            self.update_thresholds(params)
            self._run += 1
        elif update.measures_wobble and still:
            self._keep_noise(filtered, update.dt)
            if not self._wobble_measured and self._wobble_kept():
                self.update_thresholds(params)  # a measure at last: the overlay need not wait for a rep
        return update

    def rep_so_far(self, raw: np.ndarray, stamp: float, update: PhaseUpdate) -> None:
        """Keep a frame of the rep in progress (or the frame that completes it), as received; in pose
        order."""
        if update.started:
            self.rep, self.rep_frame = [], 0
        if update.in_rep or update.finished:
            self.rep.append((raw, update.clock, update.phase, stamp))
            self.rep_frame += 1
        else:
            self.lead.append((raw, update.clock))

    def rep_verdict(self, params: GWRParams, tempo: float, thresholds: np.ndarray | None,
                    smoothed: np.ndarray | None = None, phases: np.ndarray | None = None,
                    depth: float = 1.0) -> dict[str, Any]:
        """The finished rep's verdict (:func:`gwr.verdict.rep_summary`), its frames placed again.

        Live, each frame's phase is the forward filter's, which lags the person by a frame or two
        where they start to move, and its keypoints the causal 1-euro filter's, which lag a moving
        wrist by some 30 ms (5 px at the speed of the arm raise) behind the subnodes, learnt from a
        zero-phase smoothed baseline. The rep, once done, is seen whole as a recording is: its
        poses smoothed forwards and backwards, its frames aligned by the Viterbi path within a
        few steps of the live phases (:func:`gwr.phase.refine`) and scored there, so what Pepper
        says about a rep depends on neither lag. ``thresholds``: the red thresholds in force when
        its last frame was tracked (a batch tracks a robot's later frames, and may start its next
        rep, before this verdict). ``smoothed``, ``phases``: the rep's frames smoothed and placed
        already (:func:`rep_verdicts`). A rep turned back short of the bottom (``depth`` < 1) is
        judged where its frames would be had the person gone all the way
        (:meth:`gwr.phase.PhaseReference.deepened`), as offline.
        """
        clock = self.rep_clock()
        followed = self.followed
        if smoothed is None:
            tempo = self.rep_tempo(params, tempo)
            smoothed = smooth_sequence(self.rep_frames(), clock)
        frames = smoothed
        if depth < 1.0:
            phases = followed.reference.deepened(frames, self.standing, self.scale)
        elif phases is None:
            phases = refine(followed.reference, frames, self.standing, clock, self.scale, self.rep_phases())
        errors = frame_errors(frames, followed.expected, phases, params, self.roll, self.scale,
                              tolerance=timing_tolerance(clock, params, followed.reference.fps))
        red = red_joints(errors, params, thresholds)
        if logger.isEnabledFor(logging.DEBUG):  # why a rep was red: its errors against the thresholds
            limit = joint_thresholds(params, None) if thresholds is None else thresholds
            share = red.mean(axis=0)
            logger.debug("%s: rep of %d frames, red thresholds %.1f-%.1f px (%d still frames); red in over "
                         "a fifth of its frames (share, mean error, threshold): %s", self.robot, len(frames),
                         limit.min(), limit.max(), len(self.noise_frames),
                         {JOINTS[j]: (round(float(share[j]), 2), round(float(np.nanmean(errors[:, j])), 1),
                                      round(float(limit[j]), 1)) for j in np.flatnonzero(share > 0.2)})
        stamps = [s for _, _, _, s in self.rep]
        return {"frames": len(frames), "duration_s": round(stamps[-1] - stamps[0], 4),
                **rep_summary(errors, red, params, tempo, depth=depth)}

    def rep_tempo(self, params: GWRParams, tempo: float) -> float:
        """The finished rep's tempo: the tracker's, but for the first rep along a trajectory whose
        first step is in motion the one from the origin found for it (:meth:`_first_rep_origin`,
        which moves the person's origin: before the rep's frames are placed again)."""
        if self.followed.in_motion and self.tracker is not None and self.tracker.reps == 1:
            return self._first_rep_origin(params, tempo)
        return tempo

    def _first_rep_origin(self, params: GWRParams, tempo: float) -> float:
        """The first rep's tempo, and the origin the tracker measures the person from afterwards,
        for a trajectory whose first step is already in motion (:func:`gwr.scoring.rep_origin`,
        live): the pose before the rep, up to ``ORIGIN_SEARCH_S``, whose alignment of the rep
        costs least. From the still standing pose the person reads ahead going down and behind
        coming up, 5-10 % slow: a rep 1.6x the expert's read 1.47. Once per tracker, after the
        rep's last frame: an alignment of a second and a rep, and the candidates near it (0.13-0.16 s
        on this machine)."""
        start = self.rep[0][1]
        lead = [(f, c) for f, c in self.lead if start - ORIGIN_SEARCH_S - STILL_FRAMES / REFERENCE_FPS <= c < start]
        if not lead:
            return tempo
        clock = np.array([c for _, c in lead] + [c for _, c, _, _ in self.rep])
        frames = smooth_sequence(np.stack([f for f, _ in lead] + [f for f, _, _, _ in self.rep]), clock)
        ahead = len(lead)
        rows, ref = slice(ahead, len(frames)), self.followed.reference
        first = align(ref, frames, self.standing, clock, self.scale)
        if len(first.reps) != 1:
            return tempo
        seen = int((self.standing[:, 2] > 0).sum())
        near = np.flatnonzero((clock[:ahead] >= start - ORIGIN_SEARCH_S) & ((frames[:ahead, :, 2] > 0).sum(axis=1) >= seen))
        candidates = near[::max(1, -(-len(near) // ORIGIN_CANDIDATES))]
        best, scale, trial = origin_search(ref, frames, clock, rows, candidates, self.scale, first.phase,
                                           float(np.mean(first.cost[rows])), params)
        if trial is None:
            return first.reps[0].tempo
        logger.info("%s: the trajectory starts in motion: the person is measured from their pose %.2f s before "
                    "the rep (scale %.3f); first rep tempo %.3f (%.3f from standing)", self.robot,
                    start - clock[best], scale, trial.reps[0].tempo, tempo)
        self.standing, self.scale = frames[best], scale
        self.tracker.reanchor(frames[best], scale)
        return trial.reps[0].tempo

    def rep_frames(self) -> np.ndarray:
        """The frames of the rep in progress as received (k, 25, 3)."""
        return np.stack([f for f, _, _, _ in self.rep])

    def rep_phases(self) -> np.ndarray:
        """The live tracker's phase (k,) of each frame of the rep in progress."""
        return np.array([p for _, _, p, _ in self.rep])

    def rep_clock(self) -> np.ndarray:
        """The tracker's clock (k,) at each frame of the rep in progress."""
        return np.array([c for _, c, _, _ in self.rep])

    def describe(self) -> dict[str, Any]:
        return {"mode": self.mode, "user": self.user, "exercise": self.exercise, "reps": self.reps}


def rep_verdicts(states: list[RobotState], params: GWRParams, tempos: list[float],
                 thresholds: list[np.ndarray | None], depths: list[float] | None = None) -> list[dict[str, Any]]:
    """:meth:`RobotState.rep_verdict` of robots whose reps end in one round (distinct robots), their
    frames smoothed and placed again together (:func:`gwr.filters.smooth_sequences`,
    :func:`gwr.refine.refine_many`: each the numbers it gets alone)."""
    tempos = [st.rep_tempo(params, tempo) for st, tempo in zip(states, tempos)]  # may move an origin first
    clocks = [st.rep_clock() for st in states]
    smoothed = smooth_sequences([st.rep_frames() for st in states], clocks)
    phases = refine_many([st.followed.reference for st in states], smoothed, [st.standing for st in states], clocks,
                         [st.scale for st in states], [st.rep_phases() for st in states])
    return [st.rep_verdict(params, tempo, thr, frames, at, depth)
            for st, tempo, thr, frames, at, depth in zip(states, tempos, thresholds, smoothed, phases,
                                                         depths or [1.0] * len(states))]
