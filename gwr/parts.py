"""The body parts the phase tracker measures, each in its parent's frame (:mod:`gwr.phase`).

A part's joints are measured from their origin — the legs from the feet (found robustly: a
misplaced ankle does not move the hips), the trunk from the hips, each arm from its shoulder, the
head from the neck — as their *displacement from the person's own standing pose*. Displacements
cancel most of a body's proportions; measuring a part from its parent keeps an upstream error
(knees that do not bend) from moving every part downstream of it.
"""
from __future__ import annotations

import math

import numpy as np

from gwr.body25 import FEET, INDEX, N_JOINTS
from gwr.feedback import ANCHOR_SCALE_PX, feet_translation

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


def part_displacement(poses: np.ndarray, standing: np.ndarray) -> np.ndarray:
    """Each phase joint's displacement (..., J, 2) px from the standing pose, in its parent's frame.

    The legs are measured from the feet (where the feet moved, robustly: a misplaced ankle does
    not move the hips), the trunk from the hips, the arms from their shoulder, the head from the
    neck. NaN where the joint or its origin is missing.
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
    ok = present[:, JOINT] & np.all(present[:, None, :] | ~ANCHOR_USED, axis=-1)
    disp = np.where(ok[..., None], disp, np.nan)
    return disp.reshape(poses.shape[:-2] + disp.shape[-2:])


class PartObserver:
    """The person's part displacements from their own standing pose, in the trajectory's pixels.

    :meth:`displacement` is :func:`part_displacement` for one pose, written out for the live
    service's per-frame budget (the same numbers; ``test_phase`` holds them equal).
    """

    def __init__(self, standing: np.ndarray, scale: float, part_range: np.ndarray) -> None:
        self.part_range = np.asarray(part_range, dtype=np.float64)
        self.scale = float(scale) if math.isfinite(scale) and scale > 0 else 1.0
        st = np.asarray(standing, dtype=np.float64)
        self.standing = st
        self._st_xy = st[:, :2]
        local = st[JOINT, :2] - ANCHOR @ st[:, :2]
        self._st_local = np.where(ON_FEET[:, None], st[JOINT, :2], local)

    def displacement(self, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(J, 2) displacement (0 where unseen), (J,) seen and (P,) departure (share of the part's
        range) of one pose (25, 3)."""
        kp = np.asarray(keypoints, dtype=np.float64)
        xy = kp[:, :2]
        present = kp[:, 2] > 0
        feet = present[FEET_INDEX]
        if feet.sum() >= 2:
            idx, w = FEET_INDEX, feet.astype(np.float64)
        else:  # fewer than two feet seen: every seen joint
            idx, w = slice(None), present.astype(np.float64)
        d = xy[idx] - self._st_xy[idx]
        t = (w @ d) / max(w.sum(), 1.0)
        r = d - t
        w = w / (1.0 + np.einsum("jc,jc->j", r, r) / ANCHOR_SCALE_PX ** 2)
        t = (w @ d) / max(w.sum(), 1e-12)
        anchor = ANCHOR @ xy
        anchor[ON_FEET] = t
        disp = (xy[JOINT] - anchor - self._st_local) / self.scale
        seen = present[JOINT] & ((ANCHOR_USED @ present) >= ANCHOR_COUNT)
        disp[~seen] = 0.0
        norm = np.sqrt(np.einsum("jc,jc->j", disp, disp))
        count = seen @ MEMBERS
        moved = (norm * seen) @ MEMBERS / np.maximum(count, 1)
        return disp, seen, np.minimum(moved / self.part_range, 1.0)

    def displacements(self, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`displacement` of every pose of (n, 25, 3) at once (offline alignment)."""
        kp = np.asarray(keypoints, dtype=np.float64)
        disp = part_displacement(kp, self.standing) / self.scale
        seen = ~np.isnan(disp[..., 0])
        disp = np.where(seen[..., None], disp, 0.0)
        norm = np.sqrt(np.einsum("njc,njc->nj", disp, disp))
        moved = (norm * seen) @ MEMBERS / np.maximum(seen @ MEMBERS, 1)
        return disp, seen, np.minimum(moved / self.part_range, 1.0)
