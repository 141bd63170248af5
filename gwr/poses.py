"""Pose-sequence utilities: drop unreliable joints, fill missing ones, resample in time, mirror."""
from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from gwr.body25 import JOINTS, MIRROR, N_JOINTS
from gwr.positioning import body_axis_x

logger = logging.getLogger(__name__)


def drop_unreliable(keypoints: np.ndarray, min_confidence: float) -> np.ndarray:
    """Joints reported below ``min_confidence`` set to missing (``0, 0, 0``); a new array.

    A pose estimator's low-confidence joints are its guesses: OpenPose's flickering limbs and the
    background parts it hangs on a body come at 0.05-0.3, often tens of pixels off. Used as seen,
    a few of them in some frames drag the standing pose, the phase and the wobble floor, and turn
    a person's correct joints red; taken as missing they are filled or ignored as any missing joint.

    Parameters
    ----------
    keypoints : ndarray of shape (..., 25, 3)
    min_confidence : float, a joint with ``0 < c < min_confidence`` is dropped
    """
    out = np.array(keypoints, dtype=np.float64)
    c = out[..., 2]
    if not c.size or c.min() >= min_confidence:  # the usual live pose: every joint confident
        return out
    out[(c > 0) & (c < min_confidence)] = 0.0
    return out


def fill_missing(keypoints: np.ndarray, *, times: Sequence[float] | None = None) -> np.ndarray:
    """Fill missing joints (c == 0) for training by linear interpolation in time.

    Each joint's x, y and c are interpolated between the nearest frames where that joint is
    present and held at the first/last present value at the ends; so a filled joint looks present.
    ``times`` are the frames' time stamps (e.g. ``PoseSequence.frames``), by default 0..n-1.
    A joint never present stays 0 and is named in one log line. Returns a new array.

    Parameters
    ----------
    keypoints : ndarray of shape (n_frames, 25, 3)
    times : sequence of float of length n_frames, increasing, default=None
    """
    arr = np.array(keypoints, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (N_JOINTS, 3):
        raise ValueError(f"keypoints have shape {arr.shape}, expected (n_frames, {N_JOINTS}, 3)")
    t = np.arange(len(arr), dtype=np.float64) if times is None else np.asarray(times, dtype=np.float64)
    if t.shape != (len(arr),) or (len(t) > 1 and not (np.diff(t) > 0).all()):
        raise ValueError(f"times must be {len(arr)} increasing values, got shape {t.shape}")
    never: list[str] = []
    for j in range(N_JOINTS):
        present = arr[:, j, 2] > 0
        if present.all():
            continue
        if not present.any():
            never.append(JOINTS[j])
            continue
        for k in range(3):
            arr[~present, j, k] = np.interp(t[~present], t[present], arr[present, j, k])
    if never:
        logger.warning("fill_missing: joints never present, left at 0: %s", ", ".join(never))
    return arr


def resample(poses: np.ndarray, n_steps: int) -> np.ndarray:
    """Linearly resample a sequence (n_frames, 25, D) in time to ``n_steps`` frames."""
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    if n == n_steps:
        return poses.copy()
    src = np.linspace(0.0, n - 1.0, n_steps)
    lo = np.floor(src).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    w = (src - lo)[:, None, None]
    return (1.0 - w) * poses[lo] + w * poses[hi]


def mirror_image(poses: np.ndarray) -> np.ndarray:
    """A sequence of poses (n, 25, 2|3) as seen in a mirror standing where the first one stands.

    Left and right joints swap labels and x is reflected about the first pose's vertical body axis
    (:func:`gwr.positioning.body_axis_x`), so the mirror image stands in the same place. A symmetric
    exercise done by a person turned the other way, or filmed by a phone's front camera, follows the
    mirror image of the expert's trajectory as it would the trajectory. A missing joint stays missing.
    """
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1] != N_JOINTS or arr.shape[2] not in (2, 3):
        raise ValueError(f"poses have shape {arr.shape}, expected (n, {N_JOINTS}, 2 or 3)")
    first = arr[0] if arr.shape[2] == 3 else np.concatenate((arr[0], np.ones((N_JOINTS, 1))), axis=1)
    about = body_axis_x(first)
    out = arr[:, MIRROR].copy()
    if about is None:  # nobody in the first pose: nothing to reflect about
        return out
    seen = out[..., 2] > 0 if arr.shape[2] == 3 else np.ones(out.shape[:2], bool)
    out[..., 0] = np.where(seen, 2.0 * about - out[..., 0], out[..., 0])
    return out
