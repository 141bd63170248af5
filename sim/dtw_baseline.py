"""The baseline an engineer would reach for: dynamic time warping against a reference, then per-joint errors.

Protocol (written into the report as well):

- The attempt and the reference are aligned in time by DTW (``dtaidistance.dtw_ndim``, its C
  implementation, full window, no step penalty) over whole poses: the 25 joints' ``x, y`` relative
  to the centre of the feet in that frame (missing joints filled in time), so that where the person
  stands does not steer the warping.
- Each pair on the warping path is measured with the project's per-joint ``d_pose`` and its
  alignment tolerance (:func:`gwr.feedback.joint_errors`, the camera roll measured once on the first
  frames, :func:`gwr.feedback.sequence_roll`), as the Subnode-GWR is; an attempt frame matched to
  several reference frames gets the mean of their errors.
- The same flag rule: a joint is red in a frame above ``d_t,pose`` = 5 px and flagged when red in
  at least ``flag_fraction`` of the attempt's frames.
- The same enrolment where it is fair: the expert's attempts are warped onto the expert's training
  sequence; a new body's onto that body's own enrolment baseline (the correct execution, centred),
  as its Subnode-GWR subnodes are grown from it. ``reference="expert"`` warps everyone onto the
  expert (no enrolment), to show what the baseline recording buys.
- Tempo: DTW absorbs timing by design, so a separate rule is what an engineer would add: the
  reference's duration over the attempt's, both counted between leaving and regaining the standing
  pose (:func:`active_span`), ``too_fast`` above ``GWRParams.too_fast_tempo`` (the phase tracker's
  threshold, 1.5: between the lifelike variants' fastest correct tempo, 1.4, and the speed error's).
"""
from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import importlib

import numpy as np

from gwr.body25 import FEET
from gwr.feedback import joint_errors, present_mask, red_joints, sequence_roll
from gwr.params import GWRParams
from gwr.poses import fill_missing
from sim.sources import Source
from sim.tables import joint_accuracy, summarise, view_summary

logger = logging.getLogger(__name__)

ACTIVE_FRACTION = 0.15
"""A frame is in the rep when its distance from the standing pose exceeds this fraction of the
largest distance in the sequence."""


@dataclass
class DTWScore:
    """The DTW baseline's verdict on one attempt."""

    errors: np.ndarray  # (n_frames, 25) px, NaN where the joint is missing
    red: np.ndarray  # (n_frames, 25) bool
    flagged: np.ndarray  # (25,) bool
    path: np.ndarray  # (m, 2) attempt frame, reference frame
    tempo: float  # reference duration / attempt duration (active spans); nan if either has no rep
    too_fast: bool


def _features(poses: np.ndarray) -> np.ndarray:
    """(n, 50): each frame's joints relative to the centre of its feet, for the warping."""
    xy = fill_missing(poses)[..., :2]
    return (xy - xy[:, list(FEET)].mean(axis=1, keepdims=True)).reshape(len(xy), -1)


def _with_confidence(poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] not in ((25, 2), (25, 3)):
        raise ValueError(f"poses must have shape (n_frames, 25, 2 or 3), got {poses.shape}")
    if poses.shape[-1] == 2:
        poses = np.concatenate([poses, np.ones(poses.shape[:2] + (1,))], axis=-1)
    if not np.isfinite(poses).all():
        raise ValueError("poses contain NaN or infinite values")
    if not (poses[..., 2] > 0).any(axis=1).any():
        raise ValueError("poses have no frame with a person in it")
    return poses


class BaselineUnavailable(OSError):
    """The DTW library (the ``[eval]`` extra) is not installed."""


def _dtw_ndim() -> Any:
    try:
        return importlib.import_module("dtaidistance.dtw_ndim")  # optional: the [eval] extra
    except ImportError:
        raise BaselineUnavailable("the DTW baseline needs dtaidistance, which is not installed: "
                                  "pip install 'pepper-coach[eval]'") from None


def warping_path(attempt: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The DTW path (m, 2) of attempt frames onto reference frames, from (0, 0) to (n-1, m-1)."""
    a, r = _features(_with_confidence(attempt)), _features(_with_confidence(reference))
    return np.asarray(_dtw_ndim().warping_path(a, r, use_c=True), dtype=np.int64)


def active_span(poses: np.ndarray, fps: float = 30.0) -> float:
    """Seconds between leaving and regaining the standing pose (the first frame's), nan if never left."""
    xy = fill_missing(_with_confidence(poses))[..., :2]
    d = np.linalg.norm(xy - xy[0], axis=-1).mean(axis=1)
    if d.max() <= 0:
        return float("nan")
    active = np.flatnonzero(d > ACTIVE_FRACTION * d.max())
    return float((active[-1] - active[0] + 1) / fps)


def dtw_score(attempt: np.ndarray, reference: np.ndarray, params: GWRParams | None = None, *,
              flag_fraction: float = 0.1, fps: float = 30.0, reference_fps: float = 30.0) -> DTWScore:
    """Warp ``attempt`` (n, 25, 3) onto ``reference`` (m, 25, 2|3) and flag its joints (module docstring)."""
    params = params or GWRParams()
    if not 0.0 < flag_fraction <= 1.0:
        raise ValueError(f"flag_fraction={flag_fraction} must lie in (0, 1]")
    attempt, reference = _with_confidence(attempt), _with_confidence(reference)
    ref = fill_missing(reference)[..., :2]
    path = warping_path(attempt, reference)
    first = int(np.flatnonzero(present_mask(attempt).any(axis=1))[0])
    roll = sequence_roll(attempt[first], ref[path[path[:, 0] == first, 1][0]], params)
    pair = joint_errors(attempt[path[:, 0]], ref[path[:, 1]], params, roll=roll)  # (m, 25)
    n = len(attempt)
    total = np.zeros((n, pair.shape[1]))
    count = np.zeros((n, pair.shape[1]))
    seen = ~np.isnan(pair)
    np.add.at(total, path[:, 0], np.where(seen, pair, 0.0))
    np.add.at(count, path[:, 0], seen)
    with np.errstate(invalid="ignore", divide="ignore"):
        errors = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    red = red_joints(errors, params)
    flagged = red.mean(axis=0) >= flag_fraction
    tempo = active_span(reference, reference_fps) / active_span(attempt, fps)
    return DTWScore(errors, red, flagged, path, float(tempo), bool(tempo > params.too_fast_tempo))


def dtw_tables(obs: Source, *, reference: str = "own", progress: Callable[[int], None] | None = None
               ) -> dict[str, Any]:
    """Tables 3 and 4 for the DTW baseline on ``obs``: every test sequence warped onto its reference.

    ``reference="own"``: the expert's training sequence for the expert, a new body's own enrolment
    baseline for it; ``"expert"``: the expert's training sequence for everyone.
    """
    if reference not in ("own", "expert"):
        raise ValueError(f"reference={reference!r} must be 'own' or 'expert'")
    p = obs.protocol
    train = obs.train()
    per_view: dict[str, dict[str, dict[str, float]]] = {v: {} for v in p.views}
    for view in p.views:
        for avatar in p.avatars:
            ref = train if reference == "expert" or avatar == p.expert else obs.baseline(avatar)
            per_view[view][avatar] = {
                e: joint_accuracy(dtw_score(obs.test(avatar, e, view), ref, flag_fraction=p.flag_fraction).flagged,
                                  obs.truth(avatar, e, view)) for e in p.executions}
            if progress:
                progress(len(p.executions))
    table4 = {v: view_summary(per_view[v], p.executions) for v in p.views}
    return {"reference": reference, "table3": summarise(per_view["centered"], p.executions), "table4": table4,
            "table4_average": round(float(np.mean([table4[v]["average"] for v in p.views])), 4)}
