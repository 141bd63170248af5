"""Phase tracking, measured: which way to follow a person along the trajectory, and what it costs.

On lifelike performances (``sim.lifelike``: lead-in, tempo 0.7-1.4, pauses, 3 reps, 8-15 fps,
scale, wobble; the five errors; the expert's body and a new body with its baseline), four ways
of choosing which trajectory step each frame is compared with, scored by the same rule
(``gwr.scoring.frame_errors``, a joint flagged when red in >= 10 % of the rep's frames):

- ``frame_locked``: frame i against step i (the paper's replay, the first round's product);
- ``greedy``: each frame the best step within the forward band of the last one, the same robust
  cost as the tracker, no belief;
- ``live``: the tracker's forward filter (``PhaseTracker``) for every frame;
- ``live_rep``: what the service reports at a rep's end: the rep's frames placed again by
  ``gwr.phase.refine`` (Viterbi within a few steps of the live phases);
- ``offline``: the tracker's Viterbi path (``align``, what ``coach feedback`` runs).

Reported: per-joint accuracy (too_fast must match for the ``speed`` execution, else the whole
sequence counts wrong), reps found against the truth, tempo error, and microseconds per frame of
the live tracker beside one ``joint_errors`` call measured in the same run. JSON in
``bench/results/phase.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gwr.body25 import JOINTS  # noqa: E402
from gwr.feedback import body_scale, joint_errors, joint_thresholds, red_joints, sequence_roll  # noqa: E402
from gwr.filters import OneEuroFilter  # noqa: E402
from gwr.parts import PartObserver  # noqa: E402
from gwr.phase import PhaseReference, PhaseTracker, refine  # noqa: E402
from gwr.reps import RepCounter  # noqa: E402
from gwr.scoring import frame_errors, prepare  # noqa: E402
from gwr.subnode import SubnodeGWR  # noqa: E402
from gwr.verdict import flagged_joints, too_fast  # noqa: E402
from sim.avatars import make_avatar  # noqa: E402
from sim.dataset import generate  # noqa: E402
from sim.lifelike import perform  # noqa: E402
from sim.motions import EXECUTIONS  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "phase.json"
NEW_BODY = make_avatar("new", 1.58, 27.0, leg_ratio=1.08, arm_ratio=0.9, shoulder_ratio=1.1, hip_ratio=1.15)
METHODS = ("frame_locked", "greedy", "live", "live_rep", "offline")


def greedy_path(ref: PhaseReference, keypoints: np.ndarray, standing: np.ndarray, times: np.ndarray,
                scale: float) -> np.ndarray:
    """Each frame the cheapest state within the forward band of the last (or back to the start)."""
    obs = PartObserver(standing, scale, ref.part_range)
    state, out = 0, np.zeros(len(keypoints))
    start_states = ref._start_region
    for i, kp in enumerate(keypoints):
        dt = times[i] - times[i - 1] if i else 1.0 / ref.fps
        band = ref.band(dt if dt > 0 else 1.0 / ref.fps)
        cand = np.unique(np.concatenate((np.arange(state, min(state + band, ref.n_states - 1) + 1),
                                         start_states if state >= ref._end_region[0] else [])))
        cost = ref.cost(*obs.displacement(kp), cand.astype(int))
        state = int(cand[int(np.argmin(cost))])
        out[i] = ref.states[state]
    return out


def live_path(ref: PhaseReference, keypoints: np.ndarray, standing: np.ndarray, times: np.ndarray,
              scale: float) -> np.ndarray:
    tracker, filt = PhaseTracker(ref, standing, scale), OneEuroFilter()
    return np.array([tracker.update(filt.update(k, t), t).phase for k, t in zip(keypoints, times)])


def judge(model: SubnodeGWR, user: str | None, perf: Any, method: str) -> dict[str, Any]:
    params = model.params_
    if method == "offline":
        score = model.score(perf.keypoints, user=user, stamps=perf.stamps)
        flagged = np.array([j in score.flagged for j in JOINTS])
        return {"flagged": flagged, "reps": len(score.reps), "tempos": [r.tempo for r in score.reps],
                "too_fast": score.too_fast}
    rec = prepare(perf.keypoints, perf.stamps, standing_like=model.reference_poses()[0], params=params)
    chosen = model.select(rec.window, "squat", user)
    expected = chosen.expected
    scale = body_scale(rec.standing, expected[0], params)
    ref = PhaseReference(expected, model.exercise_fps())
    if method == "frame_locked":
        phase = np.minimum(np.arange(len(perf.keypoints)), len(expected) - 1).astype(float)
    elif method == "greedy":
        phase = greedy_path(ref, rec.keypoints, rec.standing, rec.times, scale)
    else:
        phase = live_path(ref, perf.keypoints, rec.standing, rec.times, scale)
    roll = sequence_roll(rec.standing, expected[0], params)
    if method == "live_rep":
        counter = RepCounter(ref)
        for i, (p, t) in enumerate(zip(phase, rec.times)):
            counter.update(float(p), float(t), i)
        phase = phase.copy()
        for span in counter.spans:
            sl = slice(span.start_frame, span.end_frame + 1)
            phase[sl] = refine(ref, rec.keypoints[sl], rec.standing, rec.times[sl], scale, phase[sl])
    errors = frame_errors(rec.keypoints, expected, phase, params, roll, scale)
    red = red_joints(errors, params, joint_thresholds(params, None))
    counter = RepCounter(ref)
    spans = []
    for i, (p, t) in enumerate(zip(phase, rec.times)):
        counter.update(float(p), float(t), i)
    counter.close(len(phase) - 1)
    spans = counter.spans
    if method == "frame_locked" or not spans:
        flagged = flagged_joints(red)
        fast = False
    else:
        flagged = np.zeros(25, bool)
        for s in spans:
            flagged |= flagged_joints(red[s.start_frame:s.end_frame + 1])
        fast = any(too_fast(s.tempo, params) for s in spans)
    return {"flagged": flagged, "reps": len(spans), "tempos": [s.tempo for s in spans], "too_fast": fast}


def evaluate(variants: list[str]) -> dict[str, Any]:
    model = SubnodeGWR(random_state=0, learning_trigger="any_joint", selection="user").fit(
        generate("01", "correct", jitter_px=1.0))
    model.learn_user("new", generate(NEW_BODY, "correct", jitter_px=1.0, seed=1), force=True)
    rows: dict[str, dict[str, list[float]]] = {m: {"accuracy": [], "reps_right": [], "tempo_error": []} for m in METHODS}
    per_variant: dict[str, dict[str, list[float]]] = {m: {} for m in METHODS}
    for body, user in (("01", None), (NEW_BODY, "new")):
        for variant in variants:
            for execution in EXECUTIONS:
                perf = perform(body, execution, variant, seed=3)
                for m in METHODS:
                    v = judge(model, user, perf, m)
                    acc = float(np.mean(v["flagged"] == perf.truth_red)) if v["too_fast"] == perf.too_fast else 0.0
                    rows[m]["accuracy"].append(acc)
                    per_variant[m].setdefault(variant, []).append(acc)
                    rows[m]["reps_right"].append(float(v["reps"] == len(perf.reps)))
                    if v["reps"] == len(perf.reps):
                        rows[m]["tempo_error"] += [abs(a / b - 1) for a, b in zip(v["tempos"], perf.tempos)]
    return {m: {"accuracy": round(float(np.mean(r["accuracy"])), 4),
                "reps_right": round(float(np.mean(r["reps_right"])), 4),
                "tempo_error_median": round(float(np.median(r["tempo_error"])), 4) if r["tempo_error"] else None,
                "per_variant": {k: round(float(np.mean(v)), 3) for k, v in per_variant[m].items()}}
            for m, r in rows.items()}


def timing(n_frames: int) -> dict[str, Any]:
    """Microseconds per frame: filter + tracker, beside one joint_errors call, interleaved."""
    X = generate("01", "correct", jitter_px=1.0)
    model = SubnodeGWR(random_state=0).fit(X)
    E = model.reference_poses()
    ref = PhaseReference(E)
    tracker, filt = PhaseTracker(ref, X[0]), OneEuroFilter()
    track, base = [], []
    for i in range(n_frames):
        k, t = X[i % len(X)], i / 30.0
        t0 = time.perf_counter()
        tracker.update(filt.update(k, t), t)
        t1 = time.perf_counter()
        joint_errors(k[None], E[i % len(E)][None], model.params_, roll=0.0)
        t2 = time.perf_counter()
        track.append(t1 - t0)
        base.append(t2 - t1)
    track_us, base_us = np.array(track[200:]) * 1e6, np.array(base[200:]) * 1e6

    def stats(a: np.ndarray) -> dict[str, float]:
        return {"p50_us": round(float(np.percentile(a, 50)), 1), "p99_us": round(float(np.percentile(a, 99)), 1)}
    return {"tracker_and_filter": stats(track_us), "joint_errors_one_frame": stats(base_us),
            "ratio_p50": round(float(np.percentile(track_us, 50) / np.percentile(base_us, 50)), 2),
            "frames": n_frames}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", default="lead_in,tempo_0.7,tempo_1.4,pause_bottom,three_reps,fps_8,fps_10,"
                                               "fps_15,scale_0.9,scale_1.1,wobble,everything")
    parser.add_argument("--frames", type=int, default=3000, help="frames timed")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    started = time.time()
    result = {"methods": evaluate(args.variants.split(",")), "timing": timing(args.frames),
              "load_average_1_5_15": list(os.getloadavg()), "seconds": None,
              "when": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    result["seconds"] = round(time.time() - started, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, args.out)
    for m, r in result["methods"].items():
        print(f"{m:<13} accuracy {r['accuracy']:.3f}  reps right {r['reps_right']:.3f}  "
              f"tempo error (median) {r['tempo_error_median']}")
    t = result["timing"]
    print(f"live tracker + filter: p50 {t['tracker_and_filter']['p50_us']} us, p99 {t['tracker_and_filter']['p99_us']}"
          f" us; one joint_errors call p50 {t['joint_errors_one_frame']['p50_us']} us (ratio {t['ratio_p50']}); "
          f"load {result['load_average_1_5_15']}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
