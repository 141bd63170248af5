"""The paper's four experiments (Tables 1-4) on the simulated Virtual-Squat dataset.

Protocol (the paper is silent on most of it; every choice is also written into the report):

- Observed keypoints are :func:`sim.dataset.generate` with OpenPose-like jitter (``jitter_px``),
  one noise draw per sequence and purpose: the expert's training sequence (avatar 01, correct,
  centred, ``train_seed``), each avatar's enrolment baseline (correct, centred, ``baseline_seed``)
  and every test sequence (``test_seed``) are different draws. With ``freeze_holds`` the jitter
  is frozen while the pose is held bit-identically: the paper renders a video and runs OpenPose,
  and identical rendered frames give identical keypoints (Cycles' noise seed is fixed per frame
  by default), so a held pose is observed as a held pose.
- Errors are the project's ``d_pose`` per joint (:func:`gwr.feedback.joint_errors`, with its
  alignment tolerance) for all three architectures.
- Table 1: Gamma-GWR re-anchored every ``n`` frames: at frames 0, n, 2n, ... the BMU of the
  observed pose (with the recurrent context of the observed frames before it) is the anchor, the
  next ``n`` frames are the 1st..n-th chained predictions from it. Frames 1..99 are scored
  (frame 0 has no prediction), each a genuine k-step prediction, k in 1..n.
- Table 2: Gamma-GWR as Table 1 with n = 5; Episodic-GWR free-running recall from the BMU of the
  first frame, recalled node i compared with frame i (held at its last node if recall stops);
  Subnode-GWR trajectory replay (:meth:`SubnodeGWR.score`), frame-locked.
- Table 3: a Subnode-GWR trained on the expert, then ``learn_user`` for every other avatar in
  turn on its baseline; each avatar's six centred test sequences are scored right after it is
  learned (the expert right after training). Accuracy of one sequence = fraction of the 25 joints
  whose flagged status (red in >= ``flag_fraction`` of the frames) equals the ground truth under
  the same rule (``ground_truth()["red_frames"]``, red in >= ``flag_fraction`` of the frames).
  Forgetting: after the last avatar is learned every earlier avatar is scored again.
- Table 4: the final model (all avatars enrolled on centred baselines) scored in the four views.
- Averages over avatars, standard deviations with ``ddof=1`` (the paper's numbers are the sample
  standard deviation); Table 4's per view: mean and std over the six execution averages.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from gwr.body25 import JOINTS
from gwr.episodic import EpisodicGWR
from gwr.feedback import joint_errors, red_joints
from gwr.gamma import GammaGWR
from gwr.params import GWRParams
from gwr.poses import fill_missing
from gwr.scoring import SequenceScore
from gwr.subnode import SubnodeGWR
from sim.dtw_baseline import dtw_tables
from sim.lifelike_eval import lifelike_table
from sim.scoring import judge, learn, learn_rule
from sim.sources import Observations, Protocol, Source
from sim.tables import joint_accuracy, per_joint, summarise, view_summary

logger = logging.getLogger(__name__)

Progress = Callable[[int], None]
GAMMA_TABLE2_HORIZON = 5
ARCHITECTURES: tuple[str, ...] = ("Gamma-GWR", "Episodic-GWR", "Subnode-GWR")
MOVING_FACTOR = 2.0  # a joint moves in the rep past this many d_t,pose (joint_verdicts)
DTW_REFERENCES: tuple[str, ...] = ("own", "expert")  # the DTW baseline with and without enrolment


@dataclass(frozen=True)
class SubnodeConfig:
    """One way of running the Subnode-GWR's continual learning (Tables 3 and 4)."""

    name: str
    learning_trigger: str
    selection: str
    description: str
    param_changes: dict[str, Any] = field(default_factory=dict)
    always_learn: bool = False  # enrol as a session does: every baseline learnt, whatever the rule says

    def model(self) -> SubnodeGWR:
        params = GWRParams().with_(**self.param_changes)
        return SubnodeGWR(params, learning_trigger=self.learning_trigger, selection=self.selection)


PAPER = "paper"
IMPROVED = "improved"
CONFIGS: tuple[SubnodeConfig, ...] = (
    SubnodeConfig(PAPER, "mean", "first_frame",
                  "paper-faithful: learn when the mean first-frame d_pose > d_t,learning; follow the "
                  "parent or subnodes with the smallest first-frame d_pose"),
    SubnodeConfig("any_joint", "any_joint", "first_frame",
                  "learn also when any first-frame joint > d_t,pose; first-frame selection"),
    SubnodeConfig("any_joint_window", "any_joint", "window",
                  "learn on any joint; select on the mean d_pose of the first 10 frames"),
    SubnodeConfig(IMPROVED, "any_joint", "user",
                  "the product's configuration: every baseline is learnt, as a session's enrolment and "
                  "`coach feedback --baseline` learn it (the any_joint rule is what `triggered` reports); "
                  "the known user follows their own subnodes; camera roll (up to 5°) measured on the "
                  "standing first frame and held", always_learn=True),
    SubnodeConfig("no_roll", "any_joint", "user",
                  "as improved, without roll tolerance (max_roll_deg=0: the views have no camera roll)",
                  {"max_roll_deg": 0.0}, always_learn=True),
)


def config(name: str) -> SubnodeConfig:
    for c in CONFIGS:
        if c.name == name:
            return c
    raise ValueError(f"unknown configuration {name!r} (known: {', '.join(c.name for c in CONFIGS)})")


# ------------------------------------------------------------ Tables 1 and 2: prediction
def gamma_nodes(model: GammaGWR, observed: np.ndarray, horizon: int) -> np.ndarray:
    """Node per frame under the re-anchoring protocol: anchors at 0, n, 2n, ...; node 0 = BMU(0)."""
    bmus = model.bmus(fill_missing(observed))
    n = len(observed)
    nodes = np.empty(n, dtype=np.int64)
    nodes[0] = bmus[0]
    for t in range(0, n - 1, horizon):
        k = min(horizon, n - 1 - t)
        nodes[t + 1:t + 1 + k] = model.predict_chain(int(bmus[t]), k)
    return nodes


def looping(nodes: np.ndarray, poses: np.ndarray, observed: np.ndarray, max_period: int = 10) -> dict[str, Any]:
    """Where a free-running chain ends up: the frame from which it cycles, the cycle's period,
    and the observed frames whose poses are nearest to the loop's nodes (where it is stuck)."""
    n = len(nodes)
    for period in range(1, max_period + 1):
        if n < 3 * period:
            break
        same = nodes[period:] == nodes[:-period]
        if same[-2 * period:].all():
            start = int(np.flatnonzero(~same)[-1]) + 1 if (~same).any() else 0
            loop = poses[n - period:]
            d = np.linalg.norm(observed[None, :, :, :2] - loop[:, None], axis=3).mean(axis=2)
            return {"from_frame": start, "period": period,
                    "nearest_observed_frames": sorted({int(f) for f in d.argmin(axis=1)})}
    return {"from_frame": None, "period": None, "nearest_observed_frames": []}


def episodic_nodes(model: EpisodicGWR, observed: np.ndarray) -> np.ndarray:
    """Free-running recall from the BMU of the first frame, held at its last node if it stops."""
    start = int(model.bmus(fill_missing(observed))[0])
    recalled = model.recall(start, len(observed) - 1)
    nodes = np.concatenate(([start], recalled)).astype(np.int64)
    return np.concatenate((nodes, np.full(len(observed) - len(nodes), nodes[-1], dtype=np.int64)))


@dataclass
class Prediction:
    """One architecture's predicted poses against the observed sequence (for tables and figures)."""

    label: str
    predicted: np.ndarray  # (n, 25, 2) px
    errors: np.ndarray  # (n, 25) px, NaN where not predicted (Table 1's frame 0)
    red: np.ndarray  # (n, 25) bool


def _prediction(label: str, observed: np.ndarray, predicted: np.ndarray, params: GWRParams,
                skip_first: bool = False) -> Prediction:
    errors = joint_errors(observed, predicted, params)
    if skip_first:
        errors[0] = np.nan
    return Prediction(label, predicted, errors, red_joints(errors, params))


def motion_prediction(obs: Source, progress: Progress | None = None) -> tuple[dict[str, Any], dict[str, Any],
                                                                                   dict[str, Prediction]]:
    """Tables 1 and 2. Returns (table1, table2, predictions by label for the figures)."""
    p = obs.protocol
    train = fill_missing(obs.train())
    observed = obs.test(p.expert, "correct", "centered")
    gamma = GammaGWR().fit(train)
    predictions: dict[str, Prediction] = {}
    horizons = sorted(set(p.horizons) | {GAMMA_TABLE2_HORIZON})
    for h in horizons:
        nodes = gamma_nodes(gamma, observed, h)
        predictions[f"gamma_{h}"] = _prediction(f"Gamma-GWR, {h} predicted", observed,
                                                gamma.node_poses(nodes), gamma.params_, skip_first=True)
    rows = {h: per_joint(predictions[f"gamma_{h}"].errors) for h in p.horizons}
    table1 = {"horizons": list(p.horizons),
              "joints": {name: [rows[h]["joints"][name] for h in p.horizons] for name in JOINTS},
              "average": [rows[h]["average"] for h in p.horizons]}
    longest = max(p.horizons)
    chain = gamma_nodes(gamma, observed, longest)
    table1["looping"] = {"horizon": longest, **looping(chain, gamma.node_poses(chain), observed)}
    # The same protocol with the "merge" successor (gwr.gamma: merge vectors carry the direction
    # of motion), reported beside the resolution of docs/design.md, which stays the table's.
    merge = GammaGWR(successor="merge").fit(train)
    merged = {h: per_joint(_prediction("merge", observed, merge.node_poses(gamma_nodes(merge, observed, h)),
                                       merge.params_, skip_first=True).errors)["average"] for h in p.horizons}
    merge_chain = gamma_nodes(merge, observed, longest)
    table1["merge_successor"] = {"average": [merged[h] for h in p.horizons],
                                 "looping": looping(merge_chain, merge.node_poses(merge_chain), observed)}
    episodic = EpisodicGWR().fit(train)
    predictions["episodic"] = _prediction("Episodic-GWR", observed,
                                          episodic.node_poses(episodic_nodes(episodic, observed)),
                                          episodic.params_)
    subnode = SubnodeGWR().fit(train)
    score = subnode.score(observed)
    predictions["subnode"] = Prediction("Subnode-GWR", score.expected, score.errors, score.red)
    table2 = {"Gamma-GWR": per_joint(predictions[f"gamma_{GAMMA_TABLE2_HORIZON}"].errors),
              "Episodic-GWR": per_joint(predictions["episodic"].errors),
              "Subnode-GWR": per_joint(score.errors)}
    recalled = episodic_nodes(episodic, observed)
    table2["Episodic-GWR"]["recall"] = {"distinct_nodes": int(len(np.unique(recalled))),
                                        **looping(recalled, episodic.node_poses(recalled), observed)}
    if progress:
        progress(1)
    return table1, table2, predictions


# ----------------------------------------------------- Tables 3 and 4: continual learning
def accuracy(model: SubnodeGWR, obs: Source, avatar: str, execution: str, view: str,
             user: str | None, tempo: list[tuple[str, bool]] | None = None) -> tuple[float, str | None]:
    """Fraction of joints whose flagged status (:func:`joint_verdicts`) equals the ground truth; and
    the followed user. ``tempo`` collects ``(execution, too_fast)`` of every verdict with reps."""
    verdict = judge(model, obs.test(avatar, execution, view), user=user, flag_fraction=obs.protocol.flag_fraction)
    if verdict.too_fast is not None and tempo is not None:
        tempo.append((execution, verdict.too_fast))
    flagged = joint_verdicts(verdict.score, model.params_) if verdict.n_reps is not None else verdict.flagged
    return joint_accuracy(flagged, obs.truth(avatar, execution, view)), verdict.selected_user


def joint_verdicts(score: SequenceScore, params: GWRParams) -> np.ndarray:
    """Which joints (25,) the coach says are wrong: flagged in a rep, or moving in a rep done too fast.

    The ground truth of ``speed`` (:mod:`sim.dataset`) is every joint that moves more than
    ``d_t,pose`` in the squat, since done too fast each is off its correct position at the same
    time; the coach follows the rep's own timing instead and says the rep is too fast, which
    counts for the joints that move in it: more than ``MOVING_FACTOR`` times ``d_t,pose`` along the
    trajectory followed. In the exercise a joint either stays put (the feet) or moves 18 px or
    more; an estimator's trajectory also drifts the planted feet (MediaPipe's ankles and heels by
    5-7 px as the knees bend), which is no motion of the exercise.
    """
    flagged = np.array([score.joints[name].flagged for name in JOINTS])
    if score.too_fast:
        inside = score.expected[score.in_rep]
        moved = np.linalg.norm(inside - score.expected[score.standing_frame], axis=-1).max(axis=0)
        flagged |= moved > MOVING_FACTOR * params.d_pose_px
    return flagged


def tempo_summary(verdicts: list[tuple[str, bool]]) -> dict[str, Any] | None:
    """Share of ``speed`` performances called too fast, and of the others called too fast (wrongly)."""
    if not verdicts:
        return None
    speed = [f for e, f in verdicts if e == "speed"]
    other = [f for e, f in verdicts if e != "speed"]
    return {"speed_too_fast": round(float(np.mean(speed)), 4) if speed else None,
            "others_too_fast": round(float(np.mean(other)), 4) if other else None}


def continual_learning(cfg: SubnodeConfig, obs: Source,
                       progress: Progress | None = None) -> dict[str, Any]:
    """Tables 3 and 4 and the forgetting check for one configuration."""
    p = obs.protocol

    def user_of(avatar: str) -> str | None:
        return None if avatar == p.expert else avatar

    tempo: list[tuple[str, bool]] = []

    def score_all(avatar: str, view: str) -> tuple[dict[str, float], dict[str, str | None]]:
        accs, followed = {}, {}
        for e in p.executions:
            accs[e], followed[e] = accuracy(model, obs, avatar, e, view, user_of(avatar), tempo)
        if progress:
            progress(len(p.executions))
        return accs, followed

    model = cfg.model().fit(obs.train())
    at_learning: dict[str, dict[str, float]] = {}
    enrolments: dict[str, Any] = {}
    for avatar in p.avatars:  # the expert first: its model is the trained network itself
        if avatar != p.expert:
            baseline = obs.baseline(avatar)
            rule = learn_rule(model, baseline)
            result = learn(model, avatar, baseline, force=cfg.always_learn)
            enrolments[avatar] = {"triggered": rule, "learnt": result.triggered,
                                  "first_frame_d_pose_px": round(result.first_frame_d_pose_px, 3),
                                  "selected_before": result.selected_user}
        at_learning[avatar], followed = score_all(avatar, "centered")
        if avatar in enrolments:
            enrolments[avatar]["followed_in_tests"] = sorted({str(u) for u in followed.values()})
    final = {v: {} for v in p.views}
    followed_final: dict[str, Any] = {}
    for view in p.views:
        for avatar in p.avatars:
            final[view][avatar], fol = score_all(avatar, view)
            if view == "centered":
                followed_final[avatar] = sorted({str(u) for u in fol.values()})
    earlier = list(p.avatars[:-1])  # every avatar learned before the last one
    rescored = final["centered"]
    changes = [abs(rescored[a][e] - at_learning[a][e]) for a in earlier for e in p.executions]
    table3 = summarise(at_learning, p.executions)
    table4 = {v: view_summary(final[v], p.executions) for v in p.views}
    return {
        "name": cfg.name, "description": cfg.description,
        "learning_trigger": cfg.learning_trigger, "selection": cfg.selection,
        "param_changes": cfg.param_changes,
        "table3": table3, "table4": table4,
        "table4_average": round(float(np.mean([table4[v]["average"] for v in p.views])), 4),
        "forgetting": {"max_abs_change": round(max(changes, default=0.0), 4),
                       "rescored_after_last": summarise({a: rescored[a] for a in earlier}, p.executions)
                       if earlier else None,
                       "followed_after_last": followed_final},
        "enrolments": enrolments,
        "too_fast": tempo_summary(tempo),
    }


def n_work_units(source: Source) -> int:
    """Units of the progress bar: 1 for Tables 1-2, one per scored sequence for Tables 3-4, DTW, lifelike."""
    p = source.protocol
    per_config = len(p.avatars) * len(p.executions) * (1 + len(p.views))
    per_dtw = len(p.avatars) * len(p.executions) * len(p.views)
    return 1 + len(CONFIGS) * per_config + len(DTW_REFERENCES) * per_dtw + len(source.lifelike())


@dataclass
class Results:
    """Everything the report needs: the JSON tables and the arrays the figures draw."""

    tables: dict[str, Any]
    predictions: dict[str, Prediction]
    observed: np.ndarray  # the expert's test sequence, (n, 25, 3)


def run_experiments(protocol: Protocol | None = None, progress: Progress | None = None,
                    source: Source | None = None) -> Results:
    """All four experiments and the DTW baseline; ``tables`` is what ``DIR/tables.json`` holds.

    ``source`` is where the keypoints come from (default: generated in memory under ``protocol``).
    """
    obs = source if source is not None else Observations((protocol or Protocol()).check())
    p = obs.protocol
    started = time.perf_counter()
    table1, table2, predictions = motion_prediction(obs, progress)
    configs = {c.name: continual_learning(c, obs, progress) for c in CONFIGS}
    dtw = {ref: dtw_tables(obs, reference=ref, progress=progress) for ref in DTW_REFERENCES}
    lifelike = lifelike_table(obs, config(IMPROVED).model, progress, always_learn=config(IMPROVED).always_learn)
    tables = {
        "source": obs.describe(),
        "protocol": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(p).items()},
        "table1": table1, "table2": table2,
        "table3": configs[IMPROVED]["table3"], "table3_paper": configs[PAPER]["table3"],
        "table4": configs[IMPROVED]["table4"], "table4_paper": configs[PAPER]["table4"],
        "forgetting": {name: c["forgetting"]["max_abs_change"] for name, c in configs.items()},
        "headline": IMPROVED, "paper_faithful": PAPER,
        "configs": configs,
        "dtw": dtw,
        "lifelike": lifelike,
    }
    tables["source"] = obs.describe()  # again: reading the data may have found takes missing
    tables["wall_time_s"] = round(time.perf_counter() - started, 2)
    logger.info("experiments done in %.1f s", tables["wall_time_s"])
    return Results(tables, predictions, obs.test(p.expert, "correct", "centered"))
