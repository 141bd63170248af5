"""A user's baseline performance as one pose per trajectory step (Algorithm 2's input).

Algorithm 2 grows one subnode per trajectory step from the new user's pose *at that step*. A
person's baseline never has the expert's timing, and it comes with standing before and after,
sometimes several reps: resampling the whole recording to the trajectory's length would give
step ``j`` a pose of another phase. The baseline is instead aligned to the parent trajectory by
the phase tracker (:func:`gwr.phase.align`); its best rep (the complete rep whose path costs
least) is read off at the time the path passes each step (poses interpolated between frames,
so a camera delivering 10 frames a second still gives every step a pose), and the steps
before and after the rep are the person's own standing pose.

The person's standing is their own: their tallest, stillest frames before their best rep
(:func:`own_standing`), not the frames most like another body's standing (a subject's start of
the descent can look more like another subject's standing than their own standing does). Where
the path holds a step while the person moves on (a bottom deeper or longer than the
expert's), the hold's frames are spread over the steps either side (:func:`spread_holds`): one
subnode cannot stand for a pose that moves 14-19 px while the path holds.
"""
from __future__ import annotations

import numpy as np

from gwr.feedback import body_heights
from gwr.params import GWRParams
from gwr.phase import Alignment, interpolate
from gwr.reps import RepSpan
from gwr.stillness import STILL_FRAMES, STILL_PX_PER_FRAME, standing_pose, window_speeds

EXTEND_S = 1.0
HOLD_POSE_FACTOR = 2.0  # a hold the person moves more than this many d_t,pose in is spread (spread_holds)
HOLD_PX = HOLD_POSE_FACTOR * GWRParams().d_pose_px
STANDING_HEIGHT_SLACK = 0.03  # still frames this much shorter than the tallest still ones are not standing


class NoRepError(ValueError):
    """A recording in which no complete rep was found."""


def best_rep(alignment: Alignment) -> RepSpan:
    """The complete rep of ``alignment`` whose path costs least per frame."""
    if not alignment.reps:
        raise NoRepError("no complete rep found (the person must leave standing, go through the "
                         "exercise and come back to standing)")
    return min(alignment.reps, key=lambda r: float(np.mean(alignment.cost[r.start_frame:r.end_frame + 1])))


def own_standing(alignment: Alignment, rep: RepSpan, keypoints: np.ndarray, times: np.ndarray,
                 usable: np.ndarray) -> tuple[int, np.ndarray] | None:
    """The person's own standing before ``rep`` of ``alignment``: (the frame that completes its
    still window, the pose (25, 3)), or None when they were never still before it.

    Of the windows of ``STILL_FRAMES`` + 1 still frames (:func:`gwr.stillness.window_speeds`)
    between the previous rep's end and this rep's start where the person is about as tall as they
    are at most (``STANDING_HEIGHT_SLACK``, the median of a window's heights), the stillest. A
    person is tallest standing: a pause at the bottom is far shorter; and stillest then: the slow
    start of a descent (arms rising first change little of the height) and the end of the way up
    are still by the gate's measure, but move. Neither the first still frames (the end of a
    previous rep's way up) nor those most like another body's standing.
    """
    first = max([r.end_frame + 1 for r in alignment.reps if r.end_frame < rep.start_frame], default=0)
    seg = slice(first, rep.start_frame)
    kp, ok = np.asarray(keypoints, dtype=np.float64)[seg], np.asarray(usable, bool)[seg]
    k = STILL_FRAMES + 1
    if len(kp) < k:
        return None
    speeds = window_speeds(kp, np.asarray(times, dtype=np.float64)[seg])
    still = (speeds < STILL_PX_PER_FRAME) & np.lib.stride_tricks.sliding_window_view(ok, k).all(axis=1)
    if not still.any():
        return None
    heights = np.median(np.lib.stride_tricks.sliding_window_view(body_heights(kp), k), axis=1)
    tall = still & (heights >= (1.0 - STANDING_HEIGHT_SLACK) * heights[still].max())
    at = int(np.argmin(np.where(tall, speeds, np.inf)))
    return first + at + STILL_FRAMES, standing_pose(kp[at:at + k])


def spread_holds(path: np.ndarray, poses: np.ndarray, hold_px: float) -> np.ndarray:
    """A non-decreasing path of phases (n,) of ``poses`` (n, 25, 2) made strictly increasing.

    Where the path holds a step over frames in which the person moves more than ``hold_px`` (a
    joint that far from where it was on the hold's first frame), the step is placed at the
    middle of the hold and its frames are spread linearly over the steps either side: one
    subnode cannot stand for them all. Other holds (a pause, a step the person stays near) keep
    the step at their first frame; the holds at the two ends (the standing before and after) stay.
    """
    path = np.asarray(path, dtype=np.float64)
    n = len(path)
    frames = np.arange(n, dtype=np.float64)
    if n > 2:
        starts = np.concatenate(([0], np.flatnonzero(np.diff(path) > 0) + 1))
        ends = np.concatenate((starts[1:] - 1, [n - 1]))
        run = np.repeat(np.arange(len(starts)), ends - starts + 1)
        moved = np.linalg.norm(poses - poses[starts[run]], axis=-1).max(axis=-1)  # (n,)
        spread = np.maximum.reduceat(moved, starts) > hold_px
        spread[[0, -1]] = False
        if spread.any():
            kept = ~spread[run]
            at = np.concatenate((frames[kept], 0.5 * (starts[spread] + ends[spread])))
            value = np.concatenate((path[kept], path[starts[spread]]))
            order = np.argsort(at, kind="stable")
            path = np.interp(frames, at[order], value[order])
    return path + 1e-9 * frames  # strictly increasing where the path holds


def steps_from_rep(alignment: Alignment, rep: RepSpan, poses: np.ndarray, times: np.ndarray,
                   standing: np.ndarray, parent: np.ndarray, scale: float = 1.0,
                   hold_px: float = HOLD_PX) -> np.ndarray:
    """The person's pose (n_steps, 25, 2) at each step of the ``parent`` trajectory (T, 25, 2).

    ``poses`` (n, 25, 2|3) and ``times`` (n,) are the aligned recording's; ``standing`` (25, 2|3)
    fills the steps the rep's path does not reach. A step between two frames is interpolated
    along the path, plus the parent trajectory's own curve between the two frames' phases (scaled
    to the person): at 8 frames a second a wrist rising on an arc moves 15 px between frames, and
    the straight line between them would cut the arc by a pixel or more. Where the path holds a
    step while the person moves more than ``hold_px`` (the trajectory's pixels), the hold is
    spread over the steps either side (:func:`spread_holds`).
    """
    parent = np.asarray(parent, dtype=np.float64)
    n_steps = len(parent)
    t_all = np.asarray(times, dtype=np.float64)
    # a second of standing either side (not into another rep), for the steps that settle into it
    others = [r for r in alignment.reps if r is not rep]
    first = max([r.end_frame + 1 for r in others if r.end_frame < rep.start_frame], default=0)
    last = min([r.start_frame - 1 for r in others if r.start_frame > rep.end_frame], default=len(t_all) - 1)
    a = max(first, int(np.searchsorted(t_all, t_all[rep.start_frame] - EXTEND_S)), 0)
    b = min(last, int(np.searchsorted(t_all, t_all[rep.end_frame] + EXTEND_S, side="right")) - 1)
    xy = np.asarray(poses, dtype=np.float64)[a:b + 1, :, :2]
    path = spread_holds(np.maximum.accumulate(alignment.phase[a:b + 1]), xy, hold_px * scale)
    steps = np.arange(n_steps, dtype=np.float64)
    hi = np.clip(np.searchsorted(path, steps, side="right"), 1, len(path) - 1) if len(path) > 1 \
        else np.zeros(n_steps, int)
    lo = np.maximum(hi - 1, 0)
    w = np.clip((steps - path[lo]) / np.maximum(path[hi] - path[lo], 1e-9), 0.0, 1.0)[:, None, None]
    chord = (1.0 - w) * interpolate(parent, path[lo]) + w * interpolate(parent, path[hi])
    out = (1.0 - w) * xy[lo] + w * xy[hi] + scale * (parent - chord)
    outside = (steps < path[0]) | (steps > path[-1])
    out[outside] = np.asarray(standing, dtype=np.float64)[:, :2]
    return out
