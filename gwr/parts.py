"""The body parts the phase tracker measures, each in its parent's frame (:mod:`gwr.phase`).

A part's joints are measured from their origin — the legs from the feet (found robustly: a
misplaced ankle does not move the hips), the trunk from the hips, each arm from its shoulder, the
head from the neck — as their *displacement from the person's own standing pose*. Displacements
cancel most of a body's proportions; measuring a part from its parent keeps an upstream error
(knees that do not bend) from moving every part downstream of it. A joint the person's standing
pose lacks (the estimator missed it there) is measured in no frame.
"""
from __future__ import annotations

import math

import numpy as np

from gwr.body25 import FEET, INDEX, N_JOINTS
from gwr.feedback import ANCHOR_SCALE_PX, feet_translation
from gwr.rows import stack_rows

# part -> (joint, the joints whose mean is its origin; none: the feet, found robustly)
PHASE_PARTS: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = {
    "legs": tuple((j, ()) for j in ("MidHip", "RHip", "LHip", "RKnee", "LKnee")),
    "trunk": tuple((j, ("MidHip",)) for j in ("Neck", "RShoulder", "LShoulder")),
    "arms": (("RElbow", ("RShoulder",)), ("RWrist", ("RShoulder",)),
             ("LElbow", ("LShoulder",)), ("LWrist", ("LShoulder",))),
    "head": tuple((j, ("Neck",)) for j in ("Nose", "REye", "LEye", "REar", "LEar")),
}
_PAIRS = [(INDEX[j], [INDEX[a] for a in anchors], p) for p, (part, members) in enumerate(PHASE_PARTS.items())
          for j, anchors in members]
JOINT = np.array([j for j, _, _ in _PAIRS])
ANCHOR = np.zeros((len(_PAIRS), N_JOINTS))
for _row, (_, _anchors, _) in enumerate(_PAIRS):
    if _anchors:
        ANCHOR[_row, _anchors] = 1.0 / len(_anchors)
ON_FEET = ANCHOR.sum(axis=1) == 0
PART = np.array([p for _, _, p in _PAIRS])
MEMBERS = np.zeros((len(_PAIRS), len(PHASE_PARTS)))
MEMBERS[np.arange(len(_PAIRS)), PART] = 1.0
ANCHOR_USED = ANCHOR > 0
ANCHOR_COUNT = ANCHOR_USED.sum(axis=1)
FEET_INDEX = np.array(FEET)
if (ANCHOR_COUNT > 1).any() or (np.diff(PART) < 0).any():
    raise AssertionError("each phase joint's origin is one joint or the feet, and the joints are grouped by part")
ANCHOR_OF = np.where(ON_FEET, 0, ANCHOR_USED.argmax(axis=1))  # (J,) the origin joint (0 on the feet: unused)
PART_START = np.flatnonzero(np.r_[True, np.diff(PART) > 0])  # (P,) first joint of each part
_FOOT = np.zeros(N_JOINTS, bool)
_FOOT[list(FEET)] = True
_FOOT_WEIGHT = _FOOT.astype(np.float64)  # a frame's anchor weights when every joint is seen
_N_FEET = float(len(FEET))  # their sum (at least 1)
PART_SIZE = np.add.reduceat(np.ones(len(JOINT)), PART_START)  # (P,) joints of each part
N_ON_FEET = int(ON_FEET.sum())
if not ON_FEET[:N_ON_FEET].all():
    raise AssertionError("the phase joints measured from the feet come first")


def part_displacement(poses: np.ndarray, standing: np.ndarray) -> np.ndarray:
    """Each phase joint's displacement (..., J, 2) px from the standing pose, in its parent's frame.

    The legs are measured from the feet (where the feet moved, robustly: a misplaced ankle does
    not move the hips), the trunk from the hips, the arms from their shoulder, the head from the
    neck. NaN where the joint or its origin is missing, in the pose or in the standing pose.
    """
    poses = np.asarray(poses, dtype=np.float64)
    standing = np.asarray(standing, dtype=np.float64)
    flat = poses.reshape((-1,) + poses.shape[-2:])
    xy = flat[..., :2]
    present = flat[..., 2] > 0 if flat.shape[-1] == 3 else np.ones(flat.shape[:2], bool)
    ref = np.broadcast_to(standing[:, :2], xy.shape)
    feet = feet_translation(xy, present, ref)  # (n, 2)
    anchor = np.einsum("jk,nkc->njc", ANCHOR, xy)
    anchor[:, ON_FEET] = feet[:, None]
    s_anchor = np.einsum("jk,kc->jc", ANCHOR, standing[:, :2])
    disp = (xy[:, JOINT] - anchor) - (standing[JOINT, :2] - s_anchor)
    if standing.shape[-1] == 3:  # a joint the standing pose lacks has no displacement to measure
        present = present & (standing[:, 2] > 0)
    ok = present[:, JOINT] & np.all(present[:, None, :] | ~ANCHOR_USED, axis=-1)
    disp = np.where(ok[..., None], disp, np.nan)
    return disp.reshape(poses.shape[:-2] + disp.shape[-2:])


class PartObserver:
    """The person's part displacements from their own standing pose, in the trajectory's pixels.

    :meth:`displacement` is :func:`part_displacement` for one pose, written out for the live
    service's per-frame budget (the same numbers; ``test_phase`` holds them equal); the live
    service measures a round of robots at once (:func:`displacements`).
    """

    def __init__(self, standing: np.ndarray, scale: float, part_range: np.ndarray) -> None:
        self.part_range = np.asarray(part_range, dtype=np.float64)
        self.scale = float(scale) if math.isfinite(scale) and scale > 0 else 1.0
        st = np.asarray(standing, dtype=np.float64)
        self.standing = st
        self._st_xy = st[:, :2]
        # a joint the standing pose lacks (the estimator missed it there) is measured in no frame
        self._st_seen = st[:, 2] > 0 if st.shape[1] == 3 else np.ones(len(st), bool)
        self._st_whole = bool(self._st_seen.all())
        self._st_local = np.where(ON_FEET[:, None], st[JOINT, :2], st[JOINT, :2] - st[ANCHOR_OF, :2])

    def displacement(self, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(J, 2) displacement (0 where unseen), (J,) seen and (P,) departure (share of the part's
        range) of one pose (25, 3): :func:`displacements` of one."""
        disp, seen, departure = displacements(np.asarray(keypoints, dtype=np.float64)[None], [self])
        return disp[0], seen[0], departure[0]

    def displacements(self, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`displacement` of every pose of (n, 25, 3) at once (offline alignment)."""
        kp = np.asarray(keypoints, dtype=np.float64)
        disp = part_displacement(kp, self.standing) / self.scale
        seen = ~np.isnan(disp[..., 0])
        disp = np.where(seen[..., None], disp, 0.0)
        norm = np.sqrt(np.einsum("njc,njc->nj", disp, disp))
        moved = (norm * seen) @ MEMBERS / np.maximum(seen @ MEMBERS, 1)
        return disp, seen, np.minimum(moved / self.part_range, 1.0)


def displacements(keypoints: np.ndarray, observers: list[PartObserver]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`PartObserver.displacement` of frame ``keypoints[i]`` (m, 25, 3) by ``observers[i]``:
    (m, J, 2), (m, J), (m, P). Row by row (each row's sums along its own memory), so a frame's
    result does not depend on the other rows: a robot measured alone or in a batch gets the same bits."""
    return measure(keypoints, observers)[:3]


def measure(keypoints: np.ndarray, observers: list[PartObserver]) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                          np.ndarray]:
    """:func:`displacements`, and the number of seen joints of each part (m, P) it counts on the way."""
    o = observers[0]
    if len(observers) == 1 or all(other is o for other in observers):  # one person's frames: its arrays, broadcast
        st_xy, local, scale, part_range = o._st_xy, o._st_local, o.scale, o.part_range
        st_seen = None if o._st_whole else o._st_seen
    else:
        st_xy = stack_rows([o._st_xy for o in observers])
        st_seen = None if all(o._st_whole for o in observers) else stack_rows([o._st_seen for o in observers])
        local = stack_rows([o._st_local for o in observers])
        scale = np.array([o.scale for o in observers])[:, None, None]
        part_range = stack_rows([o.part_range for o in observers])
    m = len(keypoints)
    xy = keypoints[..., :2]
    present = keypoints[..., 2] > 0
    if st_seen is not None:  # a joint some standing pose lacks
        present &= st_seen
    # every joint seen (the usual frame): the masks and counts are known, the same numbers
    whole = np.count_nonzero(present) == present.size
    if whole:
        w = np.empty((m, N_JOINTS))
        w[:] = _FOOT_WEIGHT
    else:
        feet = present & _FOOT
        w = np.where((feet.sum(axis=1) >= 2)[:, None], feet, present).astype(np.float64)  # (m, 25)
    d = xy - st_xy
    t = _weighted(w, d) / (_N_FEET if whole else np.maximum(w.sum(axis=1), 1.0)[:, None])
    r = d - t[:, None]
    w = w / (1.0 + (r * r).sum(axis=2) / ANCHOR_SCALE_PX ** 2)
    t = _weighted(w, d) / np.maximum(w.sum(axis=1), 1e-12)[:, None]
    anchor = xy[:, ANCHOR_OF]
    anchor[:, :N_ON_FEET] = t[:, None]
    disp = (xy[:, JOINT] - anchor - local) / scale
    if whole:
        seen = np.ones((m, len(JOINT)), bool)
        count = np.empty((m, len(PART_SIZE)))
        count[:] = PART_SIZE
        moved = np.add.reduceat(np.sqrt((disp * disp).sum(axis=2)), PART_START, axis=1) / count
    else:
        seen = present[:, JOINT] & (present[:, ANCHOR_OF] | ON_FEET)
        disp[~seen] = 0.0
        norm = np.sqrt((disp * disp).sum(axis=2))
        count = np.add.reduceat(seen.astype(np.float64), PART_START, axis=1)
        moved = np.add.reduceat(norm * seen, PART_START, axis=1) / np.maximum(count, 1)
    return disp, seen, np.minimum(moved / part_range, 1.0), count


def frame_intervals(stamps: np.ndarray, fps: float, max_gap_s: float) -> np.ndarray:
    """Seconds (n,) from each frame to the one before (0 for the first), as the tracker's clock
    counts them: a stamp that repeats, goes back or jumps past ``max_gap_s`` is one frame at ``fps``."""
    t = np.asarray(stamps, dtype=np.float64)
    dt = np.diff(t, prepend=t[:1])
    dt[1:] = np.where((dt[1:] > 0.0) & (dt[1:] <= max_gap_s), dt[1:], 1.0 / fps)
    return dt


def held_departure(departure: np.ndarray, dt: np.ndarray, rate: float) -> np.ndarray:
    """Each part's departure (n, P) held at the furthest it has reached, falling back by at most
    ``rate`` (share of the part's range a second) over ``dt`` (n,) seconds since each frame's
    previous.

    A part weighs by how far it moved from standing (:mod:`gwr.phase`). On the way up the
    parts that went down with the squat come back towards standing, while a part in error may
    not: a trunk that an estimator bends because the arms never rose (MediaPipe places the
    shoulders lower with the arms hanging) still reads as far from standing, and would outweigh
    the legs that say how far up the person is. Held, a part keeps the say it earned at the
    bottom for the time a rep takes to come back up. Causal: the live
    tracker holds it frame by frame with the same rule,
    ``h_t = max(d_t, h_{t-1} - rate dt_t)`` = ``max_{s<=t} (d_s + rate T_s) - rate T_t``.
    """
    d = np.asarray(departure, dtype=np.float64)
    clock = np.cumsum(dt)[:, None] * rate
    return np.maximum(np.maximum.accumulate(d + clock, axis=0) - clock, d)


def _weighted(w: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Sum over the joints of w (m, 25) times d (m, 25, 2): (m, 2), each row summed on its own."""
    return (w[:, None, :] * d.transpose(0, 2, 1)).sum(axis=2)
