"""The Subnode-GWR's verdict on one performance, through its public API only.

The experiments never reach into the scoring: they call :meth:`SubnodeGWR.learn_user` and
:meth:`SubnodeGWR.score` and read the per-joint summary (and the per-rep results when the model
reports reps). Time stamps and the frame rate are handed over when the model's methods take them,
so a scorer that follows time (a phase tracker) is measured as soon as it is there, and the
frame-locked one is measured as it is until then.
"""
from __future__ import annotations

import copy
import inspect
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gwr.body25 import JOINTS
from gwr.subnode import LearningResult, SubnodeGWR

logger = logging.getLogger(__name__)

DATASET_FPS = 30.0
"""The Virtual-Squat sequences' frame rate (the camera's; the paper's renders)."""


def _accepts(method: Callable[..., Any], name: str) -> bool:
    params = inspect.signature(method).parameters
    return name in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def _timing(method: Callable[..., Any], fps: float | None, stamps: np.ndarray | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if fps is not None and _accepts(method, "fps"):
        out["fps"] = float(fps)
    if stamps is not None and _accepts(method, "stamps"):
        out["stamps"] = np.asarray(stamps, dtype=np.float64)
    return out


def follows_time(model: SubnodeGWR) -> bool:
    """Whether the model's scoring takes time stamps or a frame rate (a phase tracker does)."""
    return _accepts(model.score, "stamps") or _accepts(model.score, "fps")


def learn(model: SubnodeGWR, user: str, baseline: np.ndarray, *, fps: float | None = DATASET_FPS,
          stamps: np.ndarray | None = None, force: bool = False) -> LearningResult:
    """``model.learn_user`` on a baseline performance, with its timing when the model takes it;
    ``force`` learns it whatever Algorithm 2's rule says (as a session's enrolment does)."""
    extra = {"force": True} if force else {}
    return model.learn_user(user, baseline, **_timing(model.learn_user, fps, stamps), **extra)


def learn_rule(model: SubnodeGWR, baseline: np.ndarray) -> bool:
    """Whether Algorithm 2's rule (the model's ``learning_trigger``) asks to learn this baseline:
    learnt into a copy of the model, which is then dropped."""
    return bool(learn(copy.deepcopy(model), "rule-check", baseline).triggered)


@dataclass
class Verdict:
    """What the coach said about one performance."""

    flagged: np.ndarray  # (25,) bool, BODY_25 order
    too_fast: bool | None  # None: the model reports no reps
    n_reps: int | None
    selected_user: str | None
    score: Any = None  # the model's own score object


def _field(obj: Any, name: str, default: Any = None) -> Any:
    return obj.get(name, default) if isinstance(obj, dict) else getattr(obj, name, default)


def judge(model: SubnodeGWR, keypoints: np.ndarray, *, user: str | None = None, flag_fraction: float = 0.1,
          fps: float | None = DATASET_FPS, stamps: np.ndarray | None = None) -> Verdict:
    """Score ``keypoints`` (n, 25, 3) and read the verdict: flagged joints, too fast, reps."""
    score = model.score(keypoints, user=user, flag_fraction=flag_fraction, **_timing(model.score, fps, stamps))
    flagged = np.array([score.joints[name].flagged for name in JOINTS], dtype=bool)
    reps = _field(score, "reps")
    too_fast = None if reps is None else any(bool(_field(r, "too_fast", False)) for r in reps)
    return Verdict(flagged, too_fast, None if reps is None else len(reps), score.selected_user, score)
