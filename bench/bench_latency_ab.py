"""Pose -> feedback latency of this tree's ``coach serve`` against a baseline revision's and the bare
echo, interleaved pose by pose in one run.

bench/bench_service.py's latency (one robot, one pose at a time at ``--fps``, the time from the put
to its feedback's arrival) for three services at once: this tree's, the baseline's (a ``git
archive`` of ``--baseline``, default main, as bench/bench_fleet_ab.py makes it) and bench/echo.py
(the transport's floor: the same sessions, payload and pacing, no work). Each gets its own pose
every frame period, the three a third of a period apart (which goes first turns round) and each
answered before the next is put, so that the machine's load, which on a shared machine moves these
figures by 2x within seconds, hits all three alike and every frame gives one paired sample of
each. Reported: p50/p90/p99/max of each, this and the baseline over the echo (issue 14's target:
p50 at most 1.3x, p99 under 3 ms), this over the baseline, and the median of the paired
differences, this minus baseline, with its spread over ``--splits`` consecutive parts of the run.
Writes ``bench/results/latency_ab.json`` (``--out``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from bench_fleet_ab import export, git, train_in
from bench_service import FRAMES, Service, percentile, pose_bytes


def stats(v: list[float]) -> dict[str, float]:
    return {"p50_ms": percentile(v, 50), "p90_ms": percentile(v, 90), "p99_ms": percentile(v, 99), "max_ms": max(v)}


def interleaved(targets: dict[str, Service], n: int, fps: float, warm: int) -> dict[str, list[float]]:
    """``n`` poses to each target at ``fps`` (after ``warm`` not counted), the targets' poses of one
    frame spread over its period, each answered before the next is put: ms from put to feedback."""
    names = list(targets)
    got = {k: threading.Event() for k in names}
    arrived: dict[str, dict[int, float]] = {k: {} for k in names}

    def on_feedback(name: str) -> Any:
        def cb(sample: zenoh.Sample) -> None:
            arrived[name][json.loads(sample.payload.to_bytes())["seq"]] = time.perf_counter()
            got[name].set()
        return cb

    subs = [targets[k].session.declare_subscriber("coach/lat/feedback", on_feedback(k)) for k in names]
    pubs = {k: targets[k].session.declare_publisher("coach/lat/pose") for k in names}
    rtts: dict[str, list[float]] = {k: [] for k in names}
    t0 = time.perf_counter()
    for i in range(warm + n):
        data = pose_bytes(i, FRAMES[i % len(FRAMES)])
        for j, name in enumerate(names[i % len(names):] + names[:i % len(names)]):  # each first in turn
            delay = t0 + (i + j / len(names)) / fps - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            got[name].clear()
            sent = time.perf_counter()
            pubs[name].put(data)
            if not got[name].wait(2.0):
                raise RuntimeError(f"no feedback from {name} for pose {i}")
            if i >= warm:
                rtts[name].append((arrived[name][i] - sent) * 1e3)
    for sub in subs:
        sub.undeclare()
    for pub in pubs.values():
        pub.undeclare()
    return rtts


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="main", help="git revision to compare with (default: main)")
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--poses", type=int, default=2000, help="poses to each service")
    parser.add_argument("--warm", type=int, default=60, help="poses first, not counted")
    parser.add_argument("--splits", type=int, default=4, help="parts of the run the paired difference is given for")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "latency_ab.json")
    args = parser.parse_args()
    rev = git("rev-parse", args.baseline)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"this": HERE.parent, "baseline": export(rev, Path(tmp) / "baseline")}
        model = train_in(trees["baseline"], Path(tmp) / "model.npz")  # one model, read by both
        targets: dict[str, Service] = {}
        try:
            for name, tree in trees.items():
                targets[name] = Service(model, ["lat"], tree=tree)
                targets[name].start("lat")
            targets["echo"] = Service(None, ["lat"], echo=True)
            per = interleaved(targets, args.poses, args.fps, args.warm)
        finally:
            codes = {name: t.close() for name, t in targets.items()}
    diff = np.asarray(per["this"]) - np.asarray(per["baseline"])
    parts = [float(np.median(part)) for part in np.array_split(diff, args.splits)]
    out: dict[str, Any] = {name: stats(v) for name, v in per.items()}
    for name in trees:
        out[name]["p50_over_echo"] = out[name]["p50_ms"] / out["echo"]["p50_ms"]
        out[name]["p99_over_echo"] = out[name]["p99_ms"] / out["echo"]["p99_ms"]
    out["this_over_baseline"] = {"p50": out["this"]["p50_ms"] / out["baseline"]["p50_ms"],
                                 "p99": out["this"]["p99_ms"] / out["baseline"]["p99_ms"]}
    out["paired_this_minus_baseline_ms"] = {"median": float(np.median(diff)), "by_part": parts}
    out.update(baseline_revision={"rev": args.baseline, "commit": rev}, this_commit=git("rev-parse", "HEAD"),
               this_dirty=bool(git("status", "--porcelain", "--untracked-files=no")),
               poses=args.poses, fps=args.fps, exit_codes=codes,
               targets={"p50_over_echo": 1.3, "p99_ms": 3.0,
                        "met": bool(out["this"]["p50_over_echo"] <= 1.3 and out["this"]["p99_ms"] < 3.0)},
               machine={"python": platform.python_version(), "cpus": os.cpu_count(),
                        "load_average_before": load_before, "load_average_after": os.getloadavg()})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    for name in ("this", "baseline", "echo"):
        s = out[name]
        ratio = f", p50 {s['p50_over_echo']:.2f}x the echo" if name != "echo" else ""
        print(f"{name}: p50 {s['p50_ms']:.3f} ms, p90 {s['p90_ms']:.3f}, p99 {s['p99_ms']:.3f}, max {s['max_ms']:.3f}{ratio}")
    print(f"paired, this minus baseline: median {out['paired_this_minus_baseline_ms']['median']:+.3f} ms; by part "
          + ", ".join(f"{v:+.3f}" for v in parts))
    print(f"this over baseline: p50 {out['this_over_baseline']['p50']:.2f}, p99 {out['this_over_baseline']['p99']:.2f};"
          f" load average {load_before} -> {os.getloadavg()}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
