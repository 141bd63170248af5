"""Scoring a whole recorded performance rep by rep (``coach feedback``, the experiments).

The offline counterpart of the live service, with the same parts: the recording is smoothed
(:func:`gwr.filters.smooth_sequence`), the person's standing pose taken from their first still
frames (:func:`gwr.stillness.find_standing`) and where they stand in the frame taken off beyond
half the shift tolerance (:func:`placed`: a recording has no positioning check), the trajectory
to follow selected on it (Algorithm 2 lines 1-2), each frame placed along it by the phase tracker
(:func:`gwr.phase.align`) from the person's pose at the trajectory's first step (:func:`rep_origin`:
a trajectory cut a little into the way down does not start where the person stands), and every
frame compared with the trajectory at its own phase, within ``timing_tolerance_steps``, after
scaling the person's body height to the trajectory's (:func:`frame_errors`). Reps are judged one
by one (:mod:`gwr.verdict`); frames before the first rep and after the last are compared but
never count as errors. The attempt is followed along the mirror image of the trajectory too (a
person turned the other way, a mirrored video), and judged by it when it fits clearly better.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from gwr.body25 import JOINTS
from gwr.depth import Bottom, least_errors
from gwr.feedback import (
    body_scale,
    body_scales,
    feet_translation,
    joint_errors,
    joint_thresholds,
    mean_error,
    recording_scale,
    red_joints,
    rescale,
    sequence_roll,
)
from gwr.filters import frame_times, noise_floor, pooled_noise_floor, smooth_sequence
from gwr.params import GWRParams
from gwr.phase import Alignment, PhaseReference, align, interpolate
from gwr.poses import drop_unreliable
from gwr.positioning import usable_mask
from gwr.spikes import despike_sequence
from gwr.stillness import STILL_FRAMES, still_mask, still_windows, window_speeds
from gwr.swaps import unswap_sequence
from gwr.verdict import FLAG_FRACTION, flagged_joints, rep_summary

if TYPE_CHECKING:
    from gwr.subnode import Selection, SubnodeGWR

logger = logging.getLogger(__name__)
Scorer = Callable[..., np.ndarray]


def candidate_phases(phase: np.ndarray, tolerance: float | np.ndarray) -> np.ndarray:
    """The phases (3, n) each frame is compared at: its own and ``tolerance`` steps either side
    (one number, or one per frame)."""
    phase = np.asarray(phase, dtype=np.float64)
    tol = np.asarray(tolerance, dtype=np.float64)
    if not np.count_nonzero(tol > 0):
        return phase[None]
    out = np.empty((3,) + phase.shape)
    np.subtract(phase, tol, out=out[0])
    out[1] = phase
    np.add(phase, tol, out=out[2])
    return out


def timing_tolerance(times: np.ndarray, params: GWRParams, fps: float) -> np.ndarray:
    """Per frame (n,), in trajectory steps: ``timing_tolerance_steps``, or half the time to the
    nearer neighbouring frame when that is longer. A camera delivering 8 frames a second places a
    frame along the trajectory to within half its 125 ms, some 2 steps of a 30 fps trajectory,
    where a wrist rising moves 4-5 px a step."""
    t = np.asarray(times, dtype=np.float64)
    if len(t) < 2:
        return np.full(len(t), params.timing_tolerance_steps)
    gaps = np.diff(t)
    gaps = np.where((gaps > 0) & (gaps <= 1.0), gaps, 1.0 / fps)
    nearer = np.minimum(np.concatenate((gaps[:1], gaps)), np.concatenate((gaps, gaps[-1:])))
    return np.maximum(params.timing_tolerance_steps, 0.5 * nearer * fps)


def frame_errors(observed: np.ndarray, expected: np.ndarray, phase: np.ndarray, params: GWRParams,
                 roll: float, scale: float, scorer: Scorer = joint_errors,
                 tolerance: float | np.ndarray | None = None) -> np.ndarray:
    """Per-joint ``d_pose`` (n, 25) of frames (n, 25, 3) against trajectory ``expected`` (T, 25, 2)
    at their ``phase`` (n,): the least over the timing ``tolerance`` (steps, per frame; default
    ``timing_tolerance_steps``), in the trajectory's pixels. Frames deeper than the trajectory's
    bottom are compared with it continued as deep (:class:`gwr.depth.Bottom`)."""
    phases = candidate_phases(phase, params.timing_tolerance_steps if tolerance is None else tolerance)
    obs = rescale(observed, scale)
    return least_errors(scorer, obs, interpolate(expected, phases), Bottom(expected), params, roll)


@dataclass
class RepScore:
    """One rep of a scored performance."""

    index: int
    start_frame: int
    end_frame: int
    tempo: float
    too_fast: bool
    flagged: list[str]
    summary: dict[str, Any] = field(repr=False, default_factory=dict)


@dataclass
class JointSummary:
    mean_error_px: float | None
    red_fraction: float
    flagged: bool


@dataclass
class SequenceScore:
    """The verdict on a whole performance, frame by frame, joint by joint and rep by rep.

    ``joints`` summarise the frames inside reps; a joint is ``flagged`` when any rep flags it.
    """

    errors: np.ndarray  # (n_frames, 25) px, NaN where missing
    red: np.ndarray  # (n_frames, 25) bool
    phase: np.ndarray  # (n_frames,) fractional trajectory step each frame was compared at
    expected: np.ndarray  # (n_frames, 25, 2) px, the trajectory at that phase
    in_rep: np.ndarray  # (n_frames,) bool
    reps: list[RepScore]
    selected_user: str | None
    first_frame_d_pose_px: float
    scale: float = 1.0
    thresholds: np.ndarray = field(default_factory=lambda: np.zeros(0))
    standing_frame: int = 0
    flag_fraction: float = FLAG_FRACTION
    mirrored: bool = False  # the trajectory's mirror image was followed (a person turned the other way)
    joints: dict[str, JointSummary] = field(default_factory=dict)

    def __post_init__(self) -> None:
        inside = self.errors[self.in_rep]
        valid = ~np.isnan(inside)
        red_frac = self.red[self.in_rep].sum(axis=0) / max(int(self.in_rep.sum()), 1)
        flagged = set(self.flagged)
        for j, name in enumerate(JOINTS):
            mean = float(np.nanmean(inside[:, j])) if valid[:, j].any() else None
            self.joints[name] = JointSummary(mean, float(red_frac[j]), name in flagged)

    @property
    def flagged(self) -> list[str]:
        names = {n for r in self.reps for n in r.flagged}
        return [n for n in JOINTS if n in names]

    @property
    def too_fast(self) -> bool:
        return any(r.too_fast for r in self.reps)


def check_performance(X: Any, name: str = "attempt", min_confidence: float = 0.0) -> np.ndarray:
    """A recording as (n_frames, 25, 3) float, or ValueError naming what is wrong; joints reported
    below ``min_confidence`` taken as missing (:func:`gwr.poses.drop_unreliable`)."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 3 or X.shape[1:] not in ((25, 2), (25, 3)):
        raise ValueError(f"{name} must have shape (n_frames, 25, 2 or 3), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} contains NaN or infinite values")
    if X.shape[-1] == 2:
        X = np.concatenate((X, np.ones(X.shape[:2] + (1,))), axis=-1)
    return drop_unreliable(X, min_confidence) if min_confidence > 0 else X


@dataclass
class Prepared:
    """A recording made ready for tracking: smoothed, timed, its standing pose found."""

    keypoints: np.ndarray  # (n, 25, 3) smoothed
    times: np.ndarray  # (n,) seconds from the first frame
    usable: np.ndarray  # (n,) a person in view
    standing_frame: int
    window: np.ndarray  # (k, 25, 3) the still frames the standing pose is the median of
    standing: np.ndarray  # (25, 3)


STANDING_SLACK_PX = 2.0  # a still window this close to the best one counts as standing too (the earliest wins)


def prepare(X: Any, stamps: np.ndarray | None = None, fps: float = 30.0, name: str = "attempt", *,
            standing_like: np.ndarray | None = None, params: GWRParams | None = None) -> Prepared:
    """Smooth, time and find the standing pose of a recording (module docstring).

    The standing pose is the median of the first still frames; with ``standing_like`` (25, 2), the
    trajectory's first step, of the earliest still window that looks like it about as much as the
    best one does, since a recording that starts mid-rep is first still at the bottom of the squat.
    """
    X = check_performance(X, name, (params or GWRParams()).min_confidence)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"{name}: frame rate {fps!r} must be a number > 0")
    t = frame_times(stamps, len(X), fps)
    X, swapped = unswap_sequence(X, t)
    if swapped:
        logger.info("%s: left and right put back where the pose estimator swapped them, in %d frames", name, swapped)
    ok = usable_mask(X)  # the person is there with their spiked joints (as live, gwr.rounds)
    X, spiked = despike_sequence(X, t)
    if spiked:
        logger.info("%s: %d joint(s) off their path for a frame taken as missing", name, spiked)
    if not ok.any():
        raise ValueError(f"{name}: no frame with a person in it")
    Xf = smooth_sequence(X, t)
    windows = still_windows(Xf, t, ok)
    if standing_like is not None:
        # the frame most like standing, in case no still window is (a recording cut mid-rep, still
        # only at the bottom of the squat)
        d_frames = unlike_standing(Xf, standing_like, params or GWRParams())
        d_frames[~ok] = np.inf
        best = int(np.argmin(d_frames))
        if windows:
            d = unlike_standing(np.stack([w for _, w in windows]), standing_like, params or GWRParams())
            near = np.flatnonzero(d <= min(d.min(), d_frames[best]) + STANDING_SLACK_PX)
            if near.size:
                end, standing = windows[int(near[0])]
                return Prepared(Xf, t, ok, end, Xf[max(0, end - STILL_FRAMES):end + 1], standing)
        logger.info("%s: no still standing frames; frame %d, the most like standing, taken instead", name, best)
        return Prepared(Xf, t, ok, best, Xf[best:best + 1], Xf[best])
    if not windows:  # never still: the first frame with a person
        first = int(np.flatnonzero(ok)[0])
        logger.info("%s: the person never stands still; frame %d taken as their standing pose", name, first)
        return Prepared(Xf, t, ok, first, Xf[first:first + 1], Xf[first])
    end, standing = windows[0]
    return Prepared(Xf, t, ok, end, Xf[max(0, end - STILL_FRAMES):end + 1], standing)


def unlike_standing(poses: np.ndarray, standing_like: np.ndarray, params: GWRParams) -> np.ndarray:
    """Mean joint error (n,) of poses (n, 25, 3) from a standing pose, each scaled to its height and
    wherever it stands in the frame (a shift beyond ``max_shift_px`` taken off first: this asks
    whether the person stands, not where)."""
    like = np.broadcast_to(np.asarray(standing_like, dtype=np.float64)[:, :2], poses.shape[:-1] + (2,))
    scaled = rescale(poses, body_scales(poses, standing_like, params))
    shift = feet_translation(scaled[..., :2], scaled[..., 2] > 0, like)
    far = np.hypot(shift[:, 0], shift[:, 1]) > params.max_shift_px
    if np.count_nonzero(far):
        scaled = scaled.copy()
        scaled[far, :, :2] -= shift[far, None]
    return np.nan_to_num(mean_error(joint_errors(scaled, like, params)), nan=np.inf)


ORIGIN_SEARCH_S = 1.0  # how long before the first rep the trajectory's first step is looked for
ORIGIN_WINDOW_STEPS = 8.0  # how far (trajectory steps) a candidate origin's path is searched from the standing one's
IN_MOTION_SHARE = 0.1  # of its fastest speed: a trajectory already this fast at its first step was cut in motion


def starts_in_motion(expected: np.ndarray, fps: float) -> bool:
    """Whether a trajectory (T, 25, 2) is already moving at its first step: its first
    ``STILL_FRAMES`` + 1 steps move at more than ``IN_MOTION_SHARE`` of its fastest window's speed
    (:func:`gwr.stillness.window_speeds`). One that starts from rest holds its first pose."""
    poses = np.concatenate((expected, np.ones(expected.shape[:2] + (1,))), axis=-1)
    speeds = window_speeds(poses, np.arange(len(poses)) / fps)
    return bool(speeds.size) and bool(speeds[0] > IN_MOTION_SHARE * speeds.max())


def origin_search(reference: PhaseReference, keypoints: np.ndarray, times: np.ndarray, rows: slice,
                  candidates: np.ndarray, scale: float, around: np.ndarray, least: float,
                  params: GWRParams) -> tuple[int | None, float, Alignment | None]:
    """Among the frames ``candidates`` of a stretch (n, 25, 3) stamped ``times``, the one whose
    pose as the origin aligns the rep at ``rows`` at a cost below ``least`` and least of all,
    finding that one rep: its index, its body scale and that alignment (None, ``scale``, None when
    none does). Offline (:func:`rep_origin`) and live (a robot's first rep, :mod:`gwr.live`).

    ``around`` (n,) are the stretch's phases aligned from the person's standing pose: another
    origin moves the path a few steps at most, so the candidates are ranked by their path within
    :data:`ORIGIN_WINDOW_STEPS` of them (a tenth of the states), and the best ones aligned whole
    until one keeps the rep whole and below ``least``: a fleet's worker pays this once per robot."""
    ranked = []
    for f in candidates:
        pose = keypoints[f]
        s = body_scale(pose, reference.expected[0], params)
        near = align(reference, keypoints, pose, times, s, around=around, window_steps=ORIGIN_WINDOW_STEPS)
        cost = float(np.mean(near.cost[rows]))
        if len(near.reps) == 1 and cost < least:
            ranked.append((cost, int(f), s))
    for _, f, s in sorted(ranked):
        trial = align(reference, keypoints, keypoints[f], times, s)
        if len(trial.reps) == 1 and float(np.mean(trial.cost[rows])) < least:
            return f, s, trial
    return None, scale, None


def rep_origin(rec: Prepared, reference: PhaseReference, scale: float,
               params: GWRParams) -> tuple[np.ndarray, float]:
    """The person's pose at the trajectory's first step and their body scale from it.

    A trajectory rarely starts exactly standing: cut from a demonstration where the expert left
    ``return_fraction`` of their excursion, or at a hand-marked rep start, its first step is
    already a few per cent into the way down. Measured from their own still standing pose, a
    person is then ahead of it on the way down and behind it on the way up, and their tempo reads
    5-10 % slow (the first step is no standing pose to scale their height against either). The
    origin taken is the frame, among those up to ``ORIGIN_SEARCH_S`` before the first rep, whose
    alignment of that rep costs least (:func:`origin_search`), the standing pose when none does
    better than it.
    """
    if not starts_in_motion(reference.expected, reference.fps):
        return rec.standing, scale
    first = align(reference, rec.keypoints, rec.standing, rec.times, scale)
    if not first.reps:
        return rec.standing, scale
    span = first.reps[0]
    arrived = np.flatnonzero(still_mask(rec.keypoints, rec.times) & rec.usable)
    lo = min(int(arrived[0]) if arrived.size else 0, rec.standing_frame)
    begin = max(lo, int(np.searchsorted(rec.times, rec.times[span.start_frame] - ORIGIN_SEARCH_S)))
    snippet = slice(max(lo, begin - STILL_FRAMES), span.end_frame + 1)
    rows = slice(span.start_frame - snippet.start, span.end_frame + 1 - snippet.start)
    candidates = np.flatnonzero(rec.usable[begin:span.start_frame + 1]) + begin - snippet.start
    kp = rec.keypoints[snippet]
    best, best_scale, _ = origin_search(reference, kp, rec.times[snippet], rows, candidates, scale,
                                        first.phase[snippet],
                                        float(np.mean(first.cost[span.start_frame:span.end_frame + 1])), params)
    return (rec.standing, scale) if best is None else (kp[best], best_scale)


AWAY_FROM_REP_S = 0.3


def _noise(rec: Prepared, alignment: Alignment) -> np.ndarray:
    """The estimator's wobble per joint (25,): over the person's still frames outside reps."""
    near = np.zeros(len(rec.times), bool)
    for span in alignment.reps:
        near |= (rec.times >= rec.times[span.start_frame] - AWAY_FROM_REP_S) & (
            rec.times <= rec.times[span.end_frame] + AWAY_FROM_REP_S)
    mask = still_mask(rec.keypoints, rec.times) & rec.usable & ~near
    mask[: max(rec.standing_frame - STILL_FRAMES, 0)] = False  # walking into place
    noise = pooled_noise_floor(rec.keypoints, mask)
    return np.where(np.isnan(noise), noise_floor(rec.window), noise)


def placed(rec: Prepared, standing_like: np.ndarray, params: GWRParams) -> Prepared:
    """A recording has no positioning check: where the person stands in the frame is not an error.
    Their standing pose's offset from ``standing_like`` (25, 2|3), at the feet, beyond half the
    shift tolerance (``max_shift_px``) is taken off every frame; within it each frame's alignment
    absorbs it, as for a person the robot has placed."""
    seen = rec.standing[:, 2] > 0
    offset = feet_translation(rec.standing[None, :, :2], seen[None],
                              np.asarray(standing_like, dtype=np.float64)[None, :, :2])[0]
    norm, keep = float(np.hypot(*offset)), 0.5 * params.max_shift_px
    if not norm > keep:
        return rec
    shift = offset * (1.0 - keep / norm)

    def move(poses: np.ndarray) -> np.ndarray:
        out = poses.copy()
        out[..., :2] -= np.where(poses[..., 2:] > 0, shift, 0.0)
        return out

    logger.info("the person stands %.0f px from the reference's place: taken as where they stand", norm)
    return Prepared(move(rec.keypoints), rec.times, rec.usable, rec.standing_frame, move(rec.window),
                    move(rec.standing))


def sized(X: np.ndarray, standing_like: np.ndarray, params: GWRParams, name: str = "attempt") -> tuple[np.ndarray, float]:
    """A recording (n, 25, 3) brought to the reference's size where its person is far larger or
    smaller (another camera, another resolution: :func:`gwr.feedback.recording_scale`); and the
    factor taken off (1.0: unchanged)."""
    factor = recording_scale(X, standing_like, params)
    if factor == 1.0:
        return X, 1.0
    logger.info("%s: the person is %.2fx the reference's size (another camera or resolution): scaled to it",
                name, factor)
    return rescale(X, factor), factor


MIRROR_SHARE = 0.6
MIRROR_GAIN_PX = 1.0
"""The mirror image of the trajectory is followed when the attempt's mean ``d_pose`` along it (frames
in either's reps) is below ``MIRROR_SHARE`` of its mean along the trajectory and at least
``MIRROR_GAIN_PX`` (a fifth of ``d_t,pose``) less. Measured on the real clips, a mirrored rep
fits the mirror image at 0.01-0.51 of the trajectory's error and 1.2-49 px nearer; on the in-memory
evaluation (2,401 attempts, the avatars symmetric and facing the camera) none is both (the lowest
share 0.60, the largest gain 0.93 px among those below 0.75). It must also find as many reps: a
shallow rep is judged against the trajectory's bottom (:meth:`gwr.phase.PhaseReference.deepened`),
its errors large by design, where the mirror image, finding no rep, has only the path's own."""


def score_performance(model: SubnodeGWR, X: Any, exercise: str = "squat", user: str | None = None, *,
                      stamps: np.ndarray | None = None, fps: float = 30.0,
                      flag_fraction: float = FLAG_FRACTION, mirror: bool = True) -> SequenceScore:
    """Score a recorded attempt (n_frames, 25, 3) rep by rep (module docstring).

    With ``mirror`` the attempt is also followed along the mirror image of the trajectories
    (:meth:`SubnodeGWR.select` with ``mirrored``: a person turned the other way from the expert, a
    mirrored video), and that verdict is kept when it fits clearly better (``MIRROR_SHARE``,
    ``MIRROR_GAIN_PX``). The standing pose cannot tell the two apart when the person faces the
    camera (a symmetric pose is its own mirror image: UI-PRMD subject 1's mirrored rep 2 is 0.3 px
    nearer its mirror on the first frame, the avatars up to 0.7 px nearer the mirror of theirs);
    the reps can.
    """
    params = model.params_
    # sized, standing and placed against the trajectory the attempt most likely follows: the
    # user's own subnodes when a user is named (at the size and place of their baseline)
    own = user is not None and user in model.subnodes_.get(exercise, {})
    first = (model.user_poses(user, exercise) if own else model.reference_poses(exercise))[0]
    X, size = sized(check_performance(X, "attempt", params.min_confidence), first, params)
    rec = placed(prepare(X, stamps, fps, standing_like=first, params=params), first, params)
    score = _follow(model, rec, model.select(rec.window, exercise, user), exercise, size, flag_fraction)
    if not mirror:
        return score
    other = _follow(model, rec, model.select(rec.window, exercise, user, mirrored=True), exercise, size, flag_fraction)
    frames = score.in_rep | other.in_rep
    if not frames.any():
        frames = rec.usable
    ours, theirs = (float(np.nanmean(s.errors[frames])) if np.isfinite(s.errors[frames]).any() else np.inf
                    for s in (score, other))
    if theirs < MIRROR_SHARE * ours and theirs < ours - MIRROR_GAIN_PX and len(other.reps) >= len(score.reps):
        logger.info("attempt: followed the trajectory's mirror image (mean d_pose %.1f px against %.1f px)",
                    theirs, ours)
        return other
    return score


def _follow(model: SubnodeGWR, rec: Prepared, chosen: Selection, exercise: str, size: float,
            flag_fraction: float) -> SequenceScore:
    """The verdict on a prepared attempt following the ``chosen`` trajectory (module docstring)."""
    params = model.params_
    expected = chosen.expected
    rec = placed(rec, expected[0], params)
    ref = PhaseReference(expected, fps=model.exercise_fps(exercise))
    origin, scale = rep_origin(rec, ref, body_scale(rec.standing, expected[0], params), params)
    alignment = align(ref, rec.keypoints, origin, rec.times, scale)
    roll = sequence_roll(rec.standing, expected[0], params)
    errors = frame_errors(rec.keypoints, expected, alignment.phase, params, roll, scale,
                          tolerance=timing_tolerance(rec.times, params, ref.fps))
    thresholds = joint_thresholds(params, _noise(rec, alignment))
    red = red_joints(errors, params, thresholds) & rec.usable[:, None]
    reps = []
    for span in alignment.reps:
        sl = slice(span.start_frame, span.end_frame + 1)
        summary = rep_summary(errors[sl], red[sl], params, span.tempo, flag_fraction, span.depth)
        reps.append(RepScore(span.index, span.start_frame, span.end_frame, span.tempo, summary["too_fast"],
                             summary["flagged"], summary))
    if not reps:
        logger.info("attempt: no complete rep found; nothing is scored as an error")
    return SequenceScore(errors=errors, red=red, phase=alignment.phase, expected=interpolate(expected, alignment.phase),
                         in_rep=alignment.in_rep, reps=reps, selected_user=chosen.user,
                         first_frame_d_pose_px=chosen.d_pose_px, scale=size * scale, thresholds=thresholds,
                         standing_frame=rec.standing_frame, flag_fraction=flag_fraction, mirrored=chosen.mirrored)


__all__ = ["MIRROR_GAIN_PX", "MIRROR_SHARE", "JointSummary", "Prepared", "RepScore", "SequenceScore",
           "candidate_phases", "check_performance", "flagged_joints", "frame_errors", "origin_search", "placed",
           "prepare", "rep_origin", "score_performance", "sized",
           "starts_in_motion", "unlike_standing"]
