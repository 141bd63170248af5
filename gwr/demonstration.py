"""The expert's demonstration: its reps found, compared, and the rep the exercise is learnt from.

A physiotherapist records an exercise a few times over (``coach record``). Before it becomes the
reference the coach judges everyone against, three things are checked here:

- **reps**. With no reference yet, the first demonstration defines the exercise, so reps are
  found from the person's own standing pose (:func:`find_standing`): the *excursion* of every
  frame is the mean over body parts of how far each part's joints moved from standing, each in
  its parent's frame (:func:`gwr.phase.part_displacement`, the phase tracker's measure, so a step
  sideways or a camera that pans does not count). A rep is a complete excursion: it leaves
  standing (``standing_share`` of the deepest rep's excursion), goes at least ``min_depth_share``
  as far as the deepest, and comes back to standing while the person is in view. An excursion
  that the recording cuts off, or that ends with the person walking out of view, is no rep. Its
  frames run, as the tracker's do, from leaving to regaining ``return_fraction`` of its own
  excursion, measured from the standing level just before and just after it (a person rarely
  settles exactly where they stood before). When the exercise already has a trajectory, the
  demonstration is aligned to it instead (:func:`gwr.phase.align`) and its reps are the tracker's.
- **agreement**. Every two reps are matched step by step by dynamic time warping of their part
  displacements (:func:`dtw_path`: both reps whole, start to start, end to end, so the way down of
  one meets the way down of the other; the phase tracker, built to follow a person live from an
  unknown start, was measured to mistake the way down of one real rep for the way up of the
  other). The *spread* of a joint between two reps is the distance (the coach's own joint-wise
  ``d_pose``, shift and roll undone) that it exceeds in ``FLAG_FRACTION`` of the reference rep's
  steps, the share of a rep at which the coach flags a joint. ``consistency_px`` is the largest
  spread of any joint of any rep from the reference rep; above ``warn_px`` (2 ``d_t,pose``) the
  reps disagree enough for the coach to flag one against the other. When a whole body part
  (:data:`gwr.body25.GROUPS`) differs, the mean spread of its joints above ``max_px``
  (4 ``d_t,pose``), the reps are not one exercise (a bent head, a tilted trunk, knees not bent);
  a single joint that far off is the pose estimator's doing as often as the person's (MediaPipe
  on a camera delivering 7-13 frames a second places one wrist 15-20 px apart in identical reps).
- **the rep kept**: the *medoid*, the rep whose spreads to the others are least (without a
  reference), or the tracker's best-fitting rep (with one); or the *consensus*, every rep's
  poses at the medoid's steps averaged. Which to learn is chosen by measurement
  (``bench/bench_record.py``: each rep in turn held out and scored against a model learnt from
  the others' medoid or consensus); the result is documented in ``docs/recording.md``.
"""
from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from gwr.body25 import GROUPS, INDEX, JOINTS, N_JOINTS
from gwr.enrolment import NoRepError, best_rep
from gwr.feedback import body_height, body_scale
from gwr.params import GWRParams
from gwr.parts import MEMBERS, part_displacement
from gwr.phase import Alignment, PhaseReference, align
from gwr.poses import fill_missing
from gwr.rep_spread import at_steps, spread
from gwr.scoring import Prepared, check_performance, prepare
from gwr.stillness import STILL_FRAMES, standing_pose

logger = logging.getLogger(__name__)

KEEPS = ("best", "consensus")


@dataclass(frozen=True)
class DemonstrationParams:
    """How reps are found and when they agree (module docstring); px are the recording's pixels."""

    standing_share: float = 0.25
    min_depth_share: float = 0.5
    min_excursion_share: float = 0.03  # of the standing body height: less is nobody exercising
    return_fraction: float = 0.1
    margin_s: float = 0.3
    max_gap_s: float = 0.3
    hold_s: float = 0.3
    hold_share: float = 0.01  # of body height: a pose held over hold_s stays this close to its median
    warn_px: float = 10.0  # 2 d_t,pose: a joint the coach would flag in one rep against the other
    max_px: float = 20.0  # 4 d_t,pose, a body part's mean: not one exercise (a head bent, a trunk tilted, ...)

    def check(self) -> "DemonstrationParams":
        for name in ("standing_share", "min_depth_share", "min_excursion_share", "return_fraction", "hold_share"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name}={getattr(self, name)!r} must lie in (0, 1)")
        if not self.return_fraction <= self.standing_share < self.min_depth_share:
            raise ValueError("need return_fraction <= standing_share < min_depth_share")
        for name in ("margin_s", "max_gap_s", "hold_s", "warn_px", "max_px"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name}={getattr(self, name)!r} must be a finite number >= 0")
        if self.warn_px > self.max_px:
            raise ValueError(f"warn_px={self.warn_px} must be at most max_px={self.max_px}")
        return self


@dataclass
class DemoRep:
    """One rep of the demonstration: its frames (inclusive), and those learnt with it."""

    index: int  # 1-based
    start_frame: int  # leaving standing
    end_frame: int  # back at standing
    peak_frame: int
    excursion_px: float
    first_frame: int = 0  # with the standing margin before
    last_frame: int = 0  # and after


@dataclass
class Demonstration:
    """The analysed demonstration (module docstring)."""

    raw: np.ndarray  # (n, 25, 3) as recorded
    prepared: Prepared  # smoothed, timed, standing found
    fps: float
    excursion: np.ndarray  # (n,) px, NaN where nobody is seen
    reps: list[DemoRep]
    reference: int  # position in ``reps`` of the rep kept (or whose steps the consensus follows)
    spread_px: np.ndarray  # (n_reps, 25) each rep's spread from the reference rep (0 for itself)
    aligned: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  # (n_reps, T, 25, 2) at its steps
    by_tracker: bool = False  # reps found by aligning to an existing trajectory
    shallow: list[tuple[int, int]] = field(default_factory=list)  # complete excursions too shallow to be reps

    @property
    def rep(self) -> DemoRep:
        return self.reps[self.reference]

    @property
    def consistency_px(self) -> float | None:
        """The largest spread of any joint of any rep from the reference rep (None: one rep)."""
        if len(self.reps) < 2:
            return None
        return float(np.nanmax(self.spread_px))

    def part_spread_px(self) -> dict[str, float]:
        """Per body part (:data:`gwr.body25.GROUPS`), the largest over the reps of its joints' mean
        spread from the reference rep (empty with one rep)."""
        if len(self.reps) < 2:
            return {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return {part: float(np.nanmax(np.nanmean(self.spread_px[:, [INDEX[j] for j in names]], axis=1)))
                    for part, names in GROUPS.items()}

    def worst_part(self) -> tuple[str, float] | None:
        """The body part that differs most between the reps, and by how much (None: one rep)."""
        parts = self.part_spread_px()
        return max(parts.items(), key=lambda kv: kv[1]) if parts else None

    def worst_joints(self, limit_px: float, n: int = 3) -> list[str]:
        """Up to ``n`` joints whose largest spread exceeds ``limit_px``, worst first."""
        if len(self.reps) < 2:
            return []
        per_joint = np.nan_to_num(np.nanmax(self.spread_px, axis=0), nan=0.0)
        order = [j for j in np.argsort(-per_joint) if per_joint[j] > limit_px]
        return [JOINTS[j] for j in order[:n]]

    def training(self, keep: str = "best") -> np.ndarray:
        """The performance to learn (m, 25, 3), one frame every ``1 / fps`` s: the reference rep
        with its standing margins, or (``keep="consensus"``) the same margins around the mean of
        every rep at the reference rep's steps."""
        if keep not in KEEPS:
            raise ValueError(f"keep={keep!r} must be one of {', '.join(KEEPS)}")
        r = self.rep
        poses = fill_missing(self.raw[r.first_frame:r.last_frame + 1])
        if keep == "consensus" and len(self.reps) > 1:
            mean = self.aligned.mean(axis=0)
            poses[r.start_frame - r.first_frame:r.end_frame - r.first_frame + 1, :, :2] = mean
        return uniform(poses, self.prepared.times[r.first_frame:r.last_frame + 1], self.fps)


def uniform(poses: np.ndarray, times: np.ndarray, fps: float, max_gap_s: float = math.inf) -> np.ndarray:
    """Poses (n, 25, 3) stamped ``times`` (n,) s, linearly resampled to one every ``1 / fps`` s (a
    robot's camera delivers frames unevenly; a trajectory has one step per frame). A joint is
    missing at a resampled time unless seen in both frames around it, at most ``max_gap_s`` apart."""
    poses = np.asarray(poses, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    if len(t) < 2 or np.allclose(np.diff(t), 1.0 / fps, rtol=0.02):
        return poses.copy()
    grid = t[0] + np.arange(int(math.floor((t[-1] - t[0]) * fps + 1e-9)) + 1) / fps
    hi = np.clip(np.searchsorted(t, grid, side="right"), 1, len(t) - 1)
    lo = hi - 1
    w = np.clip((grid - t[lo]) / np.maximum(t[hi] - t[lo], 1e-9), 0.0, 1.0)[:, None, None]
    out = (1.0 - w) * poses[lo] + w * poses[hi]
    on_frame = (w[:, 0, 0] < 1e-9)[:, None]  # a resampled time that is a frame's own
    bridged = (poses[hi, :, 2] > 0) & ((t[hi] - t[lo]) <= max_gap_s)[:, None]
    seen = (poses[lo, :, 2] > 0) & (on_frame | bridged)
    out[~seen] = 0.0
    return out


def _part_excursion(displacement: np.ndarray) -> np.ndarray:
    """Mean over body parts of each part's mean joint displacement (n,), NaN with no part seen."""
    norm = np.linalg.norm(displacement, axis=-1)
    seen = ~np.isnan(norm)
    count = seen @ MEMBERS
    moved = np.where(seen, norm, 0.0) @ MEMBERS / np.maximum(count, 1)
    parts = count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(parts.any(axis=1), (moved * parts).sum(axis=1) / parts.sum(axis=1), np.nan)


def excursion(keypoints: np.ndarray, standing: np.ndarray, usable: np.ndarray | None = None) -> np.ndarray:
    """How far (px) each frame (n, 25, 3) is from ``standing`` (25, 3) (module docstring)."""
    out = _part_excursion(part_displacement(keypoints, standing))
    if usable is not None:
        out[~np.asarray(usable, bool)] = np.nan
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) of every run of True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], np.asarray(mask, int), [0]))))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def held_mask(keypoints: np.ndarray, times: np.ndarray, usable: np.ndarray, hold_s: float,
              tolerance_px: float) -> np.ndarray:
    """Frames (n,) inside some ``hold_s`` window of usable frames that all stay within
    ``tolerance_px`` (excursion) of the window's median pose: a pose held, however slowly the
    rest of the exercise moves (:func:`gwr.stillness.still_mask` is for walking speeds)."""
    n = len(keypoints)
    out = np.zeros(n, bool)
    for i in range(n):
        j = int(np.searchsorted(times, times[i] + hold_s, side="right"))
        if j - i >= STILL_FRAMES + 1 and usable[i:j].all() and is_held(keypoints[i:j], tolerance_px):
            out[i:j] = True
    return out


def is_held(window: np.ndarray, tolerance_px: float) -> bool:
    """Every pose of ``window`` (k, 25, 3) within ``tolerance_px`` (excursion) of their median."""
    e = excursion(window, standing_pose(window))
    return bool(np.isfinite(e).all() and e.max() <= tolerance_px)


def find_standing(rec: Prepared, params: DemonstrationParams) -> tuple[int, np.ndarray, np.ndarray]:
    """The pose the person stood in just before the exercise: (frame, window (k, 25, 3), pose (25, 3)).

    The first still frames (:func:`gwr.scoring.prepare`) are where the person arrived; before
    starting they may still settle (a lifter takes the bar's weight, someone puts their arms
    in place). The standing pose is therefore the median of the last run of held frames
    (:func:`held_mask`) before the first frame that is ``min_depth_share`` as far from the
    arrival pose as the farthest frame after it. Without such a run, the arrival pose stands.
    """
    kp, t, ok = rec.keypoints, rec.times, rec.usable
    height = max(body_height(rec.standing), 1.0)
    e0 = excursion(kp, rec.standing, ok)
    arrived = max(rec.standing_frame - STILL_FRAMES, 0)
    after = np.nan_to_num(e0[arrived:], nan=-np.inf)
    if not after.size or not after.max() > 0:
        return rec.standing_frame, rec.window, rec.standing
    deep = arrived + int(np.flatnonzero(after >= params.min_depth_share * after.max())[0])
    held = held_mask(kp[arrived:deep], t[arrived:deep], ok[arrived:deep], params.hold_s,
                     params.hold_share * height)
    runs = _runs(held)
    if not runs:
        return rec.standing_frame, rec.window, rec.standing
    a, b = (arrived + x for x in runs[-1])
    return b, kp[a:b + 1], standing_pose(kp[a:b + 1])


def _excursions(e: np.ndarray, times: np.ndarray, level: float, max_gap_s: float) -> list[tuple[int, int, bool]]:
    """Runs of frames above ``level`` (unseen frames inside bridged up to ``max_gap_s``):
    (first, last, complete), complete when standing (seen, at most ``level``) on both sides."""
    seen = ~np.isnan(e)
    above = np.where(seen, e > level, False)
    # bridge short gaps of unseen frames inside an excursion
    for a, b in _runs(~seen):
        if 0 < a and b < len(e) - 1 and above[a - 1] and above[b + 1] and times[b + 1] - times[a - 1] <= max_gap_s:
            above[a:b + 1] = True
    out = []
    for a, b in _runs(above):
        complete = a > 0 and b < len(e) - 1 and bool(seen[a - 1]) and bool(seen[b + 1])
        out.append((a, b, complete))
    return out


def find_reps(e: np.ndarray, times: np.ndarray, height_px: float,
              params: DemonstrationParams) -> tuple[list[DemoRep], list[tuple[int, int]]]:
    """The complete reps of an excursion signal ``e`` (n,) px (module docstring), and the complete
    excursions too shallow to count (first, last frame).

    The deepest excursion sets the levels; an incomplete one (cut off, walked out of view) that
    is deeper than every complete one is set aside and the levels taken from the rest.
    """
    n = len(e)
    peaks_left = np.where(np.isnan(e), -np.inf, e)
    floor = params.min_excursion_share * height_px
    while True:
        deepest = float(peaks_left.max()) if n else -np.inf
        if not deepest > floor:
            return [], []
        found = _excursions(e, times, params.standing_share * deepest, params.max_gap_s)
        at = int(np.argmax(peaks_left))
        holding = next((x for x in found if x[0] <= at <= x[1]), None)
        if holding is None or holding[2]:
            break
        peaks_left[holding[0]:holding[1] + 1] = -np.inf  # an incomplete excursion sets no level
    reps: list[DemoRep] = []
    deep_enough = [ok and np.nanmax(e[a:b + 1]) >= params.min_depth_share * deepest for a, b, ok in found]
    complete = [(a, b) for (a, b, _), deep in zip(found, deep_enough) if deep]
    shallow = [(a, b) for (a, b, ok), deep in zip(found, deep_enough) if ok and not deep]
    bounds = [0] + [b + 1 for _, b in complete]
    for k, (a, b) in enumerate(complete):
        before = e[bounds[k]:a]
        after = e[b + 1:(complete[k + 1][0] if k + 1 < len(complete) else n)]
        peak = a + int(np.nanargmax(e[a:b + 1]))
        top = float(e[peak])
        lo_before, lo_after = np.nanmin(before), np.nanmin(after)
        start = a - 1
        while start > bounds[k] and not (e[start] <= lo_before + params.return_fraction * (top - lo_before)):
            start -= 1
        end = b + 1
        while end < n - 1 and not (e[end] <= lo_after + params.return_fraction * (top - lo_after)):
            end += 1
        reps.append(DemoRep(k + 1, int(start), int(end), peak, top))
    return reps, shallow


def _add_margins(reps: list[DemoRep], times: np.ndarray, usable: np.ndarray, margin_s: float) -> None:
    """Each rep's learnt frames: ``margin_s`` of standing either side, never past half-way to a
    neighbouring rep, never into frames without the person."""
    for k, r in enumerate(reps):
        lo = 0 if k == 0 else (reps[k - 1].end_frame + r.start_frame) // 2 + 1
        hi = len(times) - 1 if k == len(reps) - 1 else (r.end_frame + reps[k + 1].start_frame) // 2
        first = max(lo, int(np.searchsorted(times, times[r.start_frame] - margin_s)))
        last = min(hi, int(np.searchsorted(times, times[r.end_frame] + margin_s, side="right")) - 1)
        while first < r.start_frame and not usable[first]:
            first += 1
        while last > r.end_frame and not usable[last]:
            last -= 1
        r.first_frame, r.last_frame = first, max(last, r.end_frame)


@dataclass
class Found:
    """The reps of a recording, before they are compared (:func:`find_demo_reps`)."""

    raw: np.ndarray  # (n, 25, 3) as recorded
    prepared: Prepared
    excursion: np.ndarray  # (n,) px
    reps: list[DemoRep]
    shallow: list[tuple[int, int]]
    alignment: Alignment | None  # with a trajectory: the tracker's path


def find_demo_reps(X: np.ndarray, *, fps: float = 30.0, stamps: np.ndarray | None = None,
                   name: str = "demonstration", trajectory: np.ndarray | None = None, trajectory_fps: float = 30.0,
                   params: DemonstrationParams | None = None, gwr: GWRParams | None = None) -> Found:
    """The complete reps of a demonstration ``X`` (n, 25, 2|3) (module docstring), from the standing
    pose or, given the exercise's ``trajectory`` (T, 25, 2) recorded at ``trajectory_fps``, aligned to
    it. ValueError when nobody is in the recording; no rep is an empty list."""
    p = (params or DemonstrationParams()).check()
    g = gwr or GWRParams()
    raw = check_performance(X, name, g.min_confidence)
    rec = prepare(raw, stamps, fps, name, standing_like=None if trajectory is None else trajectory[0], params=g)
    if trajectory is None:
        frame, window, standing = find_standing(rec, p)
        rec = Prepared(rec.keypoints, rec.times, rec.usable, frame, window, standing)
    e = excursion(rec.keypoints, rec.standing, rec.usable)
    if trajectory is None:
        reps, shallow = find_reps(e, rec.times, body_height(rec.standing), p)
        return Found(raw, rec, e, reps, shallow, None)
    alignment = align(PhaseReference(trajectory, fps=trajectory_fps), rec.keypoints, rec.standing, rec.times,
                      body_scale(rec.standing, trajectory[0], g))
    return Found(raw, rec, e, _from_alignment(alignment, e), [], alignment)


def analyse(X: np.ndarray, *, fps: float = 30.0, stamps: np.ndarray | None = None, name: str = "demonstration",
            trajectory: np.ndarray | None = None, trajectory_fps: float = 30.0,
            params: DemonstrationParams | None = None, gwr: GWRParams | None = None) -> Demonstration:
    """Find, compare and choose the reps of a demonstration ``X`` (n, 25, 2|3) (module docstring).

    Arguments as :func:`find_demo_reps`. Raises :class:`gwr.enrolment.NoRepError` when no complete
    rep is found and ValueError when nobody is in the recording.
    """
    p = (params or DemonstrationParams()).check()
    g = gwr or GWRParams()
    found = find_demo_reps(X, fps=fps, stamps=stamps, name=name, trajectory=trajectory,
                           trajectory_fps=trajectory_fps, params=p, gwr=g)
    raw, rec, reps = found.raw, found.prepared, found.reps
    if not reps:
        raise NoRepError(f"{name}: no complete rep found (the person must leave standing, go through the exercise "
                         "and come back to standing while in view)")
    _add_margins(reps, rec.times, rec.usable, p.margin_s)
    smooth, filled = fill_missing(rec.keypoints), fill_missing(raw)
    segments = [smooth[r.start_frame:r.end_frame + 1] for r in reps]
    n = len(reps)
    spreads = np.zeros((n, n, N_JOINTS))
    paths: dict[tuple[int, int], np.ndarray] = {}
    for i in range(n):
        for j in range(n):
            if i != j:
                spreads[i, j], paths[i, j] = spread(segments[i], segments[j], g)
    if found.alignment is not None:
        reference = found.alignment.reps.index(best_rep(found.alignment))
    else:  # the medoid: least mean spread to the others
        mismatch = [float(np.mean([np.nanmean(spreads[i, j]) for j in range(n) if j != i])) if n > 1 else 0.0
                    for i in range(n)]
        reference = int(np.argmin(mismatch))
    ref = reps[reference]
    aligned = np.stack([filled[ref.start_frame:ref.end_frame + 1, :, :2] if j == reference else
                        at_steps(paths[reference, j], filled[reps[j].start_frame:reps[j].end_frame + 1, :, :2],
                                 ref.end_frame - ref.start_frame + 1) for j in range(n)])
    demo = Demonstration(raw, rec, float(fps), found.excursion, reps, reference, spreads[reference], aligned,
                         by_tracker=found.alignment is not None, shallow=found.shallow)
    logger.info("%s: %d rep(s) %s; reference rep %d (frames %d-%d); consistency %s px", name, n,
                [(r.start_frame, r.end_frame) for r in reps], demo.rep.index, demo.rep.start_frame,
                demo.rep.end_frame, "-" if demo.consistency_px is None else f"{demo.consistency_px:.1f}")
    return demo


def _from_alignment(alignment: Alignment, e: np.ndarray) -> list[DemoRep]:
    reps = []
    for span in alignment.reps:
        sl = np.nan_to_num(e[span.start_frame:span.end_frame + 1], nan=-np.inf)
        peak = span.start_frame + int(np.argmax(sl))
        reps.append(DemoRep(span.index, span.start_frame, span.end_frame, peak, float(np.nan_to_num(e[peak]))))
    return reps

