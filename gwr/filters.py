"""Temporal filtering of keypoints: the pose estimator's wobble, taken out before scoring.

A pose estimator's keypoints wobble by a pixel or two from frame to frame (MediaPipe on the
rendered avatars: about 1 px, more on hands, feet and in fast motion), which at ``d_t,pose`` =
5 px turns correct joints red now and then. Two filters, one per use:

- live (:class:`OneEuroFilter`): the 1€ filter of Casiez, Roussel and Vogel (CHI 2012), a
  low-pass whose cut-off rises with the joint's speed, so a joint standing still is smoothed hard
  while a moving one is followed with little lag. Per coordinate, vectorised over the joints,
  time from the pose stamps (a camera over Wi-Fi delivers frames unevenly);
- offline (:func:`smooth_sequence`): the same low-pass run forwards and backwards over a whole
  recording (zero phase: no lag), for the expert's reference and a baseline before they are learnt.

A missing joint (confidence 0) passes through as missing and restarts its filter when it
comes back, so a joint is never dragged from where it was last seen.

:func:`noise_floor` measures what is left on standing frames: the per-joint wobble that the
joint-wise threshold must tolerate (:func:`gwr.feedback.joint_thresholds`).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from gwr.body25 import N_JOINTS
from gwr.rows import stack_rows


@dataclass(frozen=True)
class FilterParams:
    """1€ filter settings, tuned on MediaPipe over the rendered avatars (bench/bench_filter.py).

    ``min_cutoff_hz``: cut-off of a still joint; ``beta``: how fast the cut-off rises with the
    joint's speed (per px/s); ``d_cutoff_hz``: cut-off of the speed estimate itself.
    """

    min_cutoff_hz: float = 1.2
    beta: float = 0.02
    d_cutoff_hz: float = 1.0

    def check(self) -> "FilterParams":
        for name in ("min_cutoff_hz", "beta", "d_cutoff_hz"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}={value!r} must be a finite number >= 0")
        if self.min_cutoff_hz <= 0 or self.d_cutoff_hz <= 0:
            raise ValueError("min_cutoff_hz and d_cutoff_hz must be > 0")
        return self


def _alpha(cutoff_hz: np.ndarray | float, dt: float) -> np.ndarray | float:
    """Smoothing factor of a first-order low-pass at ``cutoff_hz`` for a step of ``dt`` s."""
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)  # a float stays one: the same number, without an array
    return 1.0 / (1.0 + tau / dt)


class OneEuroFilter:
    """Causal 1€ filter over the 25 keypoints of a stream of poses.

    Parameters
    ----------
    params : FilterParams, default=FilterParams()
    fps : float, default=30.0
        Frame rate assumed when a pose has no usable stamp.
    """

    def __init__(self, params: FilterParams | None = None, fps: float = 30.0) -> None:
        self.params = (params or FilterParams()).check()
        self.fps = float(fps)
        self.reset()

    def reset(self) -> None:
        self._x: np.ndarray | None = None  # (25, 2) filtered position
        self._dx = np.zeros((N_JOINTS, 2))  # filtered speed, px/s
        self._seen = np.zeros(N_JOINTS, bool)
        self._stamp: float | None = None

    def update(self, keypoints: np.ndarray, stamp: float | None = None) -> np.ndarray:
        """The filtered pose (25, 3) of the next pose (25, 3); missing joints stay missing."""
        return filter_many([self], np.asarray(keypoints, dtype=np.float64)[None], [stamp])[0]

    def _tick(self, stamp: float | None) -> float:
        """The time step to this pose: its stamp's advance when it advances by up to a second."""
        dt = 1.0 / self.fps
        if stamp is not None and self._stamp is not None and 0.0 < stamp - self._stamp <= 1.0:
            dt = stamp - self._stamp
        if stamp is not None:
            self._stamp = stamp
        return dt


def filter_many(filters: list[OneEuroFilter], keypoints: np.ndarray, stamps: list[float | None]) -> np.ndarray:
    """Each filter's next pose ``keypoints[i]`` (n, 25, 3) stamped ``stamps[i]``, filtered (n, 25, 3).

    The filters must be distinct and share their parameters; the arithmetic is element by element,
    so a filter's output does not depend on the others'.
    """
    out = np.array(keypoints, dtype=np.float64)
    dts = [f._tick(s) for f, s in zip(filters, stamps)]
    rows = [i for i, f in enumerate(filters) if f._x is not None]
    for i, f in enumerate(filters):
        if f._x is None:  # the first pose: taken as it is
            f._x, f._seen = out[i, :, :2].copy(), out[i, :, 2] > 0
    if not rows:
        return out
    p = filters[0].params
    whole = len(rows) == len(filters)
    kp = out if whole else out[rows]
    group = filters if whole else [filters[i] for i in rows]
    present = kp[:, :, 2] > 0
    dt = np.array(dts if whole else [dts[i] for i in rows])[:, None, None]
    # a joint back after missing restarts where it is now (its raw speed is then 0)
    fresh = present & ~stack_rows([f._seen for f in group])
    new_x, new_dx, xy = _step(stack_rows([f._x for f in group]), stack_rows([f._dx for f in group]),
                              kp[:, :, :2], present, fresh, dt, _alpha(p.d_cutoff_hz, dt), p)
    for k, f in enumerate(group):
        f._x, f._dx, f._seen = new_x[k], new_dx[k], present[k]
    if whole:
        out[:, :, :2] = xy
    else:
        out[rows, :, :2] = xy
    return out


def _step(last_x: np.ndarray, last_dx: np.ndarray, xy: np.ndarray, present: np.ndarray, fresh: np.ndarray,
          dt: np.ndarray, a_d: np.ndarray, p: FilterParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One 1€ step of filters (m, 25, 2) with time steps ``dt`` (m, 1, 1) and their speed's smoothing
    factor ``a_d``: the new positions and speeds, and the output (a missing joint passes through).

    Element by element; where every joint is present and none fresh (the usual frame) the masks
    are skipped, the same numbers either way."""
    if np.count_nonzero(fresh):
        f = fresh[..., None]
        x, dx = np.where(f, xy, last_x), np.where(f, 0.0, last_dx)
    else:
        x, dx = last_x, last_dx
    moved = xy - x
    dx_new = dx + a_d * (moved / dt - dx)
    speed = np.sqrt((dx_new * dx_new).sum(axis=2))
    a = _alpha(p.min_cutoff_hz + p.beta * speed, dt[:, :, 0])[..., None]
    new_x = x + a * moved
    if np.count_nonzero(present) == present.size:
        return new_x, dx_new, new_x
    keep = present[..., None]
    new_x = np.where(keep, new_x, last_x)
    return new_x, np.where(keep, dx_new, last_dx), np.where(keep, new_x, xy)


def smooth_sequence(keypoints: np.ndarray, stamps: np.ndarray | None = None, *, fps: float = 30.0,
                    params: FilterParams | None = None) -> np.ndarray:
    """A recording (n, 25, 3) filtered forwards and backwards (zero phase), missing joints kept.

    The two passes run as one pair of :class:`OneEuroFilter` would, frame by frame (the same
    numbers), with what does not depend on the filtered positions — time steps, the speed's
    smoothing factors, the joints seen and back — worked out for the whole recording first."""
    return smooth_sequences([keypoints], [stamps], fps=fps, params=params)[0]


def smooth_sequences(keypoints: list[np.ndarray], stamps: list[np.ndarray | None], *, fps: float = 30.0,
                     params: FilterParams | None = None) -> list[np.ndarray]:
    """:func:`smooth_sequence` of each recording (n_i, 25, 3) stamped ``stamps[i]``, the passes of
    all of them run together, a frame of each a step (the live service's reps that end in one
    round). Element by element, so each gets the numbers it gets alone; a shorter recording's
    passes are padded after their last frame, which no filter looks back from."""
    p = (params or FilterParams()).check()
    seqs = [np.asarray(kp, dtype=np.float64) for kp in keypoints]
    out = [kp.copy() for kp in seqs]
    rows = [i for i, kp in enumerate(seqs) if len(kp) >= 2]  # a frame alone is taken as it is
    if not rows:
        return out
    n, m = max(len(seqs[i]) for i in rows), len(rows)
    pair = np.empty((n, m, 2, N_JOINTS, 3))  # frame i of each: forwards, and n_j - 1 - i backwards
    step = np.full((n - 1, m, 2), 1.0 / fps)
    for j, i in enumerate(rows):
        kp, k = seqs[i], len(seqs[i])
        t = frame_times(stamps[i], k, fps)
        pair[:k, j, 0], pair[:k, j, 1], pair[k:, j] = kp, kp[::-1], kp[-1]
        step[:k - 1, j] = np.diff(np.stack((t, -t[::-1]), axis=1), axis=0)
    # OneEuroFilter._tick of both passes: the stamps' advance when it is in (0, 1] s, else a frame
    dt = np.where((step > 0.0) & (step <= 1.0), step, 1.0 / fps).reshape(n - 1, 2 * m, 1, 1)
    a_d = _alpha(p.d_cutoff_hz, dt)
    pair = pair.reshape(n, 2 * m, N_JOINTS, 3)
    present = pair[..., 2] > 0
    fresh = present[1:] & ~present[:-1]
    xs = np.empty((n, 2 * m, N_JOINTS, 2))
    x, dx = pair[0, :, :, :2].copy(), np.zeros((2 * m, N_JOINTS, 2))
    xs[0] = x
    for i in range(1, n):
        x, dx, xs[i] = _step(x, dx, pair[i, :, :, :2], present[i], fresh[i - 1], dt[i - 1], a_d[i - 1], p)
    for j, i in enumerate(rows):
        k = len(seqs[i])
        out[i][..., :2] = 0.5 * (xs[:k, 2 * j] + xs[k - 1::-1, 2 * j + 1])
    return out


def frame_times(stamps: np.ndarray | None, n: int, fps: float = 30.0) -> np.ndarray:
    """Seconds of each frame from the first: the stamps when they increase, else one frame at ``fps``."""
    if stamps is not None:
        t = np.asarray(stamps, dtype=np.float64)
        if t.shape == (n,) and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0):
            return t - t[0]
    return np.arange(n, dtype=np.float64) / fps


def noise_floor(standing: np.ndarray) -> np.ndarray:
    """Per-joint wobble (25,) px of standing frames (k, 25, 3): the RMS distance from their median.

    NaN for a joint seen in fewer than 3 of the frames. The median, not the mean, so that one
    frame where the estimator jumped does not set the floor.
    """
    frames = np.asarray(standing, dtype=np.float64)
    if frames.ndim != 3 or len(frames) == 0:
        return np.full(N_JOINTS, np.nan)
    present = frames[..., 2] > 0
    xy = np.where(present[..., None], frames[..., :2], np.nan)
    # np.median where a joint is seen in every frame (the same value as nanmedian's, at a fraction
    # of its cost on small arrays), nanmedian for the joints missing in some
    centre = np.median(xy, axis=0)
    gaps = ~present.all(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: NaN, handled below
        if gaps.any():
            centre[gaps] = np.nanmedian(xy[:, gaps], axis=0)
        # np.linalg.norm's arithmetic, squared, and np.nanmean's, without their wrappers (which took
        # 60 of the 130 us of a 40-frame run; live, this runs at every rep's start): the same numbers
        d = xy - centre
        dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
        dist *= dist
        seen = ~np.isnan(dist)
        rms = np.sqrt(np.where(seen, dist, 0.0).sum(axis=0) / seen.sum(axis=0))
    return np.where(present.sum(axis=0) >= 3, rms, np.nan)


def pooled_noise_floor(keypoints: np.ndarray, mask: np.ndarray, min_frames: int = 3) -> np.ndarray:
    """:func:`noise_floor` over every run of consecutive frames in ``mask`` (n,), pooled (25,).

    Each run is measured from its own median, so a person who settles a little differently after
    a rep does not count as wobble; runs shorter than ``min_frames`` are left out.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], np.asarray(mask, int), [0]))))
    total, count = np.zeros(N_JOINTS), np.zeros(N_JOINTS)
    for start, end in zip(edges[::2], edges[1::2]):
        if end - start < min_frames:
            continue
        floor = noise_floor(kp[start:end])
        seen = ~np.isnan(floor)
        total[seen] += floor[seen] ** 2 * (end - start)
        count[seen] += end - start
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt(total / np.maximum(count, 1)), np.nan)
