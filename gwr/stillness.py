"""Standing still: when a person's standing pose can be taken (Algorithm 2's first frame).

Selecting on the first frame a person is seen takes someone still walking into place as their
standing pose: their rep then never "returns to standing". The standing pose is therefore taken
once the person stands still: ``frames`` + 1 consecutive usable frames whose mean joint speed
(:func:`joint_speed`) is below ``px_per_frame`` — a speed per frame of the reference rate, 30 fps,
so that a camera delivering 10 frames a second is held to the same speed in pixels a second
(45 px/s by default; walking in at 3 m is about 120). The pose is the per-joint median of those
frames, which a single frame's wobble does not move.
"""
from __future__ import annotations

from collections import deque

import numpy as np

STILL_FRAMES = 5  # frame-to-frame steps a person must stand still over (6 frames, 0.2 s at 30 fps)
MIN_STILL_FRAMES = 3  # below 30 fps the window spans STILL_FRAMES / 30 s, in at least this many frames
STILL_PX_PER_FRAME = 1.5  # mean joint speed below which they stand still, px per 1/30 s
REFERENCE_FPS = 30.0


def joint_speed(frames: np.ndarray, stamps: np.ndarray | None = None) -> float:
    """Mean joint speed in px per 1/30 s over consecutive frames (k + 1, 25, 2|3), k ≥ 1.

    Per joint present in every frame, the least-squares slope of x and of y over the frames'
    times (``stamps`` in seconds, else one frame per 1/30 s); the norm of that velocity, averaged
    over the joints (inf when no joint is present throughout). A slope rather than frame
    differences: an estimator's jitter of σ px adds about 1.8σ to every frame difference but
    only about 0.3σ to the slope over 6 frames.
    """
    frames = np.asarray(frames, dtype=np.float64)
    if len(frames) < 2:
        return float("inf")
    return float(joint_speeds(frames[None], None if stamps is None else np.asarray(stamps, dtype=np.float64)[None])[0])


def joint_speeds(frames: np.ndarray, stamps: np.ndarray | None = None) -> np.ndarray:
    """:func:`joint_speed` of each window (m, k + 1, 25, 2|3) stamped ``stamps`` (m, k + 1): (m,).

    Row by row (each row's sums along its own last axis), so a window's speed does not depend
    on the others'.
    """
    m, n = frames.shape[:2]
    present = frames[..., 2].min(axis=1) > 0 if frames.shape[-1] == 3 else np.ones((m, frames.shape[2]), bool)
    t = np.broadcast_to(np.arange(n, dtype=np.float64), (m, n))
    if stamps is not None:
        s = stamps * REFERENCE_FPS
        ok = np.isfinite(s).all(axis=1) & (np.diff(s, axis=1) > 0).all(axis=1)
        t = np.where(ok[:, None], s, t)
    t = t - t.mean(axis=1, keepdims=True)
    xy = np.ascontiguousarray(frames[..., :2].transpose(0, 2, 3, 1))  # (m, 25, 2, k + 1)
    velocity = (xy * t[:, None, None, :]).sum(axis=3) / (t * t).sum(axis=1)[:, None, None]
    speed = np.sqrt((velocity * velocity).sum(axis=2))  # (m, 25)
    count = present.sum(axis=1)
    with np.errstate(invalid="ignore"):
        mean = np.where(present, speed, 0.0).sum(axis=1) / count
    return np.where(count > 0, mean, np.inf)


def standing_pose(frames: np.ndarray) -> np.ndarray:
    """Per-joint median of still frames (k, 25, 3): the standing pose, confidence the minimum."""
    frames = np.asarray(frames, dtype=np.float64)
    out = np.median(frames, axis=0)
    out[:, 2] = frames[..., 2].min(axis=0)
    return out


class StillnessGate:
    """Says when a person has stood still long enough to take their standing pose.

    Fed one frame at a time; ``update`` is True on the frame that completes ``frames`` + 1
    consecutive usable frames slower than ``px_per_frame``; :attr:`window` then holds them. An
    unusable frame (None) starts the count again. ``frames=0``: the first usable frame.

    Parameters
    ----------
    frames : int, default=STILL_FRAMES
    px_per_frame : float, default=STILL_PX_PER_FRAME
    """

    def __init__(self, frames: int = STILL_FRAMES, px_per_frame: float = STILL_PX_PER_FRAME) -> None:
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
            raise ValueError(f"still_frames={frames!r} must be an integer >= 0")
        if not (isinstance(px_per_frame, (int, float)) and np.isfinite(px_per_frame) and px_per_frame > 0):
            raise ValueError(f"still_px_per_frame={px_per_frame!r} must be a finite number > 0")
        self.frames, self.px_per_frame = frames, float(px_per_frame)
        self._window: deque[np.ndarray] = deque(maxlen=frames + 1)
        self._stamps: deque[float | None] = deque(maxlen=frames + 1)
        self.speed = float("inf")  # of the last full window measured

    def reset(self) -> None:
        self._window.clear()
        self._stamps.clear()
        self.speed = float("inf")

    @property
    def window(self) -> np.ndarray:
        """The frames of the current window (k, 25, 3)."""
        return np.stack(self._window)

    @property
    def frame_s(self) -> float:
        """Seconds per frame of the current window by its stamps (1/30 s where they are no clock)."""
        stamps = list(self._stamps)
        if len(stamps) >= 2 and None not in stamps and stamps[-1] > stamps[0]:
            return (stamps[-1] - stamps[0]) / (len(stamps) - 1)
        return 1.0 / REFERENCE_FPS

    def update(self, keypoints: np.ndarray | None, stamp: float | None = None) -> bool:
        """Take the next frame (25, 2|3), None when unusable; True when the person stands still."""
        return update_many([self], [keypoints], [stamp])[0]

    def _take(self, keypoints: np.ndarray | None, stamp: float | None) -> bool:
        """Add a frame; True when the window is full and its speed is to be measured."""
        if keypoints is None:
            self.reset()
            return False
        self._window.append(np.asarray(keypoints, dtype=np.float64))
        self._stamps.append(stamp)
        if self.frames <= 0:
            return False
        if len(self._window) > self.frames:
            return True
        # a slower camera: fewer frames covering the same time, the window's latest ones
        span_s = self.frames / REFERENCE_FPS
        stamps = self._stamps
        if len(stamps) < MIN_STILL_FRAMES or None in stamps or not stamps[-1] - stamps[0] >= span_s:
            return False
        while len(stamps) > MIN_STILL_FRAMES and stamps[-1] - stamps[1] >= span_s:
            self._window.popleft()
            stamps.popleft()
        return True


def update_many(gates: list[StillnessGate], keypoints: list[np.ndarray | None],
                stamps: list[float | None], measure: list[bool] | None = None) -> list[bool]:
    """Each gate's :meth:`StillnessGate.update` with its frame (distinct gates); the speeds of the
    full windows measured at once, grouped by window length. ``measure``: False for a gate whose
    verdict on this frame is not wanted (its window takes the frame; its speed is not measured,
    the verdict is False)."""
    full = [i for i, (g, k, s) in enumerate(zip(gates, keypoints, stamps))
            if g._take(k, s) and (measure is None or measure[i])]
    out = [g.frames == 0 and k is not None for g, k in zip(gates, keypoints)]
    groups: dict[tuple[int, int], list[int]] = {}
    for i in full:
        groups.setdefault((len(gates[i]._window), gates[i]._window[0].shape[-1]), []).append(i)
    for rows in groups.values():
        frames = np.array([list(gates[i]._window) for i in rows])
        stamped = [i for i in rows if None not in gates[i]._stamps]
        t = np.array([list(gates[i]._stamps) if None not in gates[i]._stamps else [np.nan] * len(gates[i]._stamps)
                      for i in rows], dtype=np.float64) if stamped else None
        speeds = joint_speeds(frames, t)
        for i, speed in zip(rows, speeds):
            gates[i].speed = float(speed)
            out[i] = gates[i].speed < gates[i].px_per_frame
    return out


def window_speeds(keypoints: np.ndarray, stamps: np.ndarray | None = None,
                  frames: int = STILL_FRAMES) -> np.ndarray:
    """:func:`joint_speed` of every window of ``frames`` + 1 consecutive frames of a recording
    (n, 25, 3), vectorised: shape (n - frames,), window ``i`` ending on frame ``i + frames``."""
    kp = np.asarray(keypoints, dtype=np.float64)
    k = frames + 1
    n = len(kp)
    if n < k or k < 2:
        return np.full(max(n - frames, 0), np.inf)
    t = np.arange(n, dtype=np.float64)
    if stamps is not None:
        s = np.asarray(stamps, dtype=np.float64) * REFERENCE_FPS
        if s.shape == t.shape and np.all(np.isfinite(s)) and np.all(np.diff(s) > 0):
            t = s
    tw = np.lib.stride_tricks.sliding_window_view(t, k)  # (m, k)
    tw = tw - tw.mean(axis=1, keepdims=True)
    xy = np.lib.stride_tricks.sliding_window_view(kp[..., :2], k, axis=0)  # (m, 25, 2, k)
    velocity = np.einsum("mk,mjck->mjc", tw, xy) / np.einsum("mk,mk->m", tw, tw)[:, None, None]
    present = np.lib.stride_tricks.sliding_window_view(kp[..., 2] > 0, k, axis=0).all(axis=-1)  # (m, 25)
    speed = np.linalg.norm(velocity, axis=-1)
    count = present.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (speed * present).sum(axis=1) / np.maximum(count, 1), np.inf)


def still_windows(keypoints: np.ndarray, stamps: np.ndarray | None = None, usable: np.ndarray | None = None,
                  frames: int = STILL_FRAMES, px_per_frame: float = STILL_PX_PER_FRAME) -> list[tuple[int, np.ndarray]]:
    """Every run of still frames in a recording (n, 25, 3): (index of the frame that completed its
    first window, standing pose of that window), in order, as :class:`StillnessGate` fed frame by
    frame would find them. ``usable`` (n,) marks the frames with a person in view (default: all)."""
    kp = np.asarray(keypoints, dtype=np.float64)
    n, k = len(kp), frames + 1
    ok = np.ones(n, bool) if usable is None else np.asarray(usable, bool)
    if frames == 0:
        still = ok.copy()
    else:
        speeds = window_speeds(kp, stamps, frames)
        whole = np.lib.stride_tricks.sliding_window_view(ok, k).all(axis=1) if n >= k else np.zeros(0, bool)
        still = np.zeros(n, bool)
        still[frames:] = (speeds < px_per_frame) & whole
    starts = np.flatnonzero(still & ~np.concatenate(([False], still[:-1])))
    return [(int(i), standing_pose(kp[i - frames:i + 1])) for i in starts]


def still_mask(keypoints: np.ndarray, stamps: np.ndarray | None = None, frames: int = STILL_FRAMES,
               px_per_frame: float = STILL_PX_PER_FRAME) -> np.ndarray:
    """Frames (n,) inside some window of ``frames`` + 1 consecutive frames slower than ``px_per_frame``."""
    kp = np.asarray(keypoints, dtype=np.float64)
    n, k = len(kp), frames + 1
    out = np.zeros(n, bool)
    for i in np.flatnonzero(window_speeds(kp, stamps, frames) < px_per_frame):
        out[i:i + k] = True
    return out
