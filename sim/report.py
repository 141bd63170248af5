"""The experiments' report: ``tables.json``, ``report.md`` beside the paper's numbers, PNG figures."""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from gwr.body25 import BONES, JOINTS  # noqa: E402
from gwr.params import GWRParams  # noqa: E402
from gwr.store import atomic_write_bytes  # noqa: E402
from sim.experiments import GAMMA_TABLE2_HORIZON, IMPROVED, PAPER, Results  # noqa: E402
from sim.report_baselines import (  # noqa: E402
    dtw_md,
    figure_lifelike,
    figure_views,
    lifelike_md,
    noise_findings_md,
    source_md,
)

logger = logging.getLogger(__name__)

FIGURE_FRAMES: tuple[int, ...] = (0, 29, 49, 69, 99)  # the paper's frames 1, 30, 50, 70, 100
LOOPING_HORIZONS: tuple[int, ...] = (5, 25, 50)  # the paper's figure first-experiment
EXEC_TITLES = {"correct": "Correct", "arms": "Arms", "head": "Head", "legs": "Legs", "side": "Side",
               "speed": "Speed"}

# The paper's numbers, transcribed from its Tables 1-4 (joints in BODY_25 order).
PAPER_TABLE1_HORIZONS = (1, 5, 10, 25, 50, 100)
PAPER_TABLE1 = dict(zip(JOINTS, (
    (0.349, 3.534, 11.779, 35.306, 71.558, 71.557), (1.292, 3.203, 9.635, 27.266, 55.127, 55.125),
    (0.202, 2.645, 9.118, 27.505, 55.958, 55.958), (0.642, 1.647, 6.086, 19.393, 39.472, 39.467),
    (1.426, 3.637, 9.509, 17.960, 36.368, 36.386), (1.774, 3.384, 9.587, 27.660, 56.118, 56.135),
    (0.693, 2.294, 6.746, 20.407, 40.878, 40.879), (1.947, 3.974, 9.968, 19.540, 38.841, 38.842),
    (2.154, 3.122, 5.905, 15.000, 28.879, 28.879), (1.731, 2.826, 5.740, 14.861, 28.752, 28.753),
    (2.263, 2.701, 3.873, 8.557, 15.784, 15.771), (2.095, 2.058, 2.060, 1.960, 1.867, 1.867),
    (1.908, 2.644, 5.451, 14.485, 28.466, 28.467), (1.972, 2.455, 3.944, 7.908, 14.338, 14.300),
    (1.427, 1.509, 1.830, 2.119, 3.018, 3.015), (1.311, 4.035, 12.249, 36.039, 72.936, 72.945),
    (1.081, 4.111, 12.396, 36.011, 72.610, 72.600), (2.338, 3.977, 10.880, 32.634, 65.945, 65.939),
    (1.859, 3.491, 10.571, 32.553, 66.190, 66.190), (3.689, 3.699, 3.691, 3.735, 3.817, 3.818),
    (0.986, 1.004, 1.094, 1.345, 1.740, 1.744), (3.463, 3.375, 3.330, 3.092, 2.812, 2.810),
    (3.041, 3.033, 3.019, 2.881, 2.740, 2.743), (1.035, 1.058, 1.147, 1.055, 1.115, 1.111),
    (2.738, 2.701, 2.610, 2.374, 1.971, 1.996))))
PAPER_TABLE1_AVERAGE = (1.737, 2.885, 6.489, 16.466, 32.292, 32.292)
PAPER_TABLE2 = dict(zip(JOINTS, (
    (3.534, 1.802, 0.402), (3.203, 1.631, 1.186), (2.645, 1.542, 0.334), (1.647, 1.546, 0.706),
    (3.637, 1.337, 1.450), (3.384, 2.195, 1.728), (2.294, 1.021, 0.611), (3.974, 1.691, 1.868),
    (3.122, 1.884, 2.124), (2.826, 1.338, 1.676), (2.701, 2.120, 2.308), (2.058, 2.119, 2.105),
    (2.644, 1.775, 1.846), (2.455, 1.754, 1.977), (1.509, 1.415, 1.461), (4.035, 1.999, 1.211),
    (4.111, 1.582, 0.846), (3.977, 2.812, 2.319), (3.491, 2.716, 1.936), (3.699, 3.707, 3.708),
    (1.004, 0.966, 0.976), (3.375, 3.523, 3.481), (3.033, 3.054, 3.049), (1.058, 1.045, 1.054),
    (2.701, 2.809, 2.799))))
PAPER_TABLE2_AVERAGE = (2.885, 1.975, 1.726)  # Gamma-GWR, Episodic-GWR, Subnode-GWR
PAPER_TABLE3 = {  # correct, arms, head, legs, side, speed
    "01": (1.0, 1.0, 1.0, 1.0, 1.0, 1.0), "02": (1.0, 1.0, 0.88, 1.0, 0.84, 1.0),
    "03": (1.0, 0.76, 0.92, 1.0, 0.80, 1.0), "04": (1.0, 0.92, 0.48, 1.0, 1.0, 1.0),
    "05": (1.0, 0.52, 0.52, 0.96, 0.88, 1.0), "06": (1.0, 1.0, 0.60, 1.0, 1.0, 1.0),
    "07": (1.0, 1.0, 0.92, 1.0, 0.96, 1.0), "08": (1.0, 0.96, 1.0, 1.0, 1.0, 1.0),
    "09": (1.0, 1.0, 0.36, 1.0, 0.88, 0.08), "10": (1.0, 0.32, 0.48, 1.0, 0.92, 1.0),
}
PAPER_TABLE3_AVERAGE = (1.0, 0.848, 0.716, 0.996, 0.928, 0.908)
PAPER_TABLE3_STD = (0.0, 0.242, 0.250, 0.013, 0.075, 0.291)
PAPER_TABLE4 = {  # per view: correct, arms, head, legs, side, speed, average, std
    "centered": (1.000, 0.848, 0.716, 0.996, 0.928, 0.908, 0.899, 0.106),
    "rotated": (0.724, 0.880, 0.876, 0.996, 0.932, 0.908, 0.886, 0.091),
    "translated": (0.980, 0.860, 0.752, 0.996, 0.920, 0.900, 0.901, 0.089),
    "rotated_translated": (0.812, 0.720, 0.812, 0.988, 0.772, 0.904, 0.835, 0.096),
}
PAPER_EXECUTIONS = ("correct", "arms", "head", "legs", "side", "speed")


# -------------------------------------------------------------------------------- figures
def draw_skeleton(ax: Any, pose: np.ndarray, color: str, red: np.ndarray | None = None, *,
                  width: float = 1.5) -> None:
    """BODY_25 bones of one pose (25, 2|3) in pixels; joints in ``red`` marked red."""
    xy = np.asarray(pose)[:, :2]
    present = np.asarray(pose)[:, 2] > 0 if np.asarray(pose).shape[1] == 3 else np.ones(len(xy), bool)
    for i, j in BONES:
        if present[i] and present[j]:
            ax.plot(xy[[i, j], 0], xy[[i, j], 1], color=color, linewidth=width)
    ax.scatter(xy[present, 0], xy[present, 1], s=6, color=color, zorder=3)
    if red is not None:
        bad = present & red
        ax.scatter(xy[bad, 0], xy[bad, 1], s=18, color="red", zorder=4)


def figure_predictions(path: Path, observed: np.ndarray, rows: list[tuple[str, np.ndarray, np.ndarray]],
                       params: GWRParams, frames: tuple[int, ...] = FIGURE_FRAMES) -> Path:
    """The paper's figure layout: one row per prediction, columns frames 1, 30, 50, 70, 100.

    Observed (OpenPose-like) skeleton green, prediction blue, red where the joint's error
    exceeds ``d_t,pose`` (drawn on the prediction).
    """
    if max(frames) >= len(observed):  # a shorter sequence: the same fractions of it
        frames = tuple(sorted({round(f * (len(observed) - 1) / max(frames)) for f in frames}))
    fig, axes = plt.subplots(len(rows), len(frames), figsize=(2.2 * len(frames), 1.7 * len(rows) + 0.3),
                             squeeze=False)
    for r, (label, predicted, red) in enumerate(rows):
        for c, t in enumerate(frames):
            ax = axes[r, c]
            draw_skeleton(ax, observed[t], "#2ca02c", width=2.0)
            draw_skeleton(ax, predicted[t], "#1f77b4", red[t], width=1.2)
            ax.set_xlim(0, params.width)
            ax.set_ylim(params.height, 0)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"frame {t + 1}", fontsize=9)
            if c == 0:
                ax.set_ylabel(label, fontsize=8)
    fig.suptitle("green: observed, blue: predicted, red: error > d_t,pose", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def figure_heatmap(path: Path, tables: dict[str, Any]) -> Path:
    """Table 3 as heat maps, the improved configuration beside the paper-faithful one."""
    panels = [("improved", tables["table3"]), ("paper-faithful", tables["table3_paper"])]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.2))
    for ax, (title, t3) in zip(np.atleast_1d(axes), panels):
        avatars = list(t3["avatars"])
        execs = list(t3["average"])
        A = np.array([[t3["avatars"][a][e] for e in execs] for a in avatars])
        im = ax.imshow(A, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
        for i in range(A.shape[0]):
            for j in range(A.shape[1]):
                ax.text(j, i, f"{A[i, j]:.2f}", ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(execs)), [EXEC_TITLES.get(e, e) for e in execs], fontsize=8)
        ax.set_yticks(range(len(avatars)), [f"avatar {a}" for a in avatars], fontsize=8)
        ax.set_title(f"Table 3, {title}: mean {t3['overall']:.3f}", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    data = tmp.read_bytes()
    tmp.unlink()
    atomic_write_bytes(path, data)
    return path


# ------------------------------------------------------------------------------- markdown
def _cell(ours: float, paper: float | None) -> str:
    return f"{ours:.3f}" if paper is None else f"{ours:.3f} ({paper:.3f})"


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out + [""]


def _paper_t1(name: str, h: int) -> float | None:
    if h not in PAPER_TABLE1_HORIZONS:
        return None
    return PAPER_TABLE1[name][PAPER_TABLE1_HORIZONS.index(h)]


def table1_md(t1: dict[str, Any]) -> list[str]:
    hs = t1["horizons"]
    rows = [[name] + [_cell(v, _paper_t1(name, h)) for v, h in zip(t1["joints"][name], hs)] for name in JOINTS]
    avg = [PAPER_TABLE1_AVERAGE[PAPER_TABLE1_HORIZONS.index(h)] if h in PAPER_TABLE1_HORIZONS else None
           for h in hs]
    rows.append(["**Average**"] + [_cell(v, p) for v, p in zip(t1["average"], avg)])
    return _md_table(["Gamma-GWR"] + [f"{h}" for h in hs], rows)


def table2_md(t2: dict[str, Any]) -> list[str]:
    archs = ("Gamma-GWR", "Episodic-GWR", "Subnode-GWR")
    rows = [[name] + [_cell(t2[a]["joints"][name], PAPER_TABLE2[name][k]) for k, a in enumerate(archs)]
            for name in JOINTS]
    rows.append(["**Average**"] + [_cell(t2[a]["average"], PAPER_TABLE2_AVERAGE[k]) for k, a in enumerate(archs)])
    return _md_table(["Avatar 01"] + list(archs), rows)


def table3_md(t3: dict[str, Any]) -> list[str]:
    execs = list(t3["average"])

    def paper(row: tuple[float, ...], e: str) -> float | None:
        return row[PAPER_EXECUTIONS.index(e)] if e in PAPER_EXECUTIONS else None

    rows = [[f"Avatar {a}"] + [_cell(t3["avatars"][a][e], paper(PAPER_TABLE3[a], e) if a in PAPER_TABLE3 else None)
                               for e in execs] for a in t3["avatars"]]
    rows.append(["**Average**"] + [_cell(t3["average"][e], paper(PAPER_TABLE3_AVERAGE, e)) for e in execs])
    rows.append(["**Std. Dev.**"] + [_cell(t3["std"][e], paper(PAPER_TABLE3_STD, e)) for e in execs])
    return _md_table(["Centered"] + [EXEC_TITLES.get(e, e) for e in execs], rows)


def table4_md(t4: dict[str, Any]) -> list[str]:
    views = list(t4)
    execs = [k for k in t4[views[0]] if k not in ("average", "std")]

    def paper(v: str, key: str) -> float | None:
        if v not in PAPER_TABLE4:
            return None
        keys = PAPER_EXECUTIONS + ("average", "std")
        return PAPER_TABLE4[v][keys.index(key)] if key in keys else None

    rows = [[EXEC_TITLES.get(e, e)] + [_cell(t4[v][e], paper(v, e)) for v in views] for e in execs]
    rows.append(["**Average**"] + [_cell(t4[v]["average"], paper(v, "average")) for v in views])
    rows.append(["**Std. Dev.**"] + [_cell(t4[v]["std"], paper(v, "std")) for v in views])
    return _md_table(["Variation"] + views, rows)


def _config_rows(configs: dict[str, Any]) -> list[list[str]]:
    rows = []
    for name, c in configs.items():
        views = c["table4"]
        rows.append([f"`{name}`" + (" (headline)" if name == IMPROVED else " (paper)" if name == PAPER else ""),
                     c["learning_trigger"], c["selection"],
                     ", ".join(f"{k}={v}" for k, v in c["param_changes"].items()) or "defaults",
                     f"{c['table3']['overall']:.3f}"]
                    + [f"{views[v]['average']:.3f}" for v in views]
                    + [f"{c['table4_average']:.3f}", f"{c['forgetting']['max_abs_change']:.3f}"])
    return rows


def findings_md(tables: dict[str, Any]) -> list[str]:
    """What the numbers say, computed from them (no claim here is hard-coded)."""
    t1, t2, paper = tables["table1"], tables["table2"], tables["configs"][PAPER]
    out = ["## Findings", ""]
    avg = dict(zip(t1["horizons"], t1["average"]))
    loop = t1["looping"]
    if loop["period"]:
        out.append(f"- **Gamma-GWR looping.** The chain of {loop['horizon']} predictions from frame 1 "
                   f"enters a cycle of {loop['period']} node(s) from frame {loop['from_frame'] + 1} on; its "
                   f"poses are nearest to observed frames {', '.join(str(f + 1) for f in loop['nearest_observed_frames'])}. "
                   "The paper sees the chain stuck at the first halting point (the bottom); here the squat's "
                   "descent and ascent pass through the same poses (the motion is symmetric), so a context "
                   "learned on the way down also matches on the way up and the chain cycles there.")
    if 50 in avg and 100 in avg:
        ratio = avg[50] / avg[100]
        out.append(f"- **Plateau.** Horizon 50: {avg[50]:.3f} px, horizon 100: {avg[100]:.3f} px "
                   f"(ratio {ratio:.2f}; the paper: 32.292 both). "
                   + ("Reproduced." if abs(ratio - 1) < 0.15 else
                      "Not reproduced: with re-anchoring at frame 51 the second half is predicted from a "
                      "different anchor than the single chain of horizon 100, and the two chains do not end "
                      "in the same loop; the paper's plateau needs both chains stuck at the same pose."))
    order = sorted(("Gamma-GWR", "Episodic-GWR", "Subnode-GWR"), key=lambda a: t2[a]["average"])
    rec = t2["Episodic-GWR"]["recall"]
    out.append(f"- **Table 2 ordering** (best first): {' < '.join(a + ' ' + format(t2[a]['average'], '.3f') for a in order)} "
               "(the paper: Subnode-GWR 1.726 < Episodic-GWR 1.975 < Gamma-GWR 2.885). The Episodic-GWR's "
               f"free-running recall visits {rec['distinct_nodes']} distinct nodes for 100 frames: it excludes "
               "self-links, so it skips every held frame (10 + 15 + 15 of the 100 here) and runs ahead of the "
               "avatar, the asynchrony the paper describes, larger here because the holds are longer"
               + (f"; it ends in a {rec['period']}-node cycle from frame {rec['from_frame'] + 1}." if rec["period"] else "."))
    silent = {a: e for a, e in paper["enrolments"].items() if not e["triggered"]}
    if silent:
        listed = ", ".join(f"{a} ({e['first_frame_d_pose_px']:.1f} px, then follows "
                           f"{'the parent' if e['followed_in_tests'] == ['None'] else 'subnodes of ' + '/'.join(e['followed_in_tests'])})"
                           for a, e in silent.items())
        out.append(f"- **Why the paper-faithful method falls short (Table 3 mean {paper['table3']['overall']:.3f}).** "
                   f"Learning triggers on the mean first-frame d_pose > d_t,learning = 15 px, and "
                   f"{len(silent)} of {len(paper['enrolments'])} new avatars stay below it: {listed}. "
                   "Their bodies differ from the followed trajectory by more than d_t,pose = 5 px at some joints "
                   "(typically head and arms), so those joints are red in every execution, the correct one "
                   "included: the wrong subnode (or none) is picked on the first frame, the failure the paper "
                   "reports for avatar 09. The product's configuration learns every baseline, as its sessions "
                   "enrol (the `any_joint` rule, learn when any first-frame joint exceeds d_t,pose, still fires "
                   "for only some of them through an estimator: a standing pose hides most of a body's "
                   "proportions), with `selection='user'` (the product knows who enrolled).")
    imp = tables["configs"][IMPROVED]
    no_roll = tables["configs"].get("no_roll")
    if no_roll and "rotated" in imp["table4"]:
        out.append(f"- **Rotated views.** The improved configuration keeps the roll tolerance (max_roll_deg=5), "
                   "measured once on the standing first frame and held for the performance, and scores "
                   f"{imp['table4']['rotated']['average']:.3f} (rotated) and "
                   f"{imp['table4'].get('rotated_translated', {}).get('average', float('nan')):.3f} (rotated + "
                   "translated). A roll fitted on every frame read the yaw of a squatting body (its knees move "
                   "sideways) as a camera roll of 1-2° and swung the head by 5-7 px; a camera's roll does not "
                   "change during a rep, so it is now measured when standing. Without any roll tolerance "
                   f"(`no_roll`): {no_roll['table4']['rotated']['average']:.3f} and "
                   f"{no_roll['table4'].get('rotated_translated', {}).get('average', float('nan')):.3f}.")
    out.append("- **Forgetting.** Max absolute change of an earlier avatar's accuracy after the last one is "
               + ", ".join(f"`{n}` {f:.3f}" for n, f in tables["forgetting"].items()) + ".")
    return out + [""]


def protocol_md(tables: dict[str, Any]) -> list[str]:
    p = tables["protocol"]
    return [
        "## Protocol", "",
        f"- Data (see above): {len(p['avatars'])} avatars × {len(p['executions'])} executions × "
        f"{len(p['views'])} views, {p['n_frames']} frames. Distinct noise draws (takes): expert training "
        f"sequence seed {p['train_seed']}, enrolment baselines seed {p['baseline_seed']}, test sequences seed "
        f"{p['test_seed']}."
        + (" The jitter is frozen over bit-identical held frames: identical rendered frames give identical "
           "OpenPose keypoints, so a held pose is observed as held."
           if p["freeze_holds"] and p["jitter_px"] else ""),
        "- Errors: the project's per-joint d_pose (`gwr.feedback.joint_errors`, with its alignment "
        "tolerance), in pixels of the 480×320 frame, for every architecture.",
        f"- Table 1: Gamma-GWR (K = 5) trained on avatar {p['expert']}'s correct centred sequence, tested on "
        "another noise draw of it. Horizon n: at frames 1, n+1, 2n+1, ... the BMU of the observed pose (with "
        "the recurrent context of the observed frames before it) is the anchor; the next n frames get the 1st .. "
        "n-th chained successor (`predict_chain`). Frames 2..100 are scored (frame 1 has no prediction).",
        f"- Table 2: Gamma-GWR as Table 1 with n = {GAMMA_TABLE2_HORIZON}; Episodic-GWR free-running recall "
        "from the BMU of frame 1, recalled node i against frame i (held at the last node if recall stops); "
        "Subnode-GWR trajectory replay (`SubnodeGWR.score`, frame i against trajectory step i).",
        f"- Table 3: Subnode-GWR trained on avatar {p['expert']}; avatars learned in turn with `learn_user` on "
        "their correct centred baseline; each avatar's six centred tests scored right after it is learned "
        f"(avatar {p['expert']} right after training). Accuracy = fraction of the 25 joints whose flagged "
        f"status (red in ≥ {p['flag_fraction']:.0%} of frames) equals the ground truth under the same rule "
        "(`ground_truth()['red_frames']`: deviation from the same avatar's correct execution in the same view "
        "> 5 px, noiseless). Std. dev. with ddof = 1 (as the paper's). Forgetting: the earlier avatars "
        "re-scored after the last is learned.",
        "- Table 4: the final model (all avatars enrolled on centred baselines) scored in each view; per view "
        "the per-execution means over avatars, their mean and std (ddof = 1) over executions.",
        f"- The expert (avatar {p['expert']}) is scored with `user=None`; with `selection='user'` every other "
        "avatar is scored with its own id.",
        "",
    ]


def report_md(tables: dict[str, Any]) -> str:
    imp, pap = tables["configs"][IMPROVED], tables["configs"][PAPER]
    t1 = tables["table1"]
    source = tables.get("source") or {}
    seen = (f", seen by {source['estimator']['name']}" if source.get("estimator") else "")
    lines = [f"# Subnode-GWR experiments on the Virtual-Squat dataset{seen}", "",
             "Every cell: ours (the paper's). Headline numbers:", ""]
    dtw, life = tables.get("dtw") or {}, tables.get("lifelike")
    lines += _md_table(["", "ours", "paper"], [
        ["Table 1 average, horizons " + "/".join(map(str, t1["horizons"])), " / ".join(f"{v:.2f}" for v in t1["average"]),
         " / ".join(f"{v:.2f}" for v in PAPER_TABLE1_AVERAGE)],
        *([["Table 1 average, Gamma-GWR with the 'merge' successor",
             " / ".join(f"{v:.2f}" for v in t1["merge_successor"]["average"]),
             " / ".join(f"{v:.2f}" for v in PAPER_TABLE1_AVERAGE)]] if "merge_successor" in t1 else []),
        ["Table 2 average Gamma / Episodic / Subnode",
         " / ".join(f"{tables['table2'][a]['average']:.3f}" for a in ("Gamma-GWR", "Episodic-GWR", "Subnode-GWR")),
         " / ".join(f"{v:.3f}" for v in PAPER_TABLE2_AVERAGE)],
        ["Table 3 mean, improved (headline)", f"{imp['table3']['overall']:.3f}", "0.899"],
        ["Table 3 mean, paper-faithful", f"{pap['table3']['overall']:.3f}", "0.899"],
        ["Table 4 mean over views, improved", f"{imp['table4_average']:.3f}", "0.880"],
        ["Table 4 mean over views, paper-faithful", f"{pap['table4_average']:.3f}", "0.880"],
        *([["Table 3 mean / Table 4 mean, DTW baseline (own baseline)",
            f"{dtw['own']['table3']['overall']:.3f} / {dtw['own']['table4_average']:.3f}", "-"]]
          if "own" in dtw else []),
        *([["Lifelike accuracy, Subnode-GWR / DTW", f"{life['overall']['subnode']['all']:.3f} / "
            f"{life['overall']['dtw']['all']:.3f}", "-"]] if life else []),
        ["wall time", f"{tables['wall_time_s']:.1f} s", "-"],
    ])
    lines += source_md(tables)
    lines += protocol_md(tables)
    lines += ["## Table 1: Gamma-GWR, error (px) per number of predictions", ""] + table1_md(t1)
    lines += ["![Gamma-GWR looping](gamma_looping.png)", ""]
    lines += ["## Table 2: per-joint error (px), avatar 01", ""] + table2_md(tables["table2"])
    lines += ["![GWR variants](comparison.png)", ""]
    lines += ["## Table 3: continual learning, centred, improved configuration (headline)", ""]
    lines += table3_md(tables["table3"])
    lines += ["## Table 3: paper-faithful configuration", ""] + table3_md(tables["table3_paper"])
    lines += ["![Table 3 heat map](table3_heatmap.png)", ""]
    lines += ["## Table 4: views, improved configuration (headline)", ""] + table4_md(tables["table4"])
    lines += ["## Table 4: paper-faithful configuration", ""] + table4_md(tables["table4_paper"])
    views = list(imp["table4"])
    lines += ["## All configurations measured", ""]
    lines += _md_table(["configuration", "trigger", "selection", "params", "Table 3 mean"]
                       + [f"T4 {v}" for v in views] + ["T4 mean", "forgetting"], _config_rows(tables["configs"]))
    lines += [f"- `{n}`: {c['description']}" for n, c in tables["configs"].items()] + [""]
    lines += dtw_md(tables)
    lines += ["![Subnode-GWR and DTW per view](views.png)", ""] if dtw else []
    lines += lifelike_md(tables)
    lines += findings_md(tables)
    lines += noise_findings_md(tables)
    return "\n".join(lines) + "\n"


def write_report(out: Path, results: Results) -> dict[str, Path]:
    """Write ``tables.json``, ``report.md`` and the PNG figures into ``out``; return their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tables = results.tables
    params = GWRParams()
    paths = {"tables": out / "tables.json", "report": out / "report.md"}
    atomic_write_bytes(paths["tables"], json.dumps(tables, indent=1, allow_nan=False).encode("utf-8"))
    atomic_write_bytes(paths["report"], report_md(tables).encode("utf-8"))
    pr = results.predictions
    looping_rows = [(pr[f"gamma_{h}"].label, pr[f"gamma_{h}"].predicted, pr[f"gamma_{h}"].red)
                    for h in LOOPING_HORIZONS if f"gamma_{h}" in pr]
    paths["gamma_looping"] = figure_predictions(out / "gamma_looping.png", results.observed, looping_rows, params)
    comparison = [(pr[k].label, pr[k].predicted, pr[k].red)
                  for k in (f"gamma_{GAMMA_TABLE2_HORIZON}", "episodic", "subnode")]
    paths["comparison"] = figure_predictions(out / "comparison.png", results.observed, comparison, params)
    paths["table3_heatmap"] = figure_heatmap(out / "table3_heatmap.png", tables)
    for name, draw in (("views", figure_views), ("lifelike", figure_lifelike)):
        drawn = draw(out / f"{name}.png", tables, _save)
        if drawn is not None:
            paths[name] = drawn
    logger.info("report written to %s", out)
    return paths
