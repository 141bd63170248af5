"""The report's parts beyond the paper: the data source, the DTW baseline, the lifelike table, their figures."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from gwr.params import GWRParams  # noqa: E402
from sim.experiments import IMPROVED, PAPER  # noqa: E402

logger = logging.getLogger(__name__)

PAPER_TABLE2_GAMMA, PAPER_TABLE2_EPISODIC = 2.885, 1.975


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(r) + " |" for r in rows] + [""]


def source_md(tables: dict[str, Any]) -> list[str]:
    """Where the keypoints came from, in one paragraph."""
    s = tables.get("source") or {"kind": "simulated"}
    if s["kind"] == "simulated":
        text = (f"Simulated keypoints generated in memory (`sim.dataset`), OpenPose-like jitter "
                f"{s.get('jitter_px')} px" + (", frozen over held frames" if s.get("freeze_holds") else "") + ".")
    else:
        est = s.get("estimator")
        seen = (f"rendered (`sim.render`) with camera sensor noise sd {s.get('sensor_noise')} grey levels and seen by "
                f"{est['name']} ({est['package']}, {est['mode']} mode, one fresh estimator per sequence)"
                if est else f"simulated keypoints, jitter {s.get('jitter_px')} px")
        text = f"Dataset folder `{s['path']}` ({s.get('name')}): {seen}. Ground truth: the exact simulated one."
        if s.get("takes_missing"):
            text += (f" The dataset has no {', '.join(s['takes_missing'])} take: the test take stands in for it, "
                     "so training and testing see the same noise draw.")
    return ["## Data", "", text, ""]


def dtw_md(tables: dict[str, Any]) -> list[str]:
    """Tables 3 and 4 of the DTW baseline beside the Subnode-GWR's, measured in the same run."""
    dtw = tables.get("dtw")
    if not dtw:
        return []
    imp, pap = tables["configs"][IMPROVED], tables["configs"][PAPER]
    views = list(imp["table4"])
    rows = [["Subnode-GWR, improved (headline)", _fmt(imp["table3"]["overall"])]
            + [_fmt(imp["table4"][v]["average"]) for v in views] + [_fmt(imp["table4_average"])],
            ["Subnode-GWR, paper-faithful", _fmt(pap["table3"]["overall"])]
            + [_fmt(pap["table4"][v]["average"]) for v in views] + [_fmt(pap["table4_average"])]]
    for ref, label in (("own", "DTW, own baseline (enrolment)"), ("expert", "DTW, expert's recording for all")):
        if ref in dtw:
            d = dtw[ref]
            rows.append([label, _fmt(d["table3"]["overall"])] + [_fmt(d["table4"][v]["average"]) for v in views]
                        + [_fmt(d["table4_average"])])
    execs = list(imp["table3"]["average"])
    exec_rows = [["Subnode-GWR, improved"] + [_fmt(imp["table3"]["average"][e]) for e in execs]]
    if "own" in dtw:
        exec_rows.append(["DTW, own baseline"] + [_fmt(dtw["own"]["table3"]["average"][e]) for e in execs])
    return (["## DTW baseline, same run", "",
             "Per-joint error after dynamic time warping of the attempt onto a reference (`sim.dtw_baseline`: "
             "dtaidistance, whole poses relative to the feet; the project's d_pose with its alignment tolerance on "
             "every matched pair; the same flag rule: red above d_t,pose = 5 px, flagged when red in ≥ "
             f"{tables['protocol']['flag_fraction']:.0%} of the frames). Reference: the expert's training take for "
             "the expert, the avatar's own enrolment take for a new body (the Subnode-GWR's enrolment idea), or "
             "the expert's for everyone. DTW absorbs timing, so it misses the speed error's joints by design; its "
             f"tempo rule (reference duration over the attempt's > {GWRParams().too_fast_tempo}, the tracker's "
             "threshold) is counted in the lifelike "
             "table.", ""]
            + _md_table(["method", "Table 3 mean"] + [f"T4 {v}" for v in views] + ["T4 mean"], rows)
            + _md_table(["Table 3 per execution"] + execs, exec_rows))


def lifelike_md(tables: dict[str, Any]) -> list[str]:
    """The lifelike table: accuracy per variant, same body and new body, Subnode-GWR beside DTW."""
    life = tables.get("lifelike")
    if not life:
        return []
    rows = []
    for name, s in list(life["variants"].items()) + [("**all**", life["overall"])]:
        sub, dtw = s["subnode"], s["dtw"]
        rows.append([name, str(s["cases"]), _fmt(sub["same_body"]), _fmt(sub["new_body"]), _fmt(dtw["same_body"]),
                     _fmt(dtw["new_body"]), _fmt(sub["correct_clean"]), _fmt(dtw["correct_clean"]),
                     _fmt(sub["too_fast_right"]), _fmt(dtw["too_fast_right"])])
    follows = ("takes the performances' time stamps and frame rate" if life["scorer_follows_time"] else
               "is frame-locked (frame i against trajectory step i; it takes no time stamps)")
    return (["## Lifelike performances", "",
             "Each avatar doing each execution under each variant of `sim.lifelike` (lead-in, tempo, pauses, "
             "3 reps with rests, frame rates, scale, wobble), centred. Same body: the expert against the parent "
             "trajectory; new body: every other avatar against its subnodes, enrolled on its enrolment take; DTW "
             "against the same references. Accuracy: joints whose flagged status equals the lifelike ground truth "
             "(speed: no joint red, `too_fast` set). 'correct clean': share of correct performances with no joint "
             "flagged. 'too_fast right': share of verdicts right (set on speed, not on the others); '-' where the "
             f"method reports no reps. The Subnode-GWR's scoring here {follows}.", ""]
            + _md_table(["variant", "cases", "Subnode same", "Subnode new", "DTW same", "DTW new",
                         "Subnode correct clean", "DTW correct clean", "Subnode too_fast right",
                         "DTW too_fast right"], rows)
            + ["![Lifelike accuracy per variant](lifelike.png)", ""])


def noise_findings_md(tables: dict[str, Any]) -> list[str]:
    """Whether the paper's two qualitative findings hold on these keypoints."""
    t1, t2 = tables["table1"], tables["table2"]
    avg = dict(zip(t1["horizons"], t1["average"]))
    out = []
    if 50 in avg and 100 in avg and 10 in avg:
        plateau = abs(avg[50] / avg[100] - 1) < 0.15 and min(avg[50], avg[100]) > 2 * avg[10]
        out.append(f"- **Table 1 plateau at horizons 50 and 100** (the paper: 32.292 px both): {avg[50]:.3f} and "
                   f"{avg[100]:.3f} px: {'appears' if plateau else 'does not appear'} on these keypoints "
                   "(criterion: the two within 15 % of each other, both above twice horizon 10's error).")
    g, e = t2["Gamma-GWR"]["average"], t2["Episodic-GWR"]["average"]
    out.append(f"- **Episodic below Gamma in Table 2** (the paper: {PAPER_TABLE2_EPISODIC} < {PAPER_TABLE2_GAMMA}): "
               f"Episodic-GWR {e:.3f} px, Gamma-GWR {g:.3f} px: {'appears' if e < g else 'does not appear'}.")
    t3 = tables["configs"][IMPROVED]["table3"]["average"]
    worst = min(t3, key=t3.get)
    dtw = (tables.get("dtw") or {}).get("own")
    out.append(f"- **Weakest execution** (Table 3, the product's configuration): `{worst}`, {t3[worst]:.3f}"
               + (f" (DTW: {dtw['table3']['average'][worst]:.3f})" if dtw else "")
               + f"; the others average {np.mean([v for k, v in t3.items() if k != worst]):.3f}.")
    return ["## The paper's qualitative findings on these keypoints", ""] + out + [""]


def figure_lifelike(path: Path, tables: dict[str, Any], save: Any) -> Path | None:
    """Bars: accuracy per lifelike variant, Subnode-GWR and DTW, same body and new body."""
    life = tables.get("lifelike")
    if not life:
        return None
    names = list(life["variants"])
    series = [("Subnode-GWR, same body", "subnode", "same_body", "#1f77b4"),
              ("Subnode-GWR, new body", "subnode", "new_body", "#aec7e8"),
              ("DTW, same body", "dtw", "same_body", "#d62728"), ("DTW, new body", "dtw", "new_body", "#ff9896")]
    fig, ax = plt.subplots(figsize=(max(7.0, 0.7 * len(names) + 2), 4.0))
    width = 0.8 / len(series)
    for k, (label, m, b, colour) in enumerate(series):
        values = [life["variants"][n][m][b] for n in names]
        ax.bar(np.arange(len(names)) + (k - 1.5) * width, [np.nan if v is None else v for v in values], width,
               label=label, color=colour)
    ax.axhline(0.95, color="k", linewidth=0.8, linestyle="--", label="target 0.95")
    ax.set_xticks(range(len(names)), names, rotation=40, ha="right", fontsize=8)
    ax.set_ylim(0, 1.2)
    ax.set_ylabel("per-joint accuracy")
    ax.legend(fontsize=7, ncol=5, loc="upper center")
    ax.set_title("Lifelike performances: accuracy per variant", fontsize=9)
    fig.tight_layout()
    return save(fig, path)


def figure_views(path: Path, tables: dict[str, Any], save: Any) -> Path | None:
    """Bars: Table 3 and each Table 4 view, and Table 3 per execution, for each method of the run."""
    if not tables.get("dtw"):
        return None
    imp, pap = tables["configs"][IMPROVED], tables["configs"][PAPER]
    views = list(imp["table4"])
    execs = list(imp["table3"]["average"])
    methods = [("Subnode-GWR improved", imp, "#1f77b4"), ("Subnode-GWR paper-faithful", pap, "#9467bd"),
               ("DTW own baseline", tables["dtw"]["own"], "#d62728")]
    fig, (left, right) = plt.subplots(1, 2, figsize=(12.0, 3.8), gridspec_kw={"width_ratios": [5, 6]})
    width = 0.8 / len(methods)
    panels = ((left, ["Table 3"] + [f"T4 {v}" for v in views],
               lambda m: [m["table3"]["overall"]] + [m["table4"][v]["average"] for v in views], "per view"),
              (right, execs, lambda m: [m["table3"]["average"][e] for e in execs], "Table 3 per execution"))
    for ax, labels, values_of, title in panels:
        for k, (label, m, colour) in enumerate(methods):
            ax.bar(np.arange(len(labels)) + (k - 1) * width, values_of(m), width, label=label, color=colour)
        ax.axhline(0.95, color="k", linewidth=0.8, linestyle="--")
        ax.axhline(0.93, color="grey", linewidth=0.8, linestyle=":")
        ax.set_xticks(range(len(labels)), labels, fontsize=7, rotation=20, ha="right")
        ax.set_ylim(0, 1.2)
        ax.set_title(title, fontsize=9)
    left.set_ylabel("accuracy")
    left.legend(fontsize=7, ncol=3, loc="upper center")
    fig.suptitle("Continual learning: Subnode-GWR and the DTW baseline, same run (targets 0.95 / 0.93 dashed)",
                 fontsize=9)
    fig.tight_layout()
    return save(fig, path)
