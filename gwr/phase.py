"""Phase tracking: where along the exercise trajectory each frame of a performance is.

The Subnode-GWR replays an exercise as its trajectory of BMUs (Eq. store_exercise), one step per
frame of the expert's recording. A person never moves with the expert's timing: they stand a
while first, go faster or slower, pause, rest between reps, and a robot's camera delivers 8 to
30 frames a second. Comparing frame ``i`` with step ``i`` then compares the wrong poses. The
tracker instead maps each frame to a continuous position along the trajectory (a fractional
step), causally for the live service (:meth:`PhaseTracker.update`) and offline for a recording
(:func:`align`), with one model:

- **states**: the trajectory's steps on a grid of ``substeps`` per step, poses interpolated
  between the trajectory's nodes;
- **moves**: forward or hold, never backward, at most ``max_tempo`` times the expert's speed over
  the time since the last pose (from the pose stamps: a dropped frame is a longer step), so that
  the way down and the way up through the same pose are told apart by the order the
  trajectory's recurrent context gave its nodes; from the trajectory's standing end back to its
  standing start (the next rep), and, rarely, from anywhere back to the start (a rep broken off);
- **evidence**: a robust per-body-part cost. Each part is measured in its parent's frame (legs
  from the feet, trunk from the hips, arms from their shoulder, head from the neck) as its
  *displacement from the person's own standing pose*, scaled to the trajectory's body height,
  against the trajectory's displacement from its own standing step. Displacements cancel
  most of a body's proportions; parts in their parent's frame keep an error upstream (knees
  that do not bend) from moving every part downstream. Each joint's cost is capped
  (``cap_px``), so a part in error adds a constant, not a pull; and each part counts by how far
  it has moved from standing (its share of the trajectory's range of that part, at least
  ``weight_floor``), held at the furthest it reached and falling back by at most ``hold_rate``
  of its range a second (:func:`gwr.parts.held_departure`): a part that stays at standing while
  others move is the part in error, and one that went down with the squat keeps its say on the
  way up, against a part in error that never comes back.
  Knees that do not bend therefore read as a legs error half-way down, not as "still
  standing"; arms that do not rise as an arms error;
- **decoding**: live, the forward (filtering) posterior, its maximum refined to a fraction of a
  step, held monotone within a rep; offline, the Viterbi path.

Reps (:class:`RepCounter`, shared by both): a rep starts when the phase passes the step where
the trajectory is ``leave_fraction`` of its excursion from standing, and is done when it
passes ``return_fraction`` of it on the way up; its frames are those between leaving and
regaining ``return_fraction`` of the excursion. Tempo is the expert's duration between the two
``leave_fraction`` crossings over this rep's (seconds, crossing times interpolated between
frames): 1.0 the expert's speed, 2.0 twice as fast.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from gwr.body25 import N_JOINTS
from gwr.feedback import body_height
from gwr.parts import (
    MEMBERS,
    PART,
    PartObserver,
    frame_intervals,
    held_departure,
    measure,
    part_displacement,
)
from gwr.phase_kernels import costs, joint_weights, kinds, move, spread_beliefs, viterbi
from gwr.refine import refine_many, window_costs
from gwr.reps import RepCounter, RepSpan, excursion_tempo
from gwr.rows import stack_rows

logger = logging.getLogger(__name__)

SUPPORT = 1e-9  # states whose belief is below this share of the largest are not weighed
COST_ROWS = 32  # frames whose costs are computed together


@dataclass(frozen=True)
class PhaseParams:
    """Hyper-parameters of the phase tracker (module docstring); defaults chosen by measurement
    on lifelike performances (bench/bench_phase.py)."""

    substeps: int = 2
    max_tempo: float = 2.5
    sigma_px: float = 1.5
    cap_px: float = 12.0
    weight_floor: float = 0.02
    min_range_px: float = 8.0
    p_wrap: float = 0.3
    p_restart: float = 1e-4
    leave_fraction: float = 0.2
    return_fraction: float = 0.1
    close_fraction: float = 0.5
    rest_s: float = 0.3
    max_gap_s: float = 1.0
    hold_rate: float = 1.0
    shallow_fraction: float = 0.35

    def check(self) -> "PhaseParams":
        if not isinstance(self.substeps, int) or not 1 <= self.substeps <= 16:
            raise ValueError(f"substeps={self.substeps!r} must be an integer in 1..16")
        for name in ("max_tempo", "sigma_px", "cap_px", "max_gap_s", "min_range_px", "rest_s", "hold_rate"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be > 0")
        for name in ("weight_floor", "p_wrap", "p_restart"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name}={getattr(self, name)!r} must lie in [0, 1)")
        if not 0.0 < self.return_fraction <= self.leave_fraction <= self.close_fraction < 1.0:
            raise ValueError("need 0 < return_fraction <= leave_fraction <= close_fraction < 1")
        if not 0.0 < self.shallow_fraction <= 1.0:
            raise ValueError(f"shallow_fraction={self.shallow_fraction!r} must lie in (0, 1]")
        return self


def interpolate(expected: np.ndarray, phase: np.ndarray | float) -> np.ndarray:
    """Poses of a trajectory (T, ...) at fractional steps ``phase`` (linear between steps)."""
    expected = np.asarray(expected, dtype=np.float64)
    x = np.minimum(np.maximum(np.asarray(phase, dtype=np.float64), 0.0), len(expected) - 1.0)  # np.clip's
    lo = np.minimum(np.floor(x).astype(np.intp), len(expected) - 1)
    hi = np.minimum(lo + 1, len(expected) - 1)
    w = (x - lo).reshape(x.shape + (1,) * (expected.ndim - 1))
    return (1.0 - w) * expected[lo] + w * expected[hi]


class PhaseReference:
    """A trajectory prepared for tracking: its states, part displacements and rep landmarks.

    Parameters
    ----------
    expected : ndarray of shape (T, 25, 2)
        The followed trajectory in pixels (parent nodes or a user's subnodes).
    fps : float, default=30.0
        The rate the trajectory's steps were recorded at.
    params : PhaseParams, default=PhaseParams()

    Attributes
    ----------
    states : ndarray of shape (n_states,)   fractional steps of the grid
    leave_step, return_step : float         steps at ``return_fraction`` of the excursion (rep span)
    start_step, finish_step : float         steps at ``leave_fraction`` (rep start, tempo clock)
    close_step : float                      the way up at ``close_fraction`` (a recording ending there)
    duration_s : float                      the expert's time between the two ``leave_fraction`` steps
    height_px : float                       body height at step 0
    """

    def __init__(self, expected: np.ndarray, fps: float = 30.0, params: PhaseParams | None = None) -> None:
        self.params = p = (params or PhaseParams()).check()
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps={fps!r} must be a finite number > 0")
        self.expected = np.asarray(expected, dtype=np.float64)
        if self.expected.ndim != 3 or self.expected.shape[1:] != (N_JOINTS, 2) or len(self.expected) < 2:
            raise ValueError(f"trajectory must have shape (T >= 2, 25, 2), got {self.expected.shape}")
        self.fps, self.n_steps = float(fps), len(self.expected)
        self.states = np.arange((self.n_steps - 1) * p.substeps + 1) / p.substeps
        self.displacement = part_displacement(interpolate(self.expected, self.states), self.expected[0])
        moved = np.linalg.norm(self.displacement, axis=-1) @ MEMBERS / MEMBERS.sum(axis=0)  # (n_states, P)
        # a part that hardly moves in the exercise (the head, relative to the neck) tells nothing
        # about the phase, only its wobble: it is left out
        part_range = moved.max(axis=0)
        self.part_range = np.maximum(part_range, 1e-6)
        self.informative = part_range >= p.min_range_px
        self.height_px = body_height(self.expected[0])
        d = moved.mean(axis=1)
        self.excursion_px = float(d.max())
        peak = int(np.argmax(d))
        self.peak_step = float(self.states[peak])
        # the way up is measured to the trajectory's last step: a recording rarely ends in exactly
        # the pose it started from (a step, the arms held a little differently)
        end = part_displacement(self.expected[-1:], self.expected[0])[0]
        to_end = np.linalg.norm(self.displacement - end, axis=-1) @ MEMBERS / MEMBERS.sum(axis=0)
        d_end = to_end.mean(axis=1)
        self.start_step = self._crossing(d, p.leave_fraction, peak, down=True)
        self.leave_step = self._crossing(d, p.return_fraction, peak, down=True)
        self.finish_step = self._crossing(d_end, p.leave_fraction, peak, down=False)
        self.return_step = self._crossing(d_end, p.return_fraction, peak, down=False)
        self.close_step = self._crossing(d_end, p.close_fraction, peak, down=False)
        self.duration_s = max(self.finish_step - self.start_step, 1.0) / self.fps
        # the excursion's share at each state of the way down (never less further down) and of the way
        # up (never more further up): where a share of it is reached (deepened)
        self._down = np.maximum.accumulate(d[: peak + 1]) / max(self.excursion_px, 1e-9)
        self._up = np.minimum.accumulate(d[peak:]) / max(self.excursion_px, 1e-9)
        self._peak = peak
        self._start_region = np.flatnonzero(self.states <= self.leave_step)
        self._end_region = np.flatnonzero(self.states >= self.return_step)
        # laid out for the kernels (gwr.phase_kernels): the joints of the parts that tell the phase
        # (the others weigh 0 in every frame), their x and y displacements, the standing regions
        self.used = np.flatnonzero(self.informative[PART])
        self._tx = np.ascontiguousarray(self.displacement[:, self.used, 0])  # (n_states, U)
        self._ty = np.ascontiguousarray(self.displacement[:, self.used, 1])
        self._start_mask = self.states <= self.leave_step
        self._around = np.arange(-p.substeps, p.substeps + 1)  # the states the phase is refined over
        self._end_mask = self.states >= self.return_step

    def departures(self, displacement: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """How far observed poses (n, J, 2) with joints ``seen`` (n, J) are from the person's
        standing pose, (n,) shares of the excursion, measured as the landmarks are (the mean over
        parts of their joints' displacement, :class:`gwr.parts.PartObserver`); NaN where no joint is seen."""
        norm = np.linalg.norm(displacement, axis=-1) * seen
        moved = norm @ MEMBERS / np.maximum(seen @ MEMBERS, 1)
        return np.where(seen.any(axis=-1), moved.mean(axis=-1) / self.excursion_px, np.nan)

    def reach(self, phase: float) -> float:
        """The share of the excursion the trajectory has reached at ``phase`` on its way down (1 from
        the deepest step on): how deep a rep that turned back there went."""
        return float(np.interp(phase, self.states[: self._peak + 1], self._down, right=1.0))

    def step_down(self, share: np.ndarray | float) -> np.ndarray:
        """The step(s) where the trajectory first reaches ``share`` of its excursion on its way
        down: :meth:`reach` the other way round."""
        return np.interp(share, self._down, self.states[: self._peak + 1])

    def held(self, departure: np.ndarray, stamps: np.ndarray) -> np.ndarray:
        """Frames' part departures (n, P) stamped ``stamps`` (n,) held as the tracker holds them
        (:func:`gwr.parts.held_departure`, one frame at a time live)."""
        p = self.params
        return held_departure(departure, frame_intervals(stamps, self.fps, p.max_gap_s), p.hold_rate)

    def deepened(self, keypoints: np.ndarray, standing: np.ndarray, scale: float) -> np.ndarray:
        """The steps (n,) a rep's frames (n, 25, 3) that turned back short of the deepest step
        (``RepSpan.depth`` < 1) are judged at: each frame where the trajectory is as far along
        its excursion, on the same way (down, or up after the person's deepest frame), as the
        frame is along the person's own, their deepest pose taken for the trajectory's. The frames
        near their bottom are then held against the trajectory's bottom, and what keeps them from
        it (the knees, the hips) shows red: a half squat reads as one, not as a clean rep."""
        disp, seen, _ = PartObserver(standing, scale, self.part_range).displacements(
            np.asarray(keypoints, dtype=np.float64))
        away = self.departures(disp, seen)
        deepest = np.nanmax(away, initial=0.0)
        share = np.nan_to_num(away / deepest if deepest > 0 else np.zeros_like(away))
        turn = int(np.nanargmax(away)) if np.isfinite(away).any() else len(away) - 1
        down = self.step_down(share)
        up = np.interp(-share, -self._up, self.states[self._peak:])
        return np.where(np.arange(len(share)) <= turn, down, up)

    def _crossing(self, d: np.ndarray, fraction: float, peak: int, *, down: bool) -> float:
        """First state on the way down beyond ``fraction`` of the excursion from the start; on the
        way up, the first within it of the end (``d`` measured from the start or the end)."""
        level = fraction * self.excursion_px
        if down:
            over = np.flatnonzero(d[: peak + 1] > level)
            return float(self.states[over[0]]) if over.size else 0.0
        under = np.flatnonzero(d[peak:] < level)
        return float(self.states[peak + under[0]]) if under.size else float(self.states[-1])

    @property
    def n_states(self) -> int:
        return len(self.states)

    def band(self, dt: float) -> int:
        """Largest forward move, in states, over ``dt`` seconds."""
        steps = min(dt, self.params.max_gap_s) * self.fps * self.params.max_tempo
        return max(1, int(math.ceil(steps * self.params.substeps)))

    def cost(self, displacement: np.ndarray, seen: np.ndarray, departure: np.ndarray,
             states: np.ndarray | None = None) -> np.ndarray:
        """Robust cost px of one frame's part displacements (J, 2) (module docstring), at every
        state or at ``states`` (indices) only; ``seen`` (J,) marks the joints measured."""
        per_joint = joint_weights(np.asarray(seen)[None], np.asarray(departure)[None], self.informative[None],
                                  self.params.weight_floor)[:, self.used]
        tx, ty = (self._tx, self._ty) if states is None else (self._tx[states], self._ty[states])
        disp = np.asarray(displacement, dtype=np.float64)[None][:, self.used]
        return costs(tx, ty, disp, per_joint, self.params.cap_px)[0]

    def costs(self, displacement: np.ndarray, seen: np.ndarray, departure: np.ndarray,
              chunk: int = COST_ROWS, states: np.ndarray | None = None) -> np.ndarray:
        """:meth:`cost` of many frames (n, J, 2), (n, J), (n, P) at every state: (n, n_states); or
        at each frame's own ``states`` (n, k) (indices): (n, k)."""
        per_joint = joint_weights(seen, departure, np.broadcast_to(self.informative, departure.shape),
                                  self.params.weight_floor)[:, self.used]
        disp = np.asarray(displacement, dtype=np.float64)[:, self.used]
        out = np.empty((len(disp), self.n_states if states is None else states.shape[1]))
        for a in range(0, len(disp), chunk):  # chunks small enough for the cache: (rows, states, joints)
            tx, ty = (self._tx, self._ty) if states is None else (self._tx[states[a:a + chunk]], self._ty[states[a:a + chunk]])
            out[a:a + chunk] = costs(tx, ty, disp[a:a + chunk], per_joint[a:a + chunk], self.params.cap_px)
        return out


@dataclass
class PhaseUpdate:
    """What one frame did."""

    phase: float  # fractional trajectory step
    in_rep: bool
    started: bool
    finished: bool
    aborted: bool
    reps: int
    tempo: float  # the last finished rep's tempo (0 before the first)
    rep: RepSpan | None = None  # the rep this frame finished
    clock: float = 0.0  # the tracker's time of this frame, seconds (the stamps where they advance)
    dt: float = 0.0  # seconds since the tracker's previous frame

    @property
    def measures_wobble(self) -> bool:
        """A frame outside reps (none started or finished on it): when still, the person's wobble."""
        return not (self.started or self.in_rep or self.finished)


class PhaseTracker:
    """Causal phase tracking of one person along one trajectory (module docstring).

    Parameters
    ----------
    reference : PhaseReference
    standing : ndarray of shape (25, 3)
        The person's own standing pose (the selection frame, or the median of still frames).
    scale : float, default=1.0
        The person's standing body height over the trajectory's.
    """

    def __init__(self, reference: PhaseReference, standing: np.ndarray, scale: float = 1.0) -> None:
        self.ref = reference
        self.observer = PartObserver(standing, scale, reference.part_range)
        self.counter = RepCounter(reference)
        self.frame = -1
        self.phase = 0.0
        self.clock = 0.0  # seconds since the first pose, by the stamps where they make sense
        self._stamp: float | None = None
        self._dt = 0.0
        self._belief = np.zeros(reference.n_states)
        self._belief[reference._start_region] = 1.0 / len(reference._start_region)
        self._spread: tuple[np.ndarray, np.ndarray] | None = None  # prepare_many's, for the next frame
        self._held = np.zeros(len(reference.part_range))  # each part's held departure (gwr.parts.held_departure)

    @property
    def reps(self) -> int:
        return self.counter.reps

    @property
    def in_rep(self) -> bool:
        return self.counter.in_rep

    def reanchor(self, standing: np.ndarray, scale: float) -> None:
        """Measure the person from another origin from the next pose on: their pose at the
        trajectory's first step, once a finished rep has shown it (:mod:`gwr.live`)."""
        self.observer = PartObserver(standing, scale, self.ref.part_range)

    def update(self, keypoints: np.ndarray, stamp: float | None = None) -> PhaseUpdate:
        """Take the next pose (25, 3) stamped ``stamp`` seconds (:func:`track_many` of one)."""
        return track_many([self], np.asarray(keypoints, dtype=np.float64)[None], [stamp])[0]

    def _tick(self, stamp: float | None) -> int:
        """Advance the tracker's own clock by this pose; the band of states it may move."""
        # the stamps where they advance by up to max_gap_s, else one frame at the trajectory's
        # rate (a stamp that repeats, goes back or jumps is no clock)
        ref, p = self.ref, self.ref.params
        self.frame += 1
        dt = 1.0 / ref.fps
        if stamp is not None and self._stamp is not None and 0.0 < stamp - self._stamp <= p.max_gap_s:
            dt = stamp - self._stamp
        if stamp is not None:
            self._stamp = stamp
        self.clock = dt if self.frame == 0 else self.clock + dt
        self._dt = dt
        return ref.band(dt)

    def _advance(self, belief: np.ndarray, phase: float) -> PhaseUpdate:
        """Take the new belief and phase; count reps."""
        self._belief, self._spread = belief, None
        if self.counter.in_rep and not self.counter.back_at_standing(phase):
            phase = max(phase, self.phase)  # never backward within a rep
        self.phase = phase
        c = self.counter
        started, finished, aborted = c.update(phase, self.clock, self.frame)
        return PhaseUpdate(phase, c.in_rep, started, finished, aborted, c.reps, c.tempo,
                           c.spans[-1] if finished else None, self.clock, self._dt)


def track_many(trackers: list[PhaseTracker], keypoints: np.ndarray, stamps: list[float | None]) -> list[PhaseUpdate]:
    """Each tracker's next pose ``keypoints[i]`` (n, 25, 3) stamped ``stamps[i]``, in one pass per
    kind of trajectory (number of states and parameters); the trackers must be distinct. A
    tracker's result does not depend on the others' (:mod:`gwr.phase_kernels`)."""
    out: list[PhaseUpdate | None] = [None] * len(trackers)
    for rows in kinds([t.ref for t in trackers]):
        updates = _track_group([trackers[i] for i in rows], keypoints[rows] if len(rows) < len(trackers) else keypoints,
                               [stamps[i] for i in rows])
        for i, update in zip(rows, updates):
            out[i] = update
    return out  # type: ignore[return-value]


def _track_group(trackers: list[PhaseTracker], keypoints: np.ndarray, stamps: list[float | None]) -> list[PhaseUpdate]:
    """The forward step (module docstring: decoding) of trackers whose trajectories have the same
    states and parameters."""
    refs = [t.ref for t in trackers]
    ref0 = refs[0]
    p, states, n = ref0.params, ref0.states, ref0.n_states
    bands = [t._tick(s) for t, s in zip(trackers, stamps)]
    disp, seen, departure, count = measure(keypoints, [t.observer for t in trackers])
    # each part's departure held (gwr.parts.held_departure), one frame of it
    fall = np.array([t._dt for t in trackers])[:, None] * p.hold_rate
    departure = np.maximum(departure, stack_rows([t._held for t in trackers]) - fall)
    for t, held in zip(trackers, departure):
        t._held = held
    one = len(trackers) == 1
    shared = one or all(r is ref0 for r in refs)  # one trajectory: its masks for every row, unstacked
    if all(t._spread is not None for t in trackers):  # worked out after the last frame's feedback
        spreads = [t._spread for t in trackers]
        b, cs = stack_rows([s[0] for s in spreads]), stack_rows([s[1] for s in spreads])
    else:
        b, cs = spread_beliefs(refs, [t._belief for t in trackers])
    belief = move(b, cs, bands[0] if bands.count(bands[0]) == len(bands) else np.array(bands))
    per_joint = joint_weights(seen, departure, ref0.informative[None] if shared else
                              stack_rows([r.informative for r in refs]), p.weight_floor, count)
    # the evidence only where the belief can be: states below SUPPORT of the largest are not weighed
    support = belief > SUPPORT * belief.max(axis=1, keepdims=True)
    if one:  # a robot alone (the latency's case): its one chunk at every state, no gathering
        cost = costs(ref0._tx, ref0._ty, disp[:, ref0.used], per_joint[:, ref0.used], p.cap_px)
    else:  # each row's cost at its supported states only (a state's cost is what it is alone)
        cost = np.empty_like(belief)
        by_ref: dict[int, list[int]] = {}
        for i, r in enumerate(refs):
            by_ref.setdefault(id(r), []).append(i)
        for rows in by_ref.values():  # chunks small enough for the cache: (rows, states, joints)
            ref = refs[rows[0]]
            # rows of like support chunked together, narrowest first: a chunk is as wide as its widest row
            widths = support[rows].sum(axis=1)
            order = np.argsort(widths, kind="stable")
            rows, widths = np.asarray(rows)[order], widths[order]
            for lo in range(0, len(rows), COST_ROWS):
                chunk = rows[lo:lo + COST_ROWS]
                held = support[chunk]
                width = int(widths[lo:lo + COST_ROWS][-1])
                at = np.argsort(~held, axis=1, kind="stable")[:, :width]  # the supported states first
                block = np.full(held.shape, np.inf)
                np.put_along_axis(block, at, costs(ref._tx[at], ref._ty[at], disp[chunk][:, ref.used],
                                                   per_joint[chunk][:, ref.used], p.cap_px), axis=1)
                cost[chunk] = block
    lowest = np.where(support, cost, np.inf).min(axis=1, keepdims=True)
    # (lowest - cost) is -(cost - lowest) exactly; exp only where weighed (0 elsewhere, as belief * 0)
    likelihood = np.exp((lowest - cost) / p.sigma_px, out=np.zeros(cost.shape), where=support)
    weighed = np.multiply(belief, likelihood, out=likelihood)
    total = weighed.sum(axis=1, keepdims=True)
    posterior = np.divide(weighed, total, out=np.full(weighed.shape, 1.0 / n), where=total > 0)
    # the maximum refined to a fraction of a step: the mean over its neighbourhood
    top = posterior.argmax(axis=1)
    reach = p.substeps
    if one and reach <= top[0] < n - reach:  # its whole neighbourhood on the grid: the same sums, sliced
        w = posterior[0, top[0] - reach:top[0] + reach + 1]
        phases = [float((w * states[top[0] - reach:top[0] + reach + 1]).sum() / w.sum())]
    else:
        window = top[:, None] + ref0._around
        inside = (window >= 0) & (window < n)
        idx = np.clip(window, 0, n - 1)
        w = np.where(inside, posterior[np.arange(len(idx))[:, None], idx], 0.0)
        phases = ((w * states[idx]).sum(axis=1) / w.sum(axis=1)).tolist()
    return [t._advance(posterior[i], phases[i]) for i, t in enumerate(trackers)]


@dataclass
class Alignment:
    """The offline alignment of a recording to a trajectory."""

    phase: np.ndarray  # (n_frames,) fractional steps
    reps: list[RepSpan] = field(default_factory=list)
    in_rep: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (n_frames,) frames inside a rep
    cost: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (n_frames,) px, the path's cost


def align(reference: PhaseReference, keypoints: np.ndarray, standing: np.ndarray, stamps: np.ndarray,
          scale: float = 1.0, around: np.ndarray | None = None, window_steps: float = 8.0) -> Alignment:
    """Viterbi path of a whole recording (n, 25, 3) stamped ``stamps`` (n,) seconds; reps on it.

    ``around`` (n,): the path searched within ``window_steps`` of these phases only (another
    alignment of the same frames, from another origin: :func:`gwr.scoring.origin_search`)."""
    ref = reference
    kp = np.asarray(keypoints, dtype=np.float64)
    t = np.asarray(stamps, dtype=np.float64)
    n = len(kp)
    if n == 0:
        return Alignment(np.zeros(0), [], np.zeros(0, bool), np.zeros(0))
    disp, seen, departure = PartObserver(standing, scale, ref.part_range).displacements(kp)
    departure = ref.held(departure, t)
    if around is None:
        costs, first = ref.costs(disp, seen, departure), ref._start_region
    else:
        costs = window_costs(ref, disp, seen, departure, np.asarray(around, dtype=np.float64), window_steps)
        reachable = np.flatnonzero(np.isfinite(costs[0]))
        first = np.intersect1d(ref._start_region, reachable)
        first = first if first.size else reachable
    path = viterbi(ref, costs, t, first)
    phase = ref.states[path]
    counter = RepCounter(ref)
    in_rep = np.zeros(n, bool)
    for i in range(n):
        counter.update(float(phase[i]), float(t[i]), i)
        in_rep[i] = counter.in_rep
    if counter.in_rep:  # the recording ends in a rep: how far back from their deepest pose the person came
        away = ref.departures(disp[counter.first_frame:], seen[counter.first_frame:])
        deepest = float(np.nanmax(away, initial=0.0))
        counter.close(n - 1, float(away[-1]) / deepest if deepest > 0 else math.nan)
    for span in counter.spans:
        in_rep[span.start_frame:span.end_frame + 1] = True
    cost = costs[np.arange(n), path]
    spans = list(counter.spans)
    if any(s.depth < 1.0 for s in spans):
        phase = phase.copy()
        for k, span in enumerate(spans):
            if span.depth < 1.0:  # a rep turned back short: judged, and timed, by how far the person went
                rows = slice(span.start_frame, span.end_frame + 1)
                phase[rows] = ref.deepened(kp[rows], standing, scale)
                tempo = excursion_tempo(ref, ref.departures(disp[rows], seen[rows]), t[rows])
                spans[k] = replace(span, tempo=span.tempo if tempo is None else tempo)
    return Alignment(phase, spans, in_rep, cost)


def refine(reference: PhaseReference, keypoints: np.ndarray, standing: np.ndarray, stamps: np.ndarray,
           scale: float, around: np.ndarray, window_steps: float = 8.0) -> np.ndarray:
    """The Viterbi phases (n,) of a stretch of frames, searched within ``window_steps`` of the live
    tracker's phases ``around`` (n,): a finished rep seen whole, without the live filter's lag, at
    a fraction of a whole alignment's cost (several reps at once: :func:`gwr.refine.refine_many`)."""
    return refine_many([reference], [keypoints], [standing], [stamps], [scale], [around], window_steps)[0]
