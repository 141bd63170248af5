"""Soak: one long simulated coaching session at 30 fps with a fault every minute; memory growth.

The world is ``coach simulate``'s in real time, with the feedback service as a ``coach serve``
process: the simulated Pepper over qi on loopback, the controller and the service over loopback
Zenoh, a simulated user squatting back to back. Every minute one fault, in turn: the service
killed (SIGKILL) and a new one started, the NAOqi link dropped (the simulated Pepper stopped and
started again on the same port), the person stepping out for a few seconds. At the end the session
is stopped (farewell) and the report written.

Reported (``bench/results/soak.json``): poses published, feedback messages received, reps counted,
each fault with how long the controller took to notice it and to recover, and the resident memory
(VmRSS from ``/proc``) of this process (controller, simulated Pepper, pose source) and of each
``coach serve`` process, first minute against last minute. Target: under 5 % growth.

    .venv/bin/python bench/soak.py --minutes 10        # not part of make test
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from behaviours.loader import load_behaviour
from controller.simulation import run_simulation
from gwr.messages import key
from gwr.store import atomic_write_bytes
from sim.scenario import parse_scenario

logger = logging.getLogger("bench.soak")

RESULTS = Path(__file__).with_name("results") / "soak.json"
FAULT_CYCLE = (("service_down", 2.0), ("naoqi_drop", 1.0), ("person_leaves", 5.0))
SAMPLE_S = 5.0
REPS_PER_MINUTE = 20  # more than a person does (about 15): the script never runs dry


def rss_kb(pid: int | str = "self") -> int | None:
    """Resident set size of a process in kB (``/proc/<pid>/status`` VmRSS), None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def soak_scenario(minutes: float, fps: float) -> Any:
    faults = [{"kind": FAULT_CYCLE[i % len(FAULT_CYCLE)][0], "at_s": 60.0 * (i + 1) - 30.0,
               "seconds": FAULT_CYCLE[i % len(FAULT_CYCLE)][1]} for i in range(int(minutes))]
    n_reps = max(10, int(minutes * REPS_PER_MINUTE))
    reps = ["arms" if i % 7 == 3 else "correct" for i in range(n_reps)]
    return parse_scenario({"name": "soak", "user": "soak", "avatar": "04", "new_user": False, "fps": fps,
                           "time_scale": 1, "service": "process", "timeout_s": minutes * 60 + 120,
                           "coaching": {"reps": 100000, "correct_after": 2}, "reps": reps, "faults": faults},
                          "soak")


def observer(minutes: float, samples: list[dict[str, Any]], counters: dict[str, int]):
    """Sample memory and counters every few seconds; stop the session after ``minutes``."""
    async def observe(world: dict[str, Any]) -> None:
        session, bus = world["session"], world["bus"]

        def on_feedback(_k: str, _p: Any) -> None:
            counters["feedback_in"] += 1
        world["feedback_sub"] = bus.subscribe(key(world["scenario"].robot, "feedback"), on_feedback)
        t0 = time.monotonic()
        while (elapsed := time.monotonic() - t0) < minutes * 60:
            await asyncio.sleep(SAMPLE_S)
            samples.append({"t_s": round(time.monotonic() - t0, 1), "controller_rss_kb": rss_kb(),
                            "service": {str(pid): rss_kb(pid) for pid in world["service"].pids},
                            "poses_out": world["poses_out"], "feedback_in": counters["feedback_in"],
                            "reps": session.count, "state": session.machine.state})
            logger.info("%5.0f s: %s", elapsed, samples[-1])
        session.request_stop("soak finished")
    return observe


def growth(samples: list[dict[str, Any]], minutes: float) -> dict[str, Any]:
    """RSS at the end of the first minute against the end of the run, per process."""
    first = [s for s in samples if s["t_s"] <= 60.0] or samples[:1]
    last = [s for s in samples if s["t_s"] >= (minutes - 1) * 60.0] or samples[-1:]
    out: dict[str, Any] = {}
    a, b = first[-1]["controller_rss_kb"], last[-1]["controller_rss_kb"]
    out["controller"] = {"first_minute_kb": a, "last_minute_kb": b, "growth_pct": round(100.0 * (b - a) / a, 2)}
    lives: dict[str, list[tuple[float, int]]] = {}
    for s in samples:
        for pid, kb in s["service"].items():
            if kb is not None:
                lives.setdefault(pid, []).append((s["t_s"], kb))
    out["services"] = [{"pid": int(pid), "from_s": life[0][0], "to_s": life[-1][0], "first_kb": life[0][1],
                        "last_kb": life[-1][1], "growth_pct": round(100.0 * (life[-1][1] - life[0][1]) / life[0][1], 2)}
                       for pid, life in lives.items()]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="session length in minutes (default 10)")
    parser.add_argument("--fps", type=float, default=30.0, help="pose rate (default 30)")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"results JSON (default {RESULTS})")
    args = parser.parse_args(argv)
    if args.minutes < 1:
        parser.error("--minutes must be at least 1 (a fault comes every minute)")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    for noisy in ("adapters", "controller", "gwr", "sim", "transitions"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    samples: list[dict[str, Any]] = []
    counters = {"feedback_in": 0}
    with tempfile.TemporaryDirectory(prefix="soak-") as work:
        started = time.monotonic()
        result = run_simulation(soak_scenario(args.minutes, args.fps), load_behaviour(), Path(work),
                                observer=observer(args.minutes, samples, counters))
        report = result["report"]
    faults = report["faults"]
    survived = [f for f in faults if f.get("recovered_s") is not None]
    results = {
        "minutes": args.minutes, "fps": args.fps, "wall_s": round(time.monotonic() - started, 1),
        "ok": result["ok"], "errors": report["errors"], "crashes": len(report["errors"]),
        "poses_out": samples[-1]["poses_out"] if samples else 0, "feedback_in": counters["feedback_in"],
        "reps": len(report["reps"]), "faults_injected": len(faults), "faults_survived": len(survived),
        "faults": faults, "memory": growth(samples, args.minutes) if samples else {},
        "final_states": report["states"][-3:], "samples": samples,
        "python": sys.version.split()[0], "cpus": os.cpu_count(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(args.out, (json.dumps(results, indent=1) + "\n").encode())
    summary = {k: results[k] for k in ("ok", "poses_out", "feedback_in", "reps", "faults_injected",
                                       "faults_survived", "crashes")}
    logger.info("soak: %s; memory %s; written to %s", summary, results["memory"].get("controller"), args.out)
    return 0 if result["ok"] and len(survived) == len(faults) else 1


if __name__ == "__main__":
    sys.exit(main())
