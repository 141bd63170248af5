"""How far apart two repetitions of an exercise are: matched frame to frame by dynamic time warping
of their body parts' displacements, each joint's spread in pixels (what ``coach record`` judges a
demonstration's reps by, :mod:`gwr.demonstration`)."""
from __future__ import annotations

import warnings

import numpy as np

from gwr.feedback import joint_errors
from gwr.params import GWRParams
from gwr.parts import part_displacement
from gwr.verdict import FLAG_FRACTION


def dtw_path(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dynamic time warping of two complete reps: the matched (i, j) frame pairs (k, 2), in order.

    ``a`` (m, J, 2) and ``b`` (n, J, 2) are part displacements (NaN where unseen), each from its
    own rep's first frame; the cost of a pair is the mean distance of the joints seen in both.
    Both reps are traversed whole, start to start and end to end, so the way down of one can
    only meet the way down of the other (a squat passes through the same poses down and up).
    """
    diff = a[:, None] - b[None]
    dist = np.linalg.norm(diff, axis=-1)  # (m, n, J)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cost = np.nan_to_num(np.nanmean(dist, axis=-1), nan=0.0)
    m, n = cost.shape
    acc = np.full((m + 1, n + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, m + 1):  # one row at a time: the within-row recursion is a running minimum
        diag = np.minimum(acc[i - 1, :-1], acc[i - 1, 1:]) + cost[i - 1]
        row = acc[i]
        for j in range(1, n + 1):
            row[j] = min(diag[j - 1], row[j - 1] + cost[i - 1, j - 1])
    path, i, j = [], m, n
    while i > 0 and j > 0:
        path.append((i - 1, j - 1))
        step = int(np.argmin((acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])))
        i, j = (i - 1, j - 1) if step == 0 else (i - 1, j) if step == 1 else (i, j - 1)
    return np.array(path[::-1])


def at_steps(path: np.ndarray, other: np.ndarray, n_steps: int) -> np.ndarray:
    """The poses of ``other`` (n, 25, D) matched to each of the reference's ``n_steps`` steps by
    ``path`` (mean of the frames a step was matched with)."""
    total = np.zeros((n_steps,) + other.shape[1:])
    np.add.at(total, path[:, 0], other[path[:, 1]])
    count = np.bincount(path[:, 0], minlength=n_steps).astype(np.float64)
    return total / count.reshape((-1,) + (1,) * (other.ndim - 1))


def spread(reference: np.ndarray, other: np.ndarray, gwr: GWRParams) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint spread (25,) px of rep ``other`` (n, 25, 3) from rep ``reference`` (m, 25, 3)
    (as :mod:`gwr.demonstration` defines it), and the DTW path that matched them (:func:`dtw_path`)."""
    path = dtw_path(part_displacement(reference, reference[0]), part_displacement(other, other[0]))
    steps = at_steps(path, other[..., :2], len(reference))
    observed = np.concatenate((steps, np.ones(steps.shape[:-1] + (1,))), axis=-1)
    errors = joint_errors(observed, reference[..., :2], gwr)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanquantile(errors, 1.0 - FLAG_FRACTION, axis=0), path
