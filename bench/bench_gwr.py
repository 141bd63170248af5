"""Benchmark of the GWR core (``make bench``; not part of ``make test``).

Measures, on avatar 01's correct squat (100 BODY_25 frames) at the paper's parameters and the
default epoch count:

- training time of each variant (median of several fits), and in the same run the same
  training done by a plain per-node Python loop (:mod:`tests.naive_gwr`, the public toolboxes'
  style), as a ratio; the loop's node count and trajectory are checked against the fast one;
- per-frame scoring latency: ``joint_errors`` on one frame, p50/p99 over many calls, beside the
  general alignment (the path of a frame with a joint missing) on the same frames, interleaved,
  as a ratio; the first-frame ``select`` among the parent and several users' subnodes, and one
  batched call over many robots;

writes ``bench/results/gwr.json`` and prints a short summary. Targets (the issue): Subnode-GWR
training under 0.2 s and at least 10× faster than the loop; one frame scored in under 100 µs p99.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from gwr.episodic import EpisodicGWR  # noqa: E402
from gwr.feedback import aligned_errors, joint_errors, present_mask, sequence_roll  # noqa: E402
from gwr.gamma import GammaGWR  # noqa: E402
from gwr.params import GWRParams  # noqa: E402
from gwr.subnode import SubnodeGWR  # noqa: E402
from sim.dataset import generate  # noqa: E402
from tests.naive_gwr import NaiveGWR  # noqa: E402 (the tests' per-node reference, timed here too)

TARGET_TRAIN_S = 0.2
TARGET_SPEEDUP = 10.0
TARGET_P99_US = 100.0
RESULTS = HERE / "results" / "gwr.json"


def timed(fn: Callable[[], Any], repeats: int) -> tuple[list[float], Any]:
    """Wall-clock seconds of ``repeats`` calls of ``fn`` and its last result."""
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return times, result


def summary(times: list[float]) -> dict[str, float]:
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "runs": len(times)}


def latency_samples(fn: Callable[[], Any], n: int, warmup: int = 50) -> np.ndarray:
    """The time of each of n single calls, in microseconds."""
    for _ in range(warmup):
        fn()
    samples = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn()
        samples[i] = (time.perf_counter_ns() - t0) / 1e3
    return samples


def percentiles(samples: np.ndarray) -> dict[str, float]:
    """p50/p99/max of call times in microseconds, and the number of calls."""
    return {"p50_us": float(np.percentile(samples, 50)), "p99_us": float(np.percentile(samples, 99)),
            "max_us": float(samples.max()), "calls": len(samples)}


def latency_us(fn: Callable[[], Any], n: int, warmup: int = 50) -> dict[str, float]:
    """p50/p99/max of single calls, in microseconds."""
    return percentiles(latency_samples(fn, n, warmup))


def bench_training(X: np.ndarray, repeats: int, naive_repeats: int) -> dict[str, Any]:
    poses = X[..., :2]
    variants: dict[str, Callable[[], Any]] = {
        "subnode": lambda: SubnodeGWR().fit(X),
        "gamma": lambda: GammaGWR().fit(poses),
        "episodic": lambda: EpisodicGWR().fit(poses),
    }
    out: dict[str, Any] = {}
    for name, fit in variants.items():
        times, model = timed(fit, repeats)
        out[name] = {**summary(times), "n_nodes": model.n_nodes_, "n_insertions": model.n_insertions_}
    # The loop and the fast fit alternate, so that a change of machine load during the run
    # (other processes) weighs on both sides of the ratio alike.
    # Both fit the same poses: (n, 25, 2), which SubnodeGWR takes as they are (with confidences it
    # would smooth them first).
    poses = X[..., :2]
    naive_times, fast_times = [], []
    for _ in range(naive_repeats):
        t, naive = timed(lambda: NaiveGWR(GWRParams()).fit(poses), 1)
        naive_times += t
        t, fast = timed(lambda: SubnodeGWR().fit(poses), 2)
        fast_times += t
    same = np.array_equal(np.array(naive.trajectory), fast.trajectories_["squat"])
    out["naive_loop_subnode"] = {**summary(naive_times), "n_nodes": naive.n_nodes(),
                                 "n_insertions": naive.n_insertions, "same_trajectory_as_fast": bool(same),
                                 "interleaved_subnode_median_s": statistics.median(fast_times)}
    out["speedup_vs_naive"] = statistics.median(naive_times) / statistics.median(fast_times)
    return out


def bench_scoring(X: np.ndarray, n_calls: int, n_users: int, n_robots: int) -> dict[str, Any]:
    model = SubnodeGWR().fit(X)
    for i, avatar in enumerate(("04", "03", "08", "10", "02", "05", "06", "07", "09")[:n_users]):
        model.learn_user(f"u{i}", generate(avatar, "correct"), force=True)
    attempt = generate("01", "arms", jitter_px=1.0, seed=1)
    expected = model.reference_poses()
    params = model.params_
    frames = [(attempt[i:i + 1], expected[i:i + 1]) for i in range(len(attempt))]
    counter = iter(range(10 ** 9))

    def one_frame() -> None:
        obs, exp = frames[next(counter) % len(frames)]
        joint_errors(obs, exp, params)

    roll = sequence_roll(attempt[0], expected[0], params)

    def one_frame_fixed_roll() -> None:
        obs, exp = frames[next(counter) % len(frames)]
        joint_errors(obs, exp, params, roll=roll)

    def one_frame_general_path() -> None:
        obs, exp = frames[next(counter) % len(frames)]
        aligned_errors(obs, present_mask(obs), exp, params, roll)

    # The scorer measures the camera roll once per performance and then passes it for every frame.
    # A frame with every joint seen takes joint_errors' short path; its baseline, timed in the same
    # run in alternating blocks, is the general alignment a frame with a joint missing takes.
    fast, general = [], []
    for _ in range(10):
        fast.append(latency_samples(one_frame_fixed_roll, n_calls // 10))
        general.append(latency_samples(one_frame_general_path, n_calls // 10))
    one, plain = percentiles(np.concatenate(fast)), percentiles(np.concatenate(general))
    out: dict[str, Any] = {"joint_errors_one_frame": one,
                           "joint_errors_one_frame_general_path": {
                               **plain, "p50_ratio_to_short_path": plain["p50_us"] / one["p50_us"]},
                           "joint_errors_one_frame_roll_per_frame": latency_us(one_frame, n_calls)}
    first = attempt[:1]
    out["select_first_frame"] = {**latency_us(lambda: model.select(first), max(200, n_calls // 10)),
                                 "candidates": 1 + n_users}
    obs = np.repeat(attempt[:1], n_robots, axis=0)
    exp = np.repeat(expected[:1], n_robots, axis=0)
    batch = latency_us(lambda: joint_errors(obs, exp, params), max(200, n_calls // 10))
    out["joint_errors_batch"] = {**batch, "robots": n_robots, "per_robot_p50_us": batch["p50_us"] / n_robots}
    times, _ = timed(lambda: model.score(attempt), 20)
    out["score_whole_attempt"] = {**summary(times), "frames": len(attempt)}
    return out


def machine() -> dict[str, Any]:
    return {"cpu_count": os.cpu_count(), "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(
        os, "sched_getaffinity") else None, "processor": platform.processor() or platform.machine(),
        "platform": platform.platform(), "python": platform.python_version(), "numpy": np.__version__,
        "load_average_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="fits per variant (median reported)")
    parser.add_argument("--naive-repeats", type=int, default=3, help="fits of the per-node loop")
    parser.add_argument("--calls", type=int, default=5000, help="single-frame scoring calls")
    parser.add_argument("--users", type=int, default=5, help="enrolled users for the select benchmark")
    parser.add_argument("--robots", type=int, default=64, help="robots in the batched scoring call")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    X = generate("01", "correct", "centered")
    params = GWRParams()
    training = bench_training(X, args.repeats, args.naive_repeats)
    scoring = bench_scoring(X, args.calls, args.users, args.robots)
    checks = {
        "subnode_train_under_0.2s": training["subnode"]["median_s"] < TARGET_TRAIN_S,
        "speedup_at_least_10x": training["speedup_vs_naive"] >= TARGET_SPEEDUP,
        "one_frame_p99_under_100us": scoring["joint_errors_one_frame"]["p99_us"] < TARGET_P99_US,
    }
    result = {"sequence": {"avatar": "01", "execution": "correct", "view": "centered", "frames": len(X)},
              "params": params.to_dict(), "training": training, "scoring": scoring,
              "targets": {"train_s": TARGET_TRAIN_S, "speedup": TARGET_SPEEDUP, "p99_us": TARGET_P99_US},
              "checks": checks, "machine": machine(), "when": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, args.out)

    t, s = training, scoring
    print(f"training on {len(X)} frames, {params.n_epochs} epochs (median of {args.repeats}):")
    for name in ("subnode", "gamma", "episodic"):
        print(f"  {name:<9} {1e3 * t[name]['median_s']:7.1f} ms  {t[name]['n_nodes']:4d} nodes")
    nl = t["naive_loop_subnode"]
    print(f"  per-node loop {1e3 * nl['median_s']:7.1f} ms  {nl['n_nodes']:4d} nodes "
          f"(same trajectory: {nl['same_trajectory_as_fast']}); subnode interleaved with it "
          f"{1e3 * nl['interleaved_subnode_median_s']:.1f} ms -> {t['speedup_vs_naive']:.1f}x faster")
    one = s["joint_errors_one_frame"]
    gen = s["joint_errors_one_frame_general_path"]
    print(f"scoring one frame: p50 {one['p50_us']:.1f} us, p99 {one['p99_us']:.1f} us over {one['calls']} calls"
          f" (roll estimated per frame: p99 {s['joint_errors_one_frame_roll_per_frame']['p99_us']:.1f} us)")
    print(f"  the general alignment on the same frames: p50 {gen['p50_us']:.1f} us, p99 {gen['p99_us']:.1f} us"
          f" ({gen['p50_ratio_to_short_path']:.2f}x the short path's p50)")
    sel = s["select_first_frame"]
    print(f"select on a first frame ({sel['candidates']} candidates): p50 {sel['p50_us']:.1f} us, "
          f"p99 {sel['p99_us']:.1f} us")
    b = s["joint_errors_batch"]
    print(f"batched scoring, {b['robots']} robots: p50 {b['p50_us']:.1f} us ({b['per_robot_p50_us']:.2f} us/robot)")
    print("targets: " + ", ".join(f"{k} {'ok' if v else 'MISSED'}" for k, v in checks.items()))
    print(f"load average {result['machine']['load_average_1_5_15']} on {result['machine']['cpu_count']} CPUs; "
          f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
