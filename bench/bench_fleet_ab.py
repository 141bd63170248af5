"""The fleet over Zenoh, this tree's ``coach serve`` against a baseline revision's, alternated in one run.

The machine is shared and noisy: a ratio measured in the same run says more than an absolute
figure. The baseline is a ``git archive`` of ``--baseline`` (default main); each run starts a fresh
``coach serve`` from one tree and offers it bench/bench_service.py's fleet (``bench_fleet``:
``--robots`` robots at ``--fps`` for ``--seconds``, every feedback checked to arrive once and in
order within its robot), in the order baseline, this, this, baseline, ... (``--pairs`` pairs), so
that a drift of the machine's load hits both alike. Reported per run: poses answered, dropped,
reordered, poses per CPU second of the service, its CPU microseconds a pose by thread (``python``:
every Python thread; the rest is zenoh's runtime), the load average around it; and the mean ratio.

``--together N``: instead, N runs in which both services run at the same time, each offered a
fleet of its own (other robot ids) from a thread of this process, so that the load of the
machine's other work, which drifts by 1.5x within minutes on a shared machine, hits both alike.

``--stages baseline this ...``: each service once under bench/serve_timed.py (the CPU of each
stage of its pose path, the collector's passes, the bursts' and rounds' sizes).

``--profile``: the service of this tree alone, once, under py-spy (``--gil``: samples of the thread
holding the GIL, that is of the Python CPU; a measuring tool, not a dependency: ``pip install
py-spy`` into the venv), its samples summed by function (self and inclusive) and printed.
Writes ``bench/results/fleet_ab.json`` (``--out``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
from collections import Counter
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from bench_service import Service, bench_fleet

from controller.commands.train import train_model
from gwr.params import GWRParams
from gwr.store import save_model
from sim.dataset import generate

TREE_PARTS = ("adapters", "behaviours", "controller", "gwr", "sim")  # what `coach serve` imports


def git(*argv: str) -> str:
    return subprocess.run(["git", *argv], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()


def export(rev: str, into: Path) -> Path:
    """The parts of ``rev``'s tree that ``coach serve`` runs from, extracted into ``into``."""
    into.mkdir()
    archive = subprocess.run(["git", "archive", rev, *TREE_PARTS], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def train_in(tree: Path, out: Path) -> Path:
    """The bench's model trained by ``tree``'s own code (an older revision reads its own format)."""
    code = ("import sys; from pathlib import Path; from controller.commands.train import train_model; "
            "from gwr.params import GWRParams; from gwr.store import save_model; from sim.dataset import generate; "
            "save_model(train_model(generate('01', 'correct'), GWRParams()), Path(sys.argv[1]))")
    subprocess.run([sys.executable, "-c", code, str(out)], cwd=tree, check=True)
    return out


def this_tree(rev: str | None, tmp: Path) -> Path:
    """This tree, or ``rev``'s extracted (``--this``)."""
    return ROOT if rev is None else export(git("rev-parse", rev), tmp / "this")


def one_run(tree: Path, model: Path, robots: list[str], fps: float, seconds: float,
            spy: list[str] | None = None, stages: Path | None = None) -> dict[str, Any]:
    """One fresh service from ``tree`` offered the fleet; ``spy``: a py-spy command line, run on
    the service (``--pid``) while the fleet sends (not while it starts up); ``stages``: the service
    run by bench/serve_timed.py, its stages written there (and read into the result)."""
    load_before = os.getloadavg()
    runner = [sys.executable, str(HERE / "serve_timed.py"), "--out", str(stages)] if stages else None
    service = Service(model, robots, tree=tree, runner=runner)
    sampler = None
    try:
        if spy is not None:
            sampler = subprocess.Popen([*spy, "--pid", str(service.proc.pid), "--duration", str(round(seconds))],
                                       stdout=subprocess.DEVNULL)
        result = bench_fleet(service, robots, fps, seconds)
    finally:
        result_code = service.close()
        if sampler is not None:
            sampler.wait(timeout=60)
    result.update(load_average_before=load_before, load_average_after=os.getloadavg(), serve_exit_code=result_code,
                  python_us_per_pose=result["cpu_us_per_pose_by_thread"].get("python"))
    if stages is not None:
        timed = json.loads(stages.read_text())
        n = max(result["feedback_received"], 1)
        timed["stages_cpu_us_per_pose"] = {k: round(v / n * 1e6, 2) for k, v in timed["stages_cpu_s"].items()}
        timed["gc_cpu_us_per_pose"] = round(sum(g["cpu_s"] for g in timed["gc"].values()) / n * 1e6, 2)
        result["stages"] = timed
    return result


def together(trees: dict[str, Path], model: Path, n_robots: int, fps: float, seconds: float) -> dict[str, Any]:
    """Both trees' services at the same time, each offered its own fleet of ``n_robots`` robots
    (``b000``... and ``t000``...) from a thread of this process: a change of the machine's load
    meanwhile hits both alike. Each service receives the other's poses too and drops them by key
    before decoding, the same work for both; they start (and their fleets) in ``trees``' order."""
    load_before = os.getloadavg()
    prefix = {"baseline": "b", "this": "t"}
    fleets = {name: [f"{prefix[name]}{i:03d}" for i in range(n_robots)] for name in trees}
    services = {name: Service(model, fleets[name], tree=tree) for name, tree in trees.items()}
    out: dict[str, Any] = {}
    try:
        def offer(name: str) -> None:
            out[name] = bench_fleet(services[name], fleets[name], fps, seconds)
        threads = [threading.Thread(target=offer, args=(name,)) for name in trees]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        codes = {name: s.close() for name, s in services.items()}
    for name, r in out.items():
        r.update(load_average_before=load_before, load_average_after=os.getloadavg(), serve_exit_code=codes[name],
                 python_us_per_pose=r["cpu_us_per_pose_by_thread"].get("python"))
    return out


def print_stages(timed: dict[str, Any]) -> None:
    print("  stages, CPU us a pose (inclusive): " + ", ".join(f"{k} {v}" for k, v in timed["stages_cpu_us_per_pose"].items()))
    print(f"  gc {timed['gc_cpu_us_per_pose']} us a pose {timed['gc']}")
    sizes = timed["round_sizes"]
    print(f"  rounds: {sum(sizes.values())}, robots a round: " + ", ".join(f"{k}: {v}" for k, v in list(sizes.items())[:12])
          + (" ..." if len(sizes) > 12 else ""))
    b = timed["burst_sizes"]
    print(f"  bursts: {sum(b.values())}, mean {sum(int(k) * v for k, v in b.items()) / max(sum(b.values()), 1):.1f} poses;"
          f" poses scored by thread {timed['poses_scored_by_thread']}; python threads' CPU s {timed['python_thread_cpu_s']}")


def summary(r: dict[str, Any]) -> str:
    return (f"{r['feedback_received']}/{r['poses_sent']} answered, {r['dropped']} dropped, {r['reordered']} reordered, "
            f"{r['poses_per_cpu_s']} poses per CPU s, python {r['python_us_per_pose']} us/pose, "
            f"{r['throughput_per_s']:.0f}/s, p50 {r['p50_ms']:.1f} ms; load {r['load_average_before'][0]:.2f}"
            f" -> {r['load_average_after'][0]:.2f}")


def fold(raw: Path, top: int) -> dict[str, Any]:
    """py-spy's raw (collapsed) stacks summed by function: self samples and inclusive samples."""
    own: Counter = Counter()
    incl: Counter = Counter()
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack:
            continue
        n = int(count)
        total += n
        frames = stack.split(";")
        own[frames[-1]] += n
        for name in set(frames):
            incl[name] += n
    def percent(c: Counter) -> dict[str, float]:
        return {k: round(100 * v / total, 2) for k, v in c.most_common(top)}
    return {"samples": total, "self_percent": percent(own), "inclusive_percent": percent(incl)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="main", help="git revision to compare with (default: main)")
    parser.add_argument("--this", dest="this_rev", metavar="REV",
                        help="a revision in place of this tree (two older revisions compared)")
    parser.add_argument("--robots", type=int, default=300)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--pairs", type=int, default=2, help="baseline/this pairs, alternated")
    parser.add_argument("--together", type=int, default=0, metavar="N",
                        help="instead: N runs with both services at once, each with its own fleet")
    parser.add_argument("--profile", action="store_true", help="this tree once under py-spy instead")
    parser.add_argument("--stages", nargs="+", choices=("baseline", "this"),
                        help="instead: these trees' services once each under bench/serve_timed.py")
    parser.add_argument("--native", action="store_true", help="the profile's stacks with C frames (numpy, orjson, gc)")
    parser.add_argument("--top", type=int, default=40, help="functions the profile lists")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "fleet_ab.json")
    args = parser.parse_args()

    robots = [f"f{i:03d}" for i in range(args.robots)]
    load_before = os.getloadavg()
    result: dict[str, Any] = {"this": {"commit": git("rev-parse", args.this_rev or "HEAD"),
                                       "uncommitted": args.this_rev is None and bool(git("status", "--porcelain", *TREE_PARTS))}}
    with tempfile.TemporaryDirectory() as tmp:
        model = save_model(train_model(generate("01", "correct"), GWRParams()), Path(tmp) / "model.npz")
        if args.stages:
            rev = git("rev-parse", args.baseline)
            result["baseline"] = {"rev": args.baseline, "commit": rev}
            trees = {"baseline": export(rev, Path(tmp) / "baseline"), "this": this_tree(args.this_rev, Path(tmp))}
            for k, name in enumerate(args.stages):
                run = one_run(trees[name], model, robots, args.fps, args.seconds, stages=Path(tmp) / f"{k}.json")
                result.setdefault(f"stages_{name}", []).append(run)
                print(f"{name} (stages timed): {summary(run)}")
                print_stages(run["stages"])
        elif args.together:
            rev = git("rev-parse", args.baseline)
            result["baseline"] = {"rev": args.baseline, "commit": rev}
            trees = {"baseline": export(rev, Path(tmp) / "baseline"), "this": this_tree(args.this_rev, Path(tmp))}
            if args.this_rev is not None:  # two older revisions: the model in their format
                model = train_in(trees["baseline"], Path(tmp) / "model_baseline.npz")
            runs = {"baseline": [], "this": []}
            for k in range(args.together):  # which starts first alternates
                order = ("baseline", "this") if k % 2 == 0 else ("this", "baseline")
                both = together({name: trees[name] for name in order}, model, args.robots, args.fps, args.seconds)
                for name, r in both.items():
                    runs[name].append(r)
                    print(f"{name} (together): {summary(r)}", flush=True)
            per = {name: [r["poses_per_cpu_s"] for r in rs] for name, rs in runs.items()}
            result.update(together_runs=runs, poses_per_cpu_s=per,
                          this_over_baseline_each=[round(t / b, 3) for t, b in zip(per["this"], per["baseline"])],
                          this_over_baseline=round(sum(per["this"]) / sum(per["baseline"]), 3))
            print(f"poses per CPU second, together: baseline {per['baseline']}, this {per['this']}: "
                  f"this/baseline {result['this_over_baseline_each']}")
        elif args.profile:
            spy = shutil.which("py-spy", path=str(Path(sys.executable).parent)) or shutil.which("py-spy")
            if spy is None:
                raise SystemExit("py-spy not found: pip install py-spy into the venv (measuring only)")
            raw = Path(tmp) / "profile.txt"
            run = one_run(ROOT, model, robots, args.fps, args.seconds,
                          spy=[spy, "record", "--gil", *(["--native"] if args.native else ["--nonblocking"]),
                               "-r", "200", "-f", "raw", "-o", str(raw)])
            result.update(run=run, profile=fold(raw, args.top))
            print(summary(run))
            prof = result["profile"]
            print(f"py-spy --gil: {prof['samples']} samples")
            for kind in ("self_percent", "inclusive_percent"):
                print(kind + ":")
                for name, p in prof[kind].items():
                    print(f"  {p:6.2f}  {name}")
        else:
            rev = git("rev-parse", args.baseline)
            result["baseline"] = {"rev": args.baseline, "commit": rev}
            trees = {"baseline": export(rev, Path(tmp) / "baseline"), "this": this_tree(args.this_rev, Path(tmp))}
            runs: dict[str, list[dict[str, Any]]] = {"baseline": [], "this": []}
            for k in range(args.pairs):
                for name in (("baseline", "this") if k % 2 == 0 else ("this", "baseline")):
                    runs[name].append(one_run(trees[name], model, robots, args.fps, args.seconds))
                    print(f"{name}: {summary(runs[name][-1])}", flush=True)
            per = {name: [r["poses_per_cpu_s"] for r in rs] for name, rs in runs.items()}
            result.update(runs=runs, poses_per_cpu_s=per,
                          this_over_baseline=round(sum(per["this"]) / sum(per["baseline"]), 3))
            print(f"poses per CPU second: baseline {per['baseline']}, this {per['this']}: "
                  f"this/baseline {result['this_over_baseline']}")
    result["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                         "load_average_before": load_before, "load_average_after": os.getloadavg()}
    result["settings"] = {"robots": args.robots, "fps": args.fps, "seconds": args.seconds}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = args.out.with_suffix(".tmp")
    tmp_out.write_text(json.dumps(result, indent=1))
    os.replace(tmp_out, args.out)
    print(f"load average {load_before} -> {os.getloadavg()}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
