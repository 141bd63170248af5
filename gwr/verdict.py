"""One rep's verdict: which joints were wrong, whether it was too fast, and the dominant issue.

Used by the live service (``rep_done``), by ``coach feedback`` and by the session's spoken
feedback, so that the three never disagree. A joint is *flagged* in a rep when it is red in at
least ``flag_fraction`` of the rep's frames. The rep is *too fast* when its tempo (the expert's
duration over the rep's, :mod:`gwr.phase`) exceeds ``too_fast_tempo``.

The dominant issue is ``"tempo"`` for a rep that is too fast (a rep done too fast is red nearly
everywhere, but the timing is what to correct); otherwise a body-part group by its share of red
joint-frames (red joint-frames over the group's joints × frames, so a group is not favoured for
having more joints), among groups with a flagged joint. An error upstream in the kinematic chain
displaces everything downstream of it (knees not bent move the whole upper body, a tilted trunk
moves arms and head), so the dominant issue is the first group in ``ISSUE_GROUPS`` order whose
share is at least ``ROOT_SHARE`` of the largest share, not simply the largest; ``None`` when no
joint is flagged.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from gwr.body25 import GROUPS, INDEX, JOINTS
from gwr.params import GWRParams

FLAG_FRACTION = 0.1
# The groups a rep's issue can be, root of the kinematic chain first (the feet never move).
ISSUE_GROUPS = ("legs", "upper body", "arms", "head")
ROOT_SHARE = 0.5
_GROUP_INDEX = {g: [INDEX[name] for name in GROUPS[g]] for g in ISSUE_GROUPS}


def too_fast(tempo: float, params: GWRParams) -> bool:
    return bool(tempo > params.too_fast_tempo)


def flagged_joints(red: np.ndarray, flag_fraction: float = FLAG_FRACTION) -> np.ndarray:
    """Joints (25,) red in at least ``flag_fraction`` of the frames of ``red`` (n, 25)."""
    red = np.asarray(red, dtype=bool).reshape(-1, len(JOINTS))
    return red.sum(axis=0) >= flag_fraction * max(len(red), 1) if len(red) else np.zeros(len(JOINTS), bool)


def dominant_issue(red: np.ndarray, flagged: np.ndarray, fast: bool,
                   shallow: bool = False) -> tuple[str | None, dict[str, float]]:
    """The dominant issue of a rep (module docstring) and each flagged group's red share; a rep
    turned back short of the bottom (``shallow``) is the legs' when they are flagged: a deeper squat
    is theirs to make, whatever else the bottom pose puts off."""
    red = np.asarray(red, dtype=bool).reshape(-1, len(JOINTS))
    n = max(len(red), 1)
    shares = {g: float(red[:, idx].sum()) / (n * len(idx)) for g, idx in _GROUP_INDEX.items() if flagged[idx].any()}
    if fast:
        return "tempo", shares
    if not shares:
        return None, shares
    if shallow and "legs" in shares:
        return "legs", shares
    worst = max(shares.values())
    return next(g for g in ISSUE_GROUPS if g in shares and shares[g] >= ROOT_SHARE * worst), shares


def _joint_means(errors: np.ndarray) -> list[float | None]:
    """Each joint's mean error (25,) over the frames it was seen in (None: never seen), as
    ``errors[:, j][~isnan].mean()`` gives it: a joint seen throughout is summed along its own row
    of the transposed errors, the same sum in one call for all of them."""
    if not len(errors):
        return [None] * errors.shape[1]
    cols = np.ascontiguousarray(errors.T)  # (25, n): each joint's errors contiguous, as a column copied out
    means = (cols.sum(axis=1) / cols.shape[1]).tolist()
    for j in np.flatnonzero(np.isnan(means)):  # a joint missing in some frames (or in every one)
        col = cols[j][~np.isnan(cols[j])]
        means[j] = float(col.mean()) if col.size else None
    return means


def rep_summary(errors: np.ndarray, red: np.ndarray, params: GWRParams, tempo: float,
                flag_fraction: float = FLAG_FRACTION, depth: float = 1.0) -> dict[str, Any]:
    """Per-joint summary and verdict of one rep from its errors and red joints (n_frames, 25);
    ``depth`` below 1 for a rep turned back short of the bottom (:class:`gwr.reps.RepSpan`)."""
    errors = np.asarray(errors, dtype=np.float64).reshape(-1, len(JOINTS))
    red = np.asarray(red, dtype=bool).reshape(-1, len(JOINTS))
    n = max(len(errors), 1)
    red_fraction = red.sum(axis=0) / n
    flagged = flagged_joints(red, flag_fraction)
    fast = too_fast(tempo, params)
    joints = {name: {"mean_error_px": None if mean is None else round(mean, 3), "red_fraction": round(share, 4)}
              for name, mean, share in zip(JOINTS, _joint_means(errors), red_fraction.tolist())}
    dominant, shares = dominant_issue(red, flagged, fast, shallow=depth < 1.0)
    return {"tempo": round(float(tempo), 4), "too_fast": fast, "joints": joints,
            "flagged": [JOINTS[j] for j in np.flatnonzero(flagged)],
            "group_red_share": {g: round(v, 4) for g, v in shares.items()}, "dominant_issue": dominant,
            "depth": round(float(depth), 3)}
