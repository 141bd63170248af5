"""``coach record``, measured: how long a 10 s video takes, and whether to learn the best rep or a consensus.

- ``timing``: a rendered 3-rep demonstration, 10 s at 30 fps (``sim.video``), through ``coach record
  --from VIDEO`` in a fresh process (MediaPipe included), beside ``coach pose`` on the same video in the
  same run (the estimator alone: the baseline). Wall and CPU seconds of each; the issue's target is
  ``coach record`` < 15 s on this machine.
- ``keep``: each rep of a demonstration held out in turn; a model learnt from the others' best rep
  (the medoid) and one from their consensus (every rep averaged at the medoid's steps), the held-out
  rep scored by each as ``coach feedback`` scores (``SubnodeGWR.score``): its mean joint error over
  the rep's frames and the joints flagged. On lifelike keypoints (4 reps at tempos 0.85-1.15,
  1.5 px of correlated wobble, three bodies), the same with rep 2 squatting 8 px shallower (the
  correct reps scored: does the consensus carry the odd rep into the reference?), and on MediaPipe
  over a rendered 4-rep video.

JSON in ``bench/results/record.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from adapters.openpose import read_sequence  # noqa: E402
from controller.models import coaching_model  # noqa: E402
from gwr.body25 import INDEX  # noqa: E402
from gwr.demonstration import KEEPS, analyse  # noqa: E402
from sim.lifelike import Variant, perform  # noqa: E402
from sim.video import demonstration_video  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "record.json"
COACH = [sys.executable, "-m", "controller.cli"]
TEN_SECONDS = Variant("three_in_10s", lead_in_s=1.0, rest_s=0.75, tail_s=0.75, reps=3, tempo=(1.1, 1.0, 1.2))
SHALLOWER_PX = 8.0
KEEP_VARIANT = Variant("four_reps", lead_in_s=1.0, rest_s=1.0, tail_s=1.0, reps=4, tempo=(1.0, 0.85, 1.15, 1.0),
                       wobble_px=1.5)


def _timed(args: list[str]) -> dict[str, float]:
    """Wall and CPU seconds of one command run in a child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, cwd=Path(__file__).resolve().parents[1])
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": round(wall, 2), "cpu_s": round(cpu, 2)}


def timing(root: Path, repeats: int) -> dict[str, Any]:
    video = demonstration_video(root / "ten_seconds.mp4", TEN_SECONDS, walk=False)
    record, pose = [], []
    for i in range(repeats):
        pose.append(_timed(COACH + ["pose", str(video.path), "--out", str(root / f"pose{i}")]))
        record.append(_timed(COACH + ["record", "--exercise", "squat", "--from", str(video.path),
                                      "--model", str(root / f"model{i}.npz"), "--json"]))
    best = min(record, key=lambda r: r["wall_s"])
    return {"video": {"frames": video.n_frames, "fps": video.fps, "seconds": round(video.n_frames / video.fps, 2),
                      "reps": len(video.performance.reps)},
            "record": record, "pose": pose, "record_best_wall_s": best["wall_s"],
            "record_over_pose_wall": round(best["wall_s"] / min(p["wall_s"] for p in pose), 3),
            "target_s": 15.0, "cores": os.cpu_count(), "load_average": os.getloadavg()}


def held_out(keypoints: np.ndarray, fps: float) -> dict[str, list[dict[str, float]]]:
    """Leave-one-out over the reps of one demonstration (module docstring)."""
    demo = analyse(keypoints, fps=fps)
    out: dict[str, list[dict[str, float]]] = {k: [] for k in KEEPS}
    for k, rep in enumerate(demo.reps):
        others = [r for j, r in enumerate(demo.reps) if j != k]
        rest = np.concatenate([keypoints[r.first_frame:r.last_frame + 1] for r in others])
        sub = analyse(rest, fps=fps)
        attempt = keypoints[rep.first_frame:rep.last_frame + 1]
        for keep in KEEPS:
            model = coaching_model().fit(sub.training(keep), "squat", fps=fps)
            score = model.score(attempt, "squat", fps=fps)
            inside = score.errors[score.in_rep]
            out[keep].append({"rep": rep.index, "reps_scored": len(score.reps),
                              "mean_error_px": round(float(np.nanmean(inside)), 3) if inside.size else None,
                              "flagged": len(score.flagged)})
    return out


def with_a_shallower_rep(keypoints: np.ndarray, rep: tuple[int, int], px: float) -> np.ndarray:
    """``keypoints`` with the hips of one rep ``px`` higher at its bottom (a shallower squat)."""
    out = keypoints.copy()
    a, b = rep
    hip = out[a:b + 1, INDEX["MidHip"], 1]
    depth = np.clip((hip - hip[0]) / max(float(np.ptp(hip)), 1.0), 0.0, 1.0)
    for joint in ("MidHip", "RHip", "LHip", "RKnee", "LKnee"):
        out[a:b + 1, INDEX[joint], 1] -= px * depth
    return out


def _mean(rows: list[dict[str, Any]], name: str) -> float:
    return round(float(np.mean([r[name] for r in rows])), 3)


def keep_comparison(root: Path) -> dict[str, Any]:
    cases: dict[str, Any] = {}
    for avatar in ("01", "04", "08"):
        perf = perform(avatar, "correct", KEEP_VARIANT, seed=3)
        cases[f"lifelike_{avatar}"] = held_out(perf.keypoints, perf.fps)
        # one rep 8 px shallower at the hips: does the consensus carry it into the reference?
        odd = with_a_shallower_rep(perf.keypoints, perf.reps[1], SHALLOWER_PX)
        scored = held_out(odd, perf.fps)
        cases[f"lifelike_{avatar}_one_shallower"] = {k: [r for r in v if r["rep"] != 2] for k, v in scored.items()}
    video = demonstration_video(root / "four_reps.mp4", KEEP_VARIANT, walk=False)
    subprocess.run(COACH + ["pose", str(video.path), "--out", str(root / "four_reps")], check=True,
                   capture_output=True, cwd=Path(__file__).resolve().parents[1])
    cases["mediapipe_01"] = held_out(read_sequence(root / "four_reps").keypoints, video.fps)
    summary = {}
    for keep in KEEPS:
        rows = [r for case in cases.values() for r in case[keep] if r["mean_error_px"] is not None]
        odd = [r for name, case in cases.items() if name.endswith("_one_shallower") for r in case[keep]]
        summary[keep] = {"mean_error_px": _mean(rows, "mean_error_px"), "flagged_per_rep": _mean(rows, "flagged"),
                         "reps_scored_ok": sum(r["reps_scored"] == 1 for r in rows), "held_out": len(rows),
                         "with_a_shallower_rep_mean_error_px": _mean(odd, "mean_error_px")}
    return {"cases": cases, "summary": summary}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--only", choices=("timing", "keep"))
    args = parser.parse_args()
    results: dict[str, Any] = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    with tempfile.TemporaryDirectory() as tmp:
        if args.only in (None, "timing"):
            results["timing"] = timing(Path(tmp), args.repeats)
            t = results["timing"]
            print(f"coach record on a {t['video']['seconds']} s, {t['video']['fps']:g} fps, 3-rep video: "
                  f"best {t['record_best_wall_s']} s wall (target < 15 s); {t['record_over_pose_wall']}x coach pose")
        if args.only in (None, "keep"):
            results["keep"] = keep_comparison(Path(tmp))
            for keep, s in results["keep"]["summary"].items():
                print(f"  keep={keep:<9} held-out rep: mean error {s['mean_error_px']} px, "
                      f"{s['flagged_per_rep']} joints flagged per rep, {s['reps_scored_ok']}/{s['held_out']} counted")
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
