"""The shapes of the paper's tables, shared by every method measured (GWR variants, DTW baseline)."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from gwr.body25 import JOINTS


def per_joint(errors: np.ndarray) -> dict[str, Any]:
    """Mean error per joint over frames and its average over joints, rounded for the tables."""
    means = np.nanmean(errors, axis=0)
    return {"joints": {name: round(float(means[j]), 3) for j, name in enumerate(JOINTS)},
            "average": round(float(np.nanmean(means)), 3)}


def joint_accuracy(flagged: np.ndarray, truth: np.ndarray) -> float:
    """Fraction of the 25 joints whose flagged status equals the ground truth."""
    return float(np.mean(np.asarray(flagged, dtype=bool) == np.asarray(truth, dtype=bool)))


def summarise(per_avatar: dict[str, dict[str, float]], executions: Sequence[str]) -> dict[str, Any]:
    """Table 3's shape: per avatar × execution, mean and sample std over avatars per execution."""
    A = np.array([[per_avatar[a][e] for e in executions] for a in per_avatar])
    std = A.std(axis=0, ddof=1) if len(A) > 1 else np.zeros(len(executions))
    return {"avatars": {a: {e: round(v, 3) for e, v in row.items()} for a, row in per_avatar.items()},
            "average": {e: round(float(m), 3) for e, m in zip(executions, A.mean(axis=0))},
            "std": {e: round(float(s), 3) for e, s in zip(executions, std)},
            "overall": round(float(A.mean()), 4)}


def view_summary(per_avatar: dict[str, dict[str, float]], executions: Sequence[str]) -> dict[str, Any]:
    """Table 4's column: per execution mean over avatars, then mean and std over executions."""
    means = np.array([np.mean([per_avatar[a][e] for a in per_avatar]) for e in executions])
    out: dict[str, Any] = {e: round(float(m), 3) for e, m in zip(executions, means)}
    out["average"] = round(float(means.mean()), 4)
    out["std"] = round(float(means.std(ddof=1)) if len(means) > 1 else 0.0, 3)
    return out
