"""The lifelike table: per-joint accuracy on lifelike performances, the Subnode-GWR beside the DTW baseline.

Protocol: one Subnode-GWR (the headline configuration) is trained on the expert's training take and
every other avatar is enrolled on its enrolment take (the correct execution, centred, 100 frames at
30 fps), as for Table 4. Each lifelike performance (:mod:`sim.lifelike`: an avatar doing one of the
six executions under a variant, centred) is then scored through the model's public API with its
time stamps and frame rate (:func:`sim.scoring.judge`): the expert's as the *same body* (the parent
trajectory), every other avatar's as a *new body* with its own id (its subnodes). The DTW baseline
warps the same performance onto the same reference (the expert's training take, or the avatar's
enrolment take). Accuracy of one performance: the fraction of the 25 joints whose flagged status
equals the lifelike ground truth (``truth_red``; for ``speed`` no joint is red and ``too_fast``
is set). ``too_fast`` verdicts are counted apart: right on ``speed``, wrong on any other execution.
"""
from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import numpy as np

from gwr.subnode import SubnodeGWR
from sim.dtw_baseline import dtw_score
from sim.scoring import follows_time, judge, learn
from sim.sources import LifelikeCase, Source
from sim.tables import joint_accuracy

logger = logging.getLogger(__name__)

METHODS: tuple[str, ...] = ("subnode", "dtw")
BODIES: tuple[str, ...] = ("same_body", "new_body")


def _mean(values: list[float]) -> float | None:
    return round(float(np.mean(values)), 4) if values else None


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Accuracy per method and body, flagged joints on correct performances, too_fast verdicts."""
    out: dict[str, Any] = {"cases": len(rows)}
    for m in METHODS:
        out[m] = {b: _mean([r[m]["accuracy"] for r in rows if r["body"] == b]) for b in BODIES}
        out[m]["all"] = _mean([r[m]["accuracy"] for r in rows])
        correct = [r[m]["n_flagged"] for r in rows if r["execution"] == "correct"]
        out[m]["correct_flagged_joints"] = _mean(correct)
        out[m]["correct_clean"] = _mean([float(n == 0) for n in correct])
        verdicts = [r[m]["too_fast"] == r["too_fast"] for r in rows if r[m]["too_fast"] is not None]
        out[m]["too_fast_right"] = _mean([float(v) for v in verdicts])
    return out


def score_case(model: SubnodeGWR, case: LifelikeCase, reference: np.ndarray, user: str | None,
               flag_fraction: float) -> dict[str, Any]:
    """Both methods' verdicts on one lifelike performance."""
    verdict = judge(model, case.keypoints, user=user, flag_fraction=flag_fraction, fps=case.fps, stamps=case.stamps)
    dtw = dtw_score(case.keypoints, reference, flag_fraction=flag_fraction, fps=case.fps)
    return {
        "avatar": case.avatar, "execution": case.execution, "variant": case.variant,
        "body": "new_body" if user is not None else "same_body", "too_fast": case.too_fast,
        "subnode": {"accuracy": joint_accuracy(verdict.flagged, case.truth_red),
                    "n_flagged": int(verdict.flagged.sum()), "too_fast": verdict.too_fast, "reps": verdict.n_reps,
                    "reps_true": len(case.reps)},
        "dtw": {"accuracy": joint_accuracy(dtw.flagged, case.truth_red), "n_flagged": int(dtw.flagged.sum()),
                "too_fast": dtw.too_fast, "tempo": round(dtw.tempo, 3)},
    }


def lifelike_table(obs: Source, model_factory: Callable[[], SubnodeGWR],
                   progress: Callable[[int], None] | None = None, *,
                   always_learn: bool = False) -> dict[str, Any] | None:
    """The lifelike table on ``obs``'s lifelike performances; None when it has none. With
    ``always_learn`` every avatar's baseline is learnt (as a session enrols), else by Algorithm 2's rule."""
    cases = obs.lifelike()
    if not cases:
        return None
    p = obs.protocol
    train = obs.train()
    model = model_factory().fit(train)
    for avatar in p.avatars:
        if avatar != p.expert:
            learn(model, avatar, obs.baseline(avatar), force=always_learn)
    rows = []
    for case in cases:
        expert = case.avatar == p.expert
        reference = train if expert else obs.baseline(case.avatar)
        rows.append(score_case(model, case, reference, None if expert else case.avatar, p.flag_fraction))
        if progress:
            progress(1)
    by_variant: dict[str, list[dict[str, Any]]] = defaultdict(list)
    by_execution: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        by_variant[r["variant"]].append(r)
        by_execution[r["execution"]].append(r)
    return {
        "scorer_follows_time": follows_time(model),
        "variants": {v: _summary(rs) for v, rs in by_variant.items()},
        "executions": {e: _summary(rs) for e, rs in by_execution.items()},
        "overall": _summary(rows),
        "cases": rows,
    }
