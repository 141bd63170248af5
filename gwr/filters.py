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
    tau = 1.0 / (2.0 * math.pi * np.asarray(cutoff_hz))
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
    kp = out[rows] if len(rows) < len(filters) else out
    group = [filters[i] for i in rows]
    xy = kp[:, :, :2]
    present = kp[:, :, 2] > 0
    dt = np.array([dts[i] for i in rows])[:, None, None]
    last_x = stack_rows([f._x for f in group])
    last_dx = stack_rows([f._dx for f in group])
    # a joint back after missing restarts where it is now (its raw speed is then 0)
    fresh = (present & ~stack_rows([f._seen for f in group]))[..., None]
    x = np.where(fresh, xy, last_x)
    dx = np.where(fresh, 0.0, last_dx)
    dx_new = dx + _alpha(p.d_cutoff_hz, dt) * ((xy - x) / dt - dx)
    speed = np.sqrt((dx_new * dx_new).sum(axis=2))
    a = _alpha(p.min_cutoff_hz + p.beta * speed, dt[:, :, 0])[..., None]
    keep = present[..., None]
    new_x = np.where(keep, x + a * (xy - x), last_x)
    new_dx = np.where(keep, dx_new, last_dx)
    for k, f in enumerate(group):
        f._x, f._dx, f._seen = new_x[k], new_dx[k], present[k]
    out[rows, :, :2] = np.where(keep, new_x, xy)
    return out


def smooth_sequence(keypoints: np.ndarray, stamps: np.ndarray | None = None, *, fps: float = 30.0,
                    params: FilterParams | None = None) -> np.ndarray:
    """A recording (n, 25, 3) filtered forwards and backwards (zero phase), missing joints kept."""
    kp = np.asarray(keypoints, dtype=np.float64)
    t = frame_times(stamps, len(kp), fps)
    pair = [OneEuroFilter(params, fps), OneEuroFilter(params, fps)]  # forwards, backwards: one call a step
    steps = [filter_many(pair, np.stack((kp[i], kp[-1 - i])), [t[i], -t[-1 - i]]) for i in range(len(kp))]
    fw = np.stack([s[0] for s in steps]) if len(kp) else kp.copy()
    bw = np.stack([s[1] for s in steps])[::-1] if len(kp) else kp.copy()
    out = kp.copy()
    out[..., :2] = 0.5 * (fw[..., :2] + bw[..., :2])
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
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: NaN, handled below
        centre = np.nanmedian(xy, axis=0)
        dist = np.linalg.norm(xy - centre, axis=-1)
        rms = np.sqrt(np.nanmean(dist ** 2, axis=0))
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
