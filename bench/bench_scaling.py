"""Benchmark of how the feedback service's throughput scales with processes (``make bench``).

The fleet of bench/bench_service.py (``bench_fleet``: ``--robots`` robots at ``--fps`` for
``--seconds``, a burst of one pose per robot every frame period, every feedback checked to arrive
once and in order within its robot) is offered, in one run, to 1, 2, ... replicas of ``coach serve
--robots auto`` (``--replicas``), deployed as docs/deployment.md says: clients of a zenoh router
(bench/router.py, its own process), sharing the robots by rendezvous hashing. Each configuration
starts afresh (router, replicas, the fleet's session) and is ended, process group and all, before
the next.

Reported per configuration: poses answered of those sent, duplicates (a pose answered twice),
reordered within a robot, throughput and latency (put to feedback, p50/p99), the CPU seconds of
each replica, of the router, of this process (the fleet: sending and receiving) and of the whole
machine over the same window (the other sessions' share is the rest), poses per CPU second of each
replica, the robots each replica served (its owner tokens), and the speed-up of 2 replicas over 1.

Written to ``bench/results/scaling.json``; one line printed per configuration.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, TextIO

import zenoh

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from bench_service import bench_fleet, process_cpu_s, thread_cpu_s

from controller.commands.train import train_model
from gwr.fleet import owner
from gwr.params import GWRParams
from gwr.store import save_model
from sim.dataset import generate

START_TIMEOUT_S = 60.0  # a replica imports numpy and zenoh and loads the model: a few s on a busy machine
STOP_TIMEOUT_S = 30.0  # a replica drains what it has queued at SIGTERM; then SIGKILL


def machine_busy_s() -> float:
    """CPU seconds every core of the machine has spent busy since boot (/proc/stat): what every
    process used, ours and the other sessions'."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    user, nice, system, _idle, _iowait, irq, softirq, steal = fields[:8]
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _client_config(router: str) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([router]))
    return config


class _Child:
    """A subprocess in its own process group (ended with all it started), its output in a file."""

    def __init__(self, command: list[str], log: Path) -> None:
        self.log = log
        self._out: TextIO = log.open("w")
        self.proc = subprocess.Popen(command, stdout=self._out, stderr=subprocess.STDOUT, start_new_session=True,
                                     cwd=HERE.parent, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def wait_line(self, pattern: str, timeout: float) -> bool:
        """Whether a line matching ``pattern`` appears in its output within ``timeout`` s (False
        at once if it exits first)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if re.search(pattern, self.log.read_text(), re.MULTILINE):
                return True
            if self.proc.poll() is not None:
                return False
            time.sleep(0.05)
        return False

    def tail(self) -> str:
        return "".join(self.log.read_text().splitlines(keepends=True)[-10:])

    def stop(self) -> int | None:
        """SIGTERM to the group, SIGKILL after :data:`STOP_TIMEOUT_S`; the exit status (None: killed)."""
        try:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGTERM)
                try:
                    return self.proc.wait(timeout=STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                    self.proc.wait()
                    return None
            return self.proc.returncode
        except ProcessLookupError:  # the group ended meanwhile
            return self.proc.wait()
        finally:
            self._out.close()


class Replicas:
    """A router and ``n`` replicas of ``coach serve --robots auto``, its clients; the fleet's
    session a client of the router too. What :func:`bench_service.bench_fleet` asks of a service."""

    def __init__(self, model: Path, n: int, workdir: Path) -> None:
        workdir.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, _Child] = {}
        self.session: zenoh.Session | None = None
        self._lock = threading.Lock()
        self._members: set[str] = set()
        self._owners: dict[str, set[str]] = {}
        try:
            self.router = self._start_router(workdir)
            self.names = [f"r{i}" for i in range(n)]
            for name in self.names:
                self.children[name] = _Child(
                    [sys.executable, "-m", "controller.cli", "serve", "--model", str(model), "--robots", "auto",
                     "--connect", self.router, "--replica-id", name], workdir / f"{name}.log")
            for name in self.names:
                if not self.children[name].wait_line(rf"^replica {name} serving", START_TIMEOUT_S):
                    raise RuntimeError(f"replica {name} did not start: {self.children[name].tail()!r}")
            self.session = zenoh.open(_client_config(self.router))
            self._handles = [
                self.session.liveliness().declare_subscriber("coach/@replica/*/*", self._on_member, history=True),
                self.session.liveliness().declare_subscriber("coach/@owner/*/*", self._on_owner, history=True)]
            self._wait(lambda: self._members >= set(self.names), 20.0, "every replica's membership token")
            time.sleep(1.0)  # each replica has seen the others (they joined within SETTLE_S of each other)
        except BaseException:
            self.close()
            raise

    def _start_router(self, workdir: Path) -> str:
        for _ in range(5):  # a port taken between the probe and the bind: another one
            endpoint = f"tcp/127.0.0.1:{_free_port()}"
            child = _Child([sys.executable, str(HERE / "router.py"), "--listen", endpoint], workdir / "router.log")
            self.children["router"] = child
            if child.wait_line(r"^router on ", START_TIMEOUT_S):
                return endpoint
            child.stop()
        raise RuntimeError(f"the router did not start: {child.tail()!r}")

    def _on_member(self, sample: zenoh.Sample) -> None:
        replica = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            (self._members.add if sample.kind == zenoh.SampleKind.PUT else self._members.discard)(replica)

    def _on_owner(self, sample: zenoh.Sample) -> None:
        *_, robot, replica = str(sample.key_expr).split("/")
        with self._lock:
            holders = self._owners.setdefault(robot, set())
            (holders.add if sample.kind == zenoh.SampleKind.PUT else holders.discard)(replica)

    def _wait(self, condition: Any, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if condition():
                    return
            time.sleep(0.05)
        raise RuntimeError(f"timed out waiting for {what}")

    # ------------------------------------------------------------------ what bench_fleet asks
    def start(self, robot: str) -> None:
        """``start`` on the robot's control key: exactly one replica (its owner) must answer ok."""
        replies = list(self.session.get(f"coach/{robot}/control", payload=b'{"cmd": "start"}', timeout=5.0))
        answers = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
        if len(answers) != 1 or not answers[0].get("ok"):
            raise RuntimeError(f"start on {robot}: {answers} (one replica must answer ok)")

    def cpu_s(self) -> float:
        """The replicas' CPU seconds, summed (the service's)."""
        return sum(process_cpu_s(self.children[n].proc.pid) for n in self.names)

    def cpu_by_process(self) -> dict[str, float]:
        """CPU seconds of each replica and of the router, and ``machine_busy``: of every process on
        the machine (the other sessions' too)."""
        return {**{n: process_cpu_s(self.children[n].proc.pid) for n in [*self.names, "router"]},
                "machine_busy": machine_busy_s()}

    def thread_cpu_s(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for n in self.names:
            for name, s in thread_cpu_s(self.children[n].proc.pid).items():
                out[name] = out.get(name, 0.0) + s
        return out

    # ------------------------------------------------------------------ after the load
    def served(self, robots: list[str]) -> dict[str, Any]:
        """The robots each replica served (its owner tokens), and the robots not served by exactly
        one replica, or not by the one rendezvous hashing names."""
        try:  # reported below when it does not come: a robot served twice or not at all
            self._wait(lambda: all(len(self._owners.get(r, ())) == 1 for r in robots), 5.0, "one owner per robot")
        except RuntimeError:
            pass
        with self._lock:
            owners = {r: sorted(self._owners.get(r, ())) for r in robots}
        return {"robots_by_replica": {n: sum(1 for r in robots if owners[r] == [n]) for n in self.names},
                "robots_by_owner": {r: o[0] for r, o in owners.items() if len(o) == 1},
                "not_one_owner": [r for r in robots if len(owners[r]) != 1],
                "not_the_hashed_owner": [r for r in robots if owners[r] != [owner(r, self.names)]]}

    def close(self) -> dict[str, int | None]:
        """End everything: the fleet's session, the replicas, then the router; their exit statuses."""
        if self.session is not None:
            for handle in getattr(self, "_handles", []):
                handle.undeclare()
            self.session.close()
            self.session = None
        codes = {name: child.stop() for name, child in self.children.items() if name != "router"}
        if "router" in self.children:
            codes["router"] = self.children["router"].stop()
        return codes


def run_configuration(model: Path, n: int, robots: list[str], fps: float, seconds: float,
                      workdir: Path) -> dict[str, Any]:
    """The fleet's load against ``n`` fresh replicas; per replica its robots, CPU and poses per CPU s."""
    replicas = Replicas(model, n, workdir)
    try:
        fleet = bench_fleet(replicas, robots, fps, seconds)
        served = replicas.served(robots)
    finally:
        exit_codes = replicas.close()
        logs = {name: child.tail() for name, child in replicas.children.items()}
    per_robot = round(fps * seconds)
    short = fleet["robots_short"]
    cpu = fleet["cpu_s_by_process"]
    by_owner = served.pop("robots_by_owner")
    per_replica = {}
    for name in replicas.names:
        mine = [r for r, o in by_owner.items() if o == name]
        answered = sum(short.get(r, per_robot) for r in mine)
        per_replica[name] = {"robots": served["robots_by_replica"][name], "answered": answered, "cpu_s": cpu[name],
                             "poses_per_cpu_s": round(answered / cpu[name], 1) if cpu[name] > 0 else None}
    ours = sum(cpu[k] for k in cpu if k != "machine_busy") + fleet["fleet_cpu_s"]
    return {"replicas": n, **fleet,
            "per_replica": per_replica, "router_cpu_s": cpu["router"],
            "others_cpu_s": round(cpu["machine_busy"] - ours, 3),
            # the cores the replicas got over the window, and what the others left them at most
            "replica_cores": round(fleet["service_cpu_s"] / fleet["drain_s"], 2),
            "cores_left_for_replicas": round(os.cpu_count() - (cpu["machine_busy"] - fleet["service_cpu_s"])
                                             / fleet["drain_s"], 2),
            "machine_cpu_share": round(cpu["machine_busy"] / (os.cpu_count() * fleet["drain_s"]), 3),
            "ownership": served, "exit_codes": exit_codes,
            "logs": logs if fleet["dropped"] or any(c != 0 for c in exit_codes.values()) else {}}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=300)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--replicas", default="1,2,1,2,3",
                        help="the configurations, in the order run (alternated: the other sessions' load drifts)")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "scaling.json")
    args = parser.parse_args()

    counts = [int(v) for v in args.replicas.split(",")]
    robots = [f"f{i:03d}" for i in range(args.robots)]
    load_before = os.getloadavg()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        model = save_model(train_model(generate("01", "correct"), GWRParams()), Path(tmp) / "model.npz")
        for i, n in enumerate(counts):
            runs.append(run_configuration(model, n, robots, args.fps, args.seconds, Path(tmp) / f"run{i}"))
            print(_line(runs[-1]), flush=True)
    by_n: dict[int, list[dict[str, Any]]] = {}
    for run in runs:
        by_n.setdefault(run["replicas"], []).append(run)

    def mean(n: int, key: str) -> float | None:
        values = [r[key] for r in by_n.get(n, [])]
        return sum(values) / len(values) if values else None

    speedup = {f"{n}_over_1": {key: round(mean(n, key) / mean(1, key), 2) for key in ("throughput_per_s", "poses_per_cpu_s")}
               for n in by_n if n != 1 and 1 in by_n}
    result = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                    "load_average_before": load_before, "load_average_after": os.getloadavg()},
        "configurations": runs, "speedup": speedup,
        "note": f"measured on {time.strftime('%Y-%m-%d')} on this {os.cpu_count()}-core machine, shared with other "
                "sessions (others_cpu_s: what the rest of the machine used in the same window); the fleet (this "
                "process, fleet_cpu_s) and the router (router_cpu_s) run on the same cores as the replicas, so N "
                "replicas get less than N cores; poses_per_cpu_s is of the replicas only",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = args.out.with_suffix(".json.tmp")
    tmp_out.write_text(json.dumps(result, indent=1))
    tmp_out.replace(args.out)
    for n, s in speedup.items():
        print(f"speed-up {n}: throughput {s['throughput_per_s']}x, poses per CPU second {s['poses_per_cpu_s']}x")
    print(f"load average {load_before} -> {os.getloadavg()}; wrote {args.out}")
    return 0


def _line(run: dict[str, Any]) -> str:
    replicas = ", ".join(f"{name} {r['robots']} robots {r['cpu_s']:.1f} CPU s ({r['poses_per_cpu_s']}/CPU s)"
                         for name, r in run["per_replica"].items())
    return (f"{run['replicas']} replica(s): {run['feedback_received']}/{run['poses_sent']} answered, "
            f"{run['duplicates']} duplicates, {run['reordered']} reordered, {run['throughput_per_s']:.0f}/s "
            f"(sent {run['send_rate_per_s']:.0f}/s), p50 {run['p50_ms']:.1f} ms, p99 {run['p99_ms']:.1f} ms; "
            f"{replicas}; router {run['router_cpu_s']:.1f}, fleet {run['fleet_cpu_s']:.1f}, others "
            f"{run['others_cpu_s']:.1f} CPU s; machine {run['machine_cpu_share']:.0%} busy over {run['drain_s']} s, "
            f"the replicas got {run['replica_cores']} cores")


if __name__ == "__main__":
    sys.exit(main())
