"""``coach serve`` with the stages of its pose path timed: where the service's CPU goes end to end.

Run in place of ``python -m controller.cli`` (bench/bench_fleet_ab.py ``--stages``), from the tree
to measure (the current directory): ``python bench/serve_timed.py --out STAGES.json serve ...``.
Before the service starts, the functions a pose passes through (decode, the rounds and their
stages, encode, the put) are wrapped in timers of the calling thread's CPU time
(``time.thread_time``: the zenoh threads' work beside them does not count), inclusive: a stage's
figure holds the stages it calls. Also counted: the garbage collector's passes (``gc.callbacks``),
the size of the bursts the subscription hands over and of the rounds the service scores, which
thread scored them (the subscription's, on arrival, or the worker's), the events emitted by
kind, and each Python thread's CPU. A wrapper costs about a microsecond a call; a name missing in the tree (another revision)
is skipped. Writes the totals to ``--out`` when ``coach serve`` returns.
"""
from __future__ import annotations

import gc
import json
import os
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

sys.path.insert(0, os.getcwd())  # the tree measured, not the one this file lives in

STAGES = {  # module: {attribute path: label}
    "adapters.bus": {"decode": "decode (orjson)", "encode": "encode (orjson)", "Bus.publish": "publish"},
    "adapters.zenoh_bus": {"ZenohBus._put": "put (zenoh)"},
    "gwr.service": {"FeedbackService._on_poses": "service intake", "FeedbackService._process": "process",
                    "FeedbackService.tick": "tick"},
    "gwr.handoff": {"Handoff.submit_poses": "hand-off"},
    "gwr.rounds": {"PoseRounds._rounds": "split into rounds", "PoseRounds._parse_round": "parse round",
                   "fast_poses": "validation (fast_poses)", "PoseRounds._parse": "parse (per pose)",
                   "PoseRounds._frames": "frames (unreliable joints, sides, presence)",
                   "filter_many": "1-euro filter", "update_many": "stillness gate", "PoseRounds._gate": "gate",
                   "PoseRounds._select": "selection", "track_many": "phase tracker",
                   "PoseRounds._publish_feedback": "publish feedback", "PoseRounds._debounced": "debounce",
                   "PoseRounds._feedback": "feedback message (per pose)", "PoseRounds._after_round": "after round",
                   "rep_verdicts": "rep verdicts", "prepare_many": "prepare next step"},
}

totals: dict[str, float] = {}
calls: Counter = Counter()
bursts: Counter = Counter()  # poses a burst handed over by the subscription -> how many bursts
rounds: Counter = Counter()  # robots in a round -> how many rounds
scored_by: Counter = Counter()  # thread name -> poses scored there
gc_passes: Counter = Counter()
events: Counter = Counter()  # events the service emitted, by name (a person lost, a selection, a rep)
gc_s: Counter = Counter()
thread_cpu: dict[str, float] = {}
_gc_start: dict[int, float] = {}


def timed(fn: Any, label: str) -> Any:
    def wrapper(*a: Any, **k: Any) -> Any:
        t = time.thread_time()
        try:
            return fn(*a, **k)
        finally:
            totals[label] = totals.get(label, 0.0) + time.thread_time() - t
            calls[label] += 1
    wrapper.__wrapped__ = fn
    return wrapper


def on_gc(phase: str, info: dict[str, int]) -> None:
    tid = threading.get_ident()
    if phase == "start":
        _gc_start[tid] = time.thread_time()
    elif tid in _gc_start:
        gen = info["generation"]
        gc_passes[gen] += 1
        gc_s[gen] += time.thread_time() - _gc_start.pop(tid)


def watch_threads() -> None:
    """Each Python thread's CPU (schedstat), the last value seen: threads end before the exit."""
    while True:
        for t in threading.enumerate():
            try:
                ns = int(Path(f"/proc/self/task/{t.native_id}/schedstat").read_text().split()[0])
            except (OSError, ValueError, TypeError):
                continue
            name = t.name.split(" ")[0] if not t.name.startswith("Thread-") else "thread"
            key = f"{name} ({t.native_id})"
            thread_cpu[key] = max(thread_cpu.get(key, 0.0), ns / 1e9)
        time.sleep(0.25)


def install() -> list[str]:
    import importlib
    skipped = []
    for module_name, names in STAGES.items():
        module = importlib.import_module(module_name)
        for path, label in names.items():
            owner_name, _, attr = path.rpartition(".")
            owner = getattr(module, owner_name) if owner_name else module
            if not hasattr(owner, attr):
                skipped.append(f"{module_name}.{path}")
                continue
            setattr(owner, attr, timed(getattr(owner, attr), label))
    rounds_mod = importlib.import_module("gwr.rounds")
    parse_round = rounds_mod.PoseRounds._parse_round

    def counted_round(self: Any, items: list) -> Any:
        rounds[len(items)] += 1
        scored_by[threading.current_thread().name.split(" ")[0]] += len(items)
        return parse_round(self, items)
    rounds_mod.PoseRounds._parse_round = counted_round
    service_mod = importlib.import_module("gwr.service")
    on_poses = service_mod.FeedbackService._on_poses

    def counted_burst(self: Any, burst: list) -> Any:
        bursts[len(burst)] += 1
        return on_poses(self, burst)
    service_mod.FeedbackService._on_poses = counted_burst
    emit = service_mod.FeedbackService._emit

    def counted_event(self: Any, st: Any, event: Any) -> Any:
        events[getattr(event, "NAME", None) or getattr(event, "event", type(event).__name__)] += 1
        return emit(self, st, event)
    service_mod.FeedbackService._emit = counted_event
    init = service_mod.FeedbackService.__init__

    def timed_scorer(self: Any, *a: Any, **k: Any) -> None:
        init(self, *a, **k)
        self.scorer = timed(self.scorer, "scoring (batched)")
    service_mod.FeedbackService.__init__ = timed_scorer
    gc.callbacks.append(on_gc)
    return skipped


def main() -> int:
    out = Path(sys.argv[sys.argv.index("--out") + 1])
    argv = [a for i, a in enumerate(sys.argv[1:], 1) if a != "--out" and sys.argv[i - 1] != "--out"]
    skipped = install()
    if os.environ.get("SERVE_TIMED_GC"):  # an experiment: the collector's thresholds, "g0,g1,g2"
        gc.set_threshold(*map(int, os.environ["SERVE_TIMED_GC"].split(",")))
    threading.Thread(target=watch_threads, daemon=True, name="stage-watch").start()
    from controller.cli import main as cli_main
    t0 = time.process_time()
    code = cli_main(argv)
    result = {"process_cpu_s": time.process_time() - t0,
              "stages_cpu_s": {k: round(v, 4) for k, v in sorted(totals.items(), key=lambda kv: -kv[1])},
              "calls": dict(calls), "gc": {str(g): {"passes": gc_passes[g], "cpu_s": round(gc_s[g], 4)} for g in sorted(gc_passes)},
              "burst_sizes": dict(sorted(bursts.items())), "round_sizes": dict(sorted(rounds.items())),
              "poses_scored_by_thread": dict(scored_by), "events": dict(events), "python_thread_cpu_s": thread_cpu, "skipped": skipped}
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, out)
    return code


if __name__ == "__main__":
    sys.exit(main())
