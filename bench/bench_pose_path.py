"""The feedback service's pose path in this process, this tree against a baseline revision, in one run.

The machine is shared and noisy: an absolute figure says little, a ratio measured in the same run
does. Both trees' ``gwr`` are imported into this process side by side (the baseline's from a
``git archive`` of ``--baseline``, moved aside under another name), each with its own service,
and fed the same decoded poses (``FeedbackService._process``: no transport, no publish) in
alternating chunks of batches, so that a burst of load on the machine hits both alike; reported
per run: the CPU microseconds per pose of each and the baseline's over this tree's.

- ``fleet_out_of_step``: ``--robots`` robots a batch, one pose each, every robot ``OFFSET`` frames
  further along the clip than the one before (a real fleet: reps start and end at any time);
- ``fleet_in_step``: the same, every robot at the same frame (bench/bench_service.py's fleet: its
  poses are the same bytes for every robot, every rep ends in the same batch);
- ``one_robot_paced`` / ``one_robot_back_to_back``: one robot, one pose a batch, paced at ``--fps``
  (the latency's case: caches cold between poses) or not.

The poses are bench/bench_service.py's (one avatar's correct squat, 1 px jitter); the model is
trained by this tree. Writes ``bench/results/pose_path.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def load_tree(tree: Path, alias: str) -> Any:
    """Import every module of ``tree``'s ``gwr`` and move them aside as ``alias.*`` (their own
    references stay theirs), so that this tree's ``gwr`` can be imported beside them."""
    import importlib
    sys.path.insert(0, str(tree))
    try:
        for f in sorted((tree / "gwr").glob("*.py")):
            if f.stem != "torch_backend":  # optional, imports torch
                importlib.import_module("gwr" if f.stem == "__init__" else f"gwr.{f.stem}")
    finally:
        sys.path.remove(str(tree))
    for name in [n for n in sys.modules if n == "gwr" or n.startswith("gwr.")]:
        sys.modules[alias + name[3:]] = sys.modules.pop(name)
    return sys.modules[alias]


class _Bus:
    def publish(self, key: str, payload: dict) -> None:
        pass

    def declare_token(self, key: str) -> None:
        return None


class PosePath:
    """One tree's service with ``robots`` robots started, fed the next batch of poses on each call."""

    def __init__(self, package: str, model: Path, clip: Any, robots: int, offset: int) -> None:
        service, store = sys.modules[f"{package}.service"], sys.modules[f"{package}.store"]
        self.ids = [f"p{i}" for i in range(robots)]
        self.svc = service.FeedbackService(_Bus(), store.load_model(model), self.ids, threaded=False, own_intake=False)
        for r in self.ids:
            self.svc._control(r, {"cmd": "start"})
        self.templates = [orjson.dumps(np.round(kp, 2).tolist()) for kp in clip]
        self.frame, self.offset = 0, offset

    def batch(self) -> list[tuple]:
        """The next frame of every robot, decoded as the transport does, robot i ``offset * i`` frames on."""
        f, n = self.frame, len(self.templates)
        self.frame += 1
        head = b'{"seq":%d,"stamp":%r,"width":480,"height":320,"keypoints":' % (f, f / 30.0)
        return [("pose", r, orjson.loads(head + self.templates[(f + self.offset * i) % n] + b"}"), 0.0)
                for i, r in enumerate(self.ids)]

    def run(self, n: int, fps: float | None) -> float:
        """CPU seconds of ``n`` batches (``fps``: slept between them)."""
        total = 0.0
        for _ in range(n):
            b = self.batch()
            if fps:
                time.sleep(1.0 / fps)
            t = time.process_time()
            self.svc._process(b)
            total += time.process_time() - t
        return total


OFFSET = 7  # frames between robots along the clip: robots out of step, as a real fleet is


def compare(packages: dict[str, str], model: Path, clip: Any, robots: int, warm: int, frames: int, chunk: int,
            fps: float | None, offset: int) -> dict[str, Any]:
    """Both trees' services in this process, fed the same poses in alternating chunks of ``chunk``
    batches (a burst of load hits both alike) after ``warm`` batches each: CPU us per pose."""
    paths = {name: PosePath(pkg, model, clip, robots, offset) for name, pkg in packages.items()}
    for p in paths.values():
        p.run(warm, None)
    per: dict[str, list[float]] = {name: [] for name in paths}
    for k in range(frames // chunk):
        for name in (list(paths) if k % 2 == 0 else list(paths)[::-1]):
            per[name].append(paths[name].run(chunk, fps) / (chunk * robots) * 1e6)
    ratios = [b / t for b, t in zip(per["baseline"], per["this"])]
    return {"robots": robots, "offset_frames": offset, "warm_batches": warm, "batches": frames, "chunk": chunk, "paced_fps": fps,
            "cpu_us_per_pose": {name: round(float(np.mean(v)), 2) for name, v in per.items()},
            "baseline_over_this": round(float(np.sum(per["baseline"]) / np.sum(per["this"])), 3),
            "baseline_over_this_median_chunk": round(statistics.median(ratios), 3),
            "baseline_over_this_chunks": [round(x, 3) for x in ratios]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="main", help="git revision to compare with (default: main)")
    parser.add_argument("--robots", type=int, default=300)
    parser.add_argument("--warm", type=int, default=150, help="batches each service takes before it is timed")
    parser.add_argument("--frames", type=int, default=120, help="batches timed, per service")
    parser.add_argument("--chunk", type=int, default=10, help="batches a service takes before the other's turn")
    parser.add_argument("--one-robot-frames", type=int, default=300)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--only", nargs="*", help="the runs to make (default: all)")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "pose_path.json")
    args = parser.parse_args()

    sys.path.insert(0, str(ROOT))
    from controller.commands.train import train_model
    from gwr.params import GWRParams
    from gwr.store import save_model
    from sim.dataset import generate

    def git(*argv: str) -> str:
        return subprocess.run(["git", *argv], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()

    rev, head, dirty = git("rev-parse", args.baseline), git("rev-parse", "HEAD"), bool(git("status", "--porcelain", "gwr"))
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "baseline"
        base.mkdir()
        archive = subprocess.run(["git", "archive", rev, "gwr"], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        model = save_model(train_model(generate("01", "correct"), GWRParams()), Path(tmp) / "model.npz")
        clip = generate("01", "correct", jitter_px=1.0, seed=1)
        for name in [n for n in sys.modules if n == "gwr" or n.startswith("gwr.")]:
            sys.modules.pop(name)  # this tree's, as imported for the model: loaded again below, aside
        packages = {"this": "_this_gwr", "baseline": "_baseline_gwr"}
        for (name, pkg), tree in zip(packages.items(), (ROOT, base)):
            loaded = Path(load_tree(tree, pkg).__file__).parent
            if loaded != tree / "gwr":
                raise RuntimeError(f"{name}: imported {loaded}, not {tree / 'gwr'}")
        plan = {"fleet_out_of_step": (args.robots, args.warm, args.frames, args.chunk, None, OFFSET),
                "fleet_in_step": (args.robots, args.warm, args.frames, args.chunk, None, 0),
                "one_robot_paced": (1, 30, args.one_robot_frames, 30, args.fps, 0),
                "one_robot_back_to_back": (1, 30, args.one_robot_frames, 30, None, 0)}
        runs = {name: compare(packages, model, clip, *how) for name, how in plan.items()
                if not args.only or name in args.only}
    result = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                          "load_average_before": load_before, "load_average_after": os.getloadavg()},
              "baseline": {"rev": args.baseline, "commit": rev}, "this": {"commit": head, "gwr_uncommitted": dirty},
              **runs}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = args.out.with_suffix(".tmp")
    tmp_out.write_text(json.dumps(result, indent=1))
    os.replace(tmp_out, args.out)
    for name, r in runs.items():
        us = r["cpu_us_per_pose"]
        print(f"{name} ({r['robots']} robot(s) a batch): {us['this']} CPU us/pose here, {us['baseline']} at "
              f"{args.baseline} ({rev[:7]}): baseline/this {r['baseline_over_this']} "
              f"(median chunk {r['baseline_over_this_median_chunk']})")
    print(f"load average {load_before} -> {os.getloadavg()}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
