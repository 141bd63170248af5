"""A person who goes deeper than the trajectory's deepest step: judged against its bottom continued.

The trajectory is one rep of one person. Someone who squats a few centimetres deeper than it with
the same form passes its deepest step: the phase holds there, and every joint above the hips sits
lower than its bottom pose. Not only by the extra drop of the hips: folding further forward, seen
from the front, the shoulders drop more than the hips and the hands more again (the expert's own
way down, over its last stretch, moves a wrist 2.4-2.5 px per px of hip drop; UI-PRMD subject 6,
whose reps 2-3 go 5 px deeper than rep 1, had 3-4 arm joints red at the bottom for it).

The bottom is therefore continued the way the trajectory reaches it: over the steps where its hips
are past ``BOTTOM_SHARE`` of their drop (down and up), each joint's position is fitted against the
hips' depth (least squares, both relative to the feet, which do not move). A frame whose hips are
deeper than the trajectory's deepest is compared, joint by joint, with the nearest of the
trajectory as it is and the trajectory moved on by that slope times half and all of the extra
depth (``CONTINUED``: another body folds less or more than the expert's), the extra depth counted
up to ``DEEPER_SHARE`` of the hips' drop (a little deeper is no error; beyond it, the rest
shows). No joint is further from these than from the trajectory itself. An arm held differently
is off the slope and stays red; a trajectory whose hips hardly move (``MIN_DROP_SHARE`` of its
height) has no bottom to continue.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from gwr.body25 import FEET, INDEX
from gwr.params import GWRParams

BOTTOM_SHARE = 0.7  # the stretch of the hips' drop the slopes are fitted over: from here to the bottom
DEEPER_SHARE = 0.25  # of the trajectory's hip drop: how much deeper than its bottom is continued
MIN_DROP_SHARE = 0.05  # of the trajectory's body height: hips that drop less have no bottom to continue
CONTINUED = (0.5, 1.0)  # shares of the way to the person's depth the bottom is also continued
_HIP = INDEX["MidHip"]
_FEET = list(FEET)
_LOWER = [_HIP, *_FEET]


class Bottom:
    """A trajectory's bottom continued (module docstring), for frames deeper than it."""

    def __init__(self, expected: np.ndarray) -> None:
        poses = np.asarray(expected, dtype=np.float64)[..., :2]
        feet = poses[:, _FEET].sum(axis=1) / len(_FEET)  # (T, 2): the feet do not move
        hips = poses[:, _HIP] - feet
        hips -= hips[0]
        away = np.hypot(hips[:, 0], hips[:, 1])
        deepest = int(np.argmax(away))
        drop = float(away[deepest])
        self.slope = np.zeros(poses.shape[1:])  # (25, 2): each joint's move per px of extra depth
        self.direction = hips[deepest] / drop if drop > 0 else np.array([0.0, 1.0])
        self.drop_px, self.deepest_px = drop, np.inf
        self._most_px = DEEPER_SHARE * drop
        if not drop > MIN_DROP_SHARE * float(poses[0, :, 1].max() - poses[0, :, 1].min()):
            return
        depth = hips @ self.direction  # (T,) px down the hips' way
        near = np.flatnonzero(depth >= BOTTOM_SHARE * drop)
        d = depth[near] - depth[near].sum() / len(near)
        if not float(d @ d) > 0:
            return
        # least squares of each joint (from the feet) on the depth: the mean of d is 0, so the joints' is not needed
        self.slope = np.einsum("t,tjc->jc", d, poses[near] - feet[near, None]) / float(d @ d)
        self.deepest_px = float(depth[deepest]) + float((poses[0, _HIP] - feet[0]) @ self.direction)

    @property
    def _continues(self) -> bool:
        """Whether the bottom is continued at all (a trajectory whose hips drop)."""
        return math.isfinite(self.deepest_px)

    def extra(self, observed: np.ndarray) -> np.ndarray:
        """How much deeper (n,) px than the trajectory's bottom the hips of frames (n, 25, 2|3),
        scaled to its body height, are: 0 where not (or unseen), at most ``DEEPER_SHARE`` of its drop."""
        obs = np.asarray(observed, dtype=np.float64)
        if not self._continues:
            return np.zeros(len(obs))
        down = obs[..., :2] @ self.direction  # (n, 25) each joint's place along the hips' way down
        if obs.shape[-1] == 2 or obs[:, _LOWER, 2].min() > 0:  # the hips and every foot point seen
            extra = down[:, _HIP] - down[:, _FEET].sum(axis=1) / len(_FEET) - self.deepest_px
            return np.clip(extra, 0.0, self._most_px)
        seen = obs[..., 2] > 0
        count = seen[:, _FEET].sum(axis=1)
        extra = down[:, _HIP] - np.where(seen[:, _FEET], down[:, _FEET], 0.0).sum(axis=1) / np.maximum(count, 1)
        return np.where(seen[:, _HIP] & (count >= 2), np.clip(extra - self.deepest_px, 0.0, self._most_px), 0.0)

    def continued(self, poses: np.ndarray, extra: np.ndarray) -> np.ndarray:
        """The trajectory's poses (k, n, 25, 2) for frames ``extra`` (n,) px deeper, continued
        each ``CONTINUED`` share of the way: (len(CONTINUED) * k, n, 25, 2)."""
        moves = extra[:, None, None] * self.slope
        return np.concatenate([poses + share * moves for share in CONTINUED])


def least_errors(scorer: Callable[..., np.ndarray], observed: np.ndarray, poses: np.ndarray, bottom: Bottom,
                 params: GWRParams, roll: float | np.ndarray) -> np.ndarray:
    """Per-joint errors (n, 25) of frames (n, 25, 3) against the nearest of their candidate poses
    (k, n, 25, 2) of a trajectory (``scorer``: :func:`gwr.feedback.joint_errors`; ``roll`` one or
    one a frame), and for the frames deeper than its ``bottom`` of those continued to their depth."""
    k, n = poses.shape[:2]
    rolls = np.broadcast_to(np.asarray(roll, dtype=np.float64), (n,))
    errors = scorer(np.concatenate([observed] * k), poses.reshape(-1, *poses.shape[2:]), params,
                    roll=np.concatenate([rolls] * k))
    least = np.fmin.reduce(errors.reshape(k, n, -1), axis=0)
    deep, nearer = deeper_errors(scorer, observed, poses, bottom, params, rolls)
    if deep.size:
        least[deep] = np.fmin(least[deep], nearer)
    return least


def deeper_errors(scorer: Callable[..., np.ndarray], observed: np.ndarray, poses: np.ndarray, bottom: Bottom,
                  params: GWRParams, roll: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The frames (indices) of ``observed`` (n, 25, 3) deeper than ``bottom``, and their least
    errors (d, 25) against their candidate poses (k, n, 25, 2) continued to their depth (none:
    empty); ``roll`` (n,). The live feedback adds these to the errors it already has."""
    extra = bottom.extra(observed)
    deep = np.flatnonzero(extra)
    if not deep.size:
        return deep, np.zeros((0, observed.shape[1]))
    more = bottom.continued(poses[:, deep], extra[deep])  # (m, d, 25, 2)
    m = len(more)
    errors = scorer(np.concatenate([observed[deep]] * m), more.reshape(-1, *poses.shape[2:]), params,
                    roll=np.concatenate([roll[deep]] * m))
    return deep, np.fmin.reduce(errors.reshape(m, deep.size, -1), axis=0)


__all__ = ["BOTTOM_SHARE", "CONTINUED", "DEEPER_SHARE", "MIN_DROP_SHARE", "Bottom", "deeper_errors", "least_errors"]
