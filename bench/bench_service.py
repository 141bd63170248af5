"""Benchmark of the feedback service over Zenoh on loopback (``make bench``; not part of ``make test``).

``coach serve`` runs in a subprocess, as deployed; this process is the fleet, a plain zenoh
session putting JSON poses and subscribing to the feedback.

- latency: one robot, one pose at a time; the time from the put to the arrival of its feedback
  (both directions of the transport, the service's scoring and two JSON codecs), p50/p99;
- fleet: ``--robots`` robots at ``--fps`` each for ``--seconds``, paced in one burst of a pose per
  robot every frame period; every feedback is checked to arrive, and in order within its robot;
  the latency under load and the throughput achieved are reported;
- scoring: the batched ``joint_errors`` alone, numpy (and torch when installed: its time over
  numpy's and its largest difference from it, which must stay under 1e-6 px), per batch size.

- the floor: bench/echo.py, a bare zenoh session putting each pose's bytes back, measured in the
  same run at the same pacing (30 fps, one pose at a time) and payload, in alternating rounds;
- the transport's ceiling: the echo under the fleet's load (and at three times its rate), the CPU a
  message costs it and so how many messages one core could take (``transport_ceiling``); the
  fleet's CPU by thread (Python's threads, zenoh's runtime);
- profile: where the service's CPU time goes per pose (stages of one batch, in this process), for
  batches of ``--robots`` robots (``profile``) and of one (``profile_one_robot``, the latency's case,
  back to back and paced at ``--fps``).

Targets (issue 14): p50 at most 1.3 times the echo's and p99 under 3 ms; 300 robots × 30 fps
(9,000 poses/s) with no pose dropped or reordered. Writes ``bench/results/service.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import zenoh

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from controller.commands.train import train_model
from gwr import torch_backend
from gwr.feedback import joint_errors
from gwr.params import GWRParams
from gwr.store import save_model
from sim.dataset import generate

FRAMES = generate("01", "correct", jitter_px=1.0, seed=1)


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def process_cpu_s(pid: int) -> float:
    """CPU seconds a process has used (user + system), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds of a process's threads (schedstat, ns), summed by name: ``python`` (every
    Python thread: Python 3.11 names no thread) and zenoh's runtime (rx, tx, ...)."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip().split("-")[0]
            ns = int((task / "schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):  # the thread ended meanwhile
            continue
        out[name] = out.get(name, 0.0) + ns / 1e9
    return out


def pose_bytes(seq: int, kp: np.ndarray) -> bytes:
    return json.dumps({"seq": seq, "stamp": time.time(), "width": 480, "height": 320,
                       "keypoints": np.round(kp, 2).tolist()}).encode()


class Service:
    """``coach serve`` (or, ``echo=True``, bench/echo.py) in a subprocess, and a plain session connected to it."""

    def __init__(self, model: Path | None, robots: list[str], *, echo: bool = False,
                 tree: Path | None = None, runner: list[str] | None = None) -> None:
        """``tree``: the source tree whose ``coach serve`` runs (default this one; bench/bench_fleet_ab.py
        runs a baseline revision's); ``runner``: the command in place of ``python -m controller.cli``
        (bench/serve_timed.py: the same command, its stages timed)."""
        cli = runner or [sys.executable, "-m", "controller.cli"]
        command = ([sys.executable, str(HERE / "echo.py"), "--robots", ",".join(robots)] if echo else
                   [*cli, "serve", "--model", str(model), "--robots", ",".join(robots)])
        self.echo = echo
        self.proc = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, cwd=tree or HERE.parent,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        line = self.proc.stdout.readline()
        match = re.search(r"on (tcp/127\.0\.0\.1:\d+)", line)
        if match is None:
            self.proc.kill()
            raise RuntimeError(f"coach serve did not start: {line!r}")
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        config.insert_json5("connect/endpoints", json.dumps([match.group(1)]))
        self.session = zenoh.open(config)
        if not echo:
            self._wait_tokens(robots)
        else:
            time.sleep(0.5)  # the routes (the echo has no token to wait for)

    def cpu_s(self) -> float:
        return process_cpu_s(self.proc.pid)

    def cpu_by_process(self) -> dict[str, float]:
        return {"echo" if self.echo else "service": self.cpu_s()}

    def thread_cpu_s(self) -> dict[str, float]:
        return thread_cpu_s(self.proc.pid)

    def _wait_tokens(self, robots: list[str]) -> None:
        # a liveliness subscriber with history (a liveliness get with hundreds of replies was seen
        # never to return here)
        alive: set[str] = set()
        lock = threading.Lock()

        def on_token(sample: zenoh.Sample) -> None:
            with lock:
                (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(str(sample.key_expr))

        sub = self.session.liveliness().declare_subscriber("coach/*/service", on_token, history=True)
        try:
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                with lock:
                    if all(f"coach/{r}/service" in alive for r in robots):
                        return
                time.sleep(0.1)
        finally:
            sub.undeclare()
        raise RuntimeError("service tokens did not appear")

    def start(self, robot: str) -> None:
        if self.echo:
            return
        replies = list(self.session.get(f"coach/{robot}/control", payload=b'{"cmd": "start"}', timeout=5.0))
        if not replies or replies[0].ok is None or not json.loads(replies[0].ok.payload.to_bytes())["ok"]:
            raise RuntimeError(f"start on {robot} failed")

    def close(self) -> int:
        self.session.close()
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=60)  # it drains what is queued first: a fleet behind takes a while
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.stdout.close()


def paced_round_trips(service: Service, robot: str, n: int, fps: float, seq0: int) -> list[float]:
    """``n`` poses at ``fps``, one at a time: the time from each put to its feedback, ms."""
    got = threading.Event()
    arrived: dict[int, float] = {}

    def on_feedback(sample: zenoh.Sample) -> None:
        arrived[json.loads(sample.payload.to_bytes())["seq"]] = time.perf_counter()
        got.set()

    sub = service.session.declare_subscriber(f"coach/{robot}/feedback", on_feedback)
    pub = service.session.declare_publisher(f"coach/{robot}/pose")
    rtts = []
    t0 = time.perf_counter()
    for i in range(n):
        data = pose_bytes(seq0 + i, FRAMES[(seq0 + i) % len(FRAMES)])
        due = t0 + i / fps
        delay = due - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        got.clear()
        sent = time.perf_counter()
        pub.put(data)
        if not got.wait(2.0):
            raise RuntimeError(f"no feedback for pose {seq0 + i}")
        rtts.append((arrived[seq0 + i] - sent) * 1e3)
    sub.undeclare()
    pub.undeclare()
    return rtts


def bench_latency(service: Service, echo: Service, n: int, fps: float, rounds: int) -> dict[str, Any]:
    """The service beside the bare echo at the same pacing and payload, in alternating rounds
    (a burst of load on the machine hits both alike); the first round of each is warm-up."""
    service.start("lat")
    per: dict[str, list[float]] = {"service": [], "echo": []}
    seq = {"service": 0, "echo": 0}
    for r in range(rounds + 1):
        for name, target in (("service", service), ("echo", echo)):
            rtts = paced_round_trips(target, "lat", n, fps, seq[name])
            seq[name] += n
            if r:
                per[name].extend(rtts)

    def stats(v: list[float]) -> dict[str, float]:
        return {"p50_ms": percentile(v, 50), "p90_ms": percentile(v, 90), "p99_ms": percentile(v, 99),
                "max_ms": max(v)}
    out = {name: stats(v) for name, v in per.items()}
    out["p50_over_echo"] = out["service"]["p50_ms"] / out["echo"]["p50_ms"]
    out["p99_over_echo"] = out["service"]["p99_ms"] / out["echo"]["p99_ms"]
    out.update({"poses_per_round": n, "rounds": rounds, "fps": fps})
    return out


def profile_pose_path(model_path: Path, robots: int, frames: int, fps: float | None = None) -> dict[str, Any]:
    """Where the service's CPU time goes per pose, in this process (no transport): the stages of
    one batch of ``robots`` robots (one pose each), timed by wrapping them, CPU microseconds.

    ``fps``: the batches paced at that rate, as the latency's poses come (each then finds the
    caches cold: on this shared machine a pose costs about twice the CPU it costs back to back);
    None: back to back."""
    from adapters.bus import decode, encode
    import gwr.rounds as R
    import gwr.service as S
    from gwr.store import load_model

    class Bus:
        def publish(self, key: str, payload: dict) -> None:
            t = time.process_time()
            encode(payload)
            acc["encode (orjson)"] = acc.get("encode (orjson)", 0.0) + time.process_time() - t

        def declare_token(self, key: str) -> None:
            return None

    acc: dict[str, float] = {}

    def timed(fn: Any, label: str) -> Any:
        def wrapper(*a: Any, **k: Any) -> Any:
            t = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                acc[label] = acc.get(label, 0.0) + time.process_time() - t
        return wrapper

    # the pose path is gwr.rounds (PoseRounds, the service's base class): its names are wrapped there
    saved = {name: getattr(R, name) for name in ("filter_many", "update_many", "track_many")}
    saved_methods = {name: getattr(R.PoseRounds, name) for name in ("_parse", "_feedback", "_after_round")}
    try:
        R.filter_many = timed(saved["filter_many"], "1-euro filter")
        R.update_many = timed(saved["update_many"], "stillness gate")
        R.track_many = timed(saved["track_many"], "phase tracker")
        R.PoseRounds._parse = timed(saved_methods["_parse"], "validation and conversion")
        R.PoseRounds._feedback = timed(saved_methods["_feedback"], "feedback message (and its encode)")
        R.PoseRounds._after_round = timed(saved_methods["_after_round"],
                                          "after the feedback: stillness, wobble, reps, verdicts")
        ids = [f"p{i}" for i in range(robots)]
        svc = S.FeedbackService(Bus(), load_model(model_path), ids, threaded=False, own_intake=False,
                                scorer=timed(S.joint_errors, "scoring (batched joint_errors)"))
        for r in ids:
            svc._control(r, {"cmd": "start"})
        raw = [json.dumps({"seq": f, "stamp": f / 30.0, "width": 480, "height": 320,
                           "keypoints": np.round(FRAMES[f % len(FRAMES)], 2).tolist()}).encode() for f in range(frames)]
        batches = [[("pose", r, raw[f], 0.0) for r in ids] for f in range(frames)]
        t_dec = time.process_time()
        decoded = [[(k, r, decode(p), t) for k, r, p, t in b] for b in batches]
        decode_s = time.process_time() - t_dec
        warm = min(20, frames // 3)
        for b in decoded[:warm]:
            svc._process(b)
        acc.clear()
        total = 0.0
        for b in decoded[warm:]:
            if fps:
                time.sleep(1.0 / fps)
            t = time.process_time()
            svc._process(b)
            total += time.process_time() - t
    finally:
        for name, fn in saved.items():
            setattr(R, name, fn)
        for name, fn in saved_methods.items():
            setattr(R.PoseRounds, name, fn)
    n = robots * (frames - warm)
    stages = {k: round(v / n * 1e6, 2) for k, v in sorted(acc.items(), key=lambda kv: -kv[1])}
    stages["decode (orjson)"] = round(decode_s / (robots * frames) * 1e6, 2)
    return {"robots_per_batch": robots, "paced_fps": fps, "poses": n, "cpu_us_per_pose_in_process": round(total / n * 1e6, 2),
            "stages_cpu_us_per_pose": stages,
            "note": "the encode is inside the feedback message, the stillness gate of tracked robots inside "
                    "'after the feedback'; the rest of the total is the round's own work (interpolation, "
                    "verdict arrays, rounding)"}


def bench_fleet(service: Any, robots: list[str], fps: float, seconds: float) -> dict[str, Any]:
    """``service``: a :class:`Service` or anything with its ``session``, ``start``, ``cpu_s``,
    ``cpu_by_process`` and ``thread_cpu_s`` (bench/bench_scaling.py's replicas). A pose answered
    twice is a duplicate, one answered before an earlier one of its robot is reordered; this
    process's CPU (the fleet: sending and receiving) is ``fleet_cpu_s``."""
    for r in robots:
        service.start(r)
    lock = threading.Lock()
    last_seq = dict.fromkeys(robots, -1)
    received = dict.fromkeys(robots, 0)
    reordered = duplicates = 0
    last_at = 0.0
    sent_at: dict[tuple[str, int], float] = {}
    latencies: list[float] = []

    def on_feedback(sample: zenoh.Sample) -> None:
        nonlocal reordered, duplicates, last_at
        now = time.perf_counter()
        robot = str(sample.key_expr).split("/")[1]
        seq = orjson.loads(sample.payload.to_bytes())["seq"]
        with lock:
            t = sent_at.pop((robot, seq), None)
            if t is None:  # every pose's send time is noted before its put: answered already
                duplicates += 1
                return
            if seq < last_seq[robot]:
                reordered += 1
            last_seq[robot] = seq
            received[robot] += 1
            last_at = now
            latencies.append((now - t) * 1e3)

    # the feedback keys declared: zenoh caches the route of a declared key, and computes that of
    # any other key a wildcard subscriber receives sample by sample (~40 us each at 300 robots)
    declared = [service.session.declare_keyexpr(f"coach/{r}/feedback") for r in robots]
    sub = service.session.declare_subscriber("coach/*/feedback", on_feedback)
    # BLOCK: a pose the fleet sends must not be dropped by its own queue (zenoh drops by default).
    pubs = {r: service.session.declare_publisher(f"coach/{r}/pose", congestion_control=zenoh.CongestionControl.BLOCK)
            for r in robots}
    n_frames = round(fps * seconds)
    cpu0, threads0, procs0 = service.cpu_s(), service.thread_cpu_s(), service.cpu_by_process()
    fleet_cpu0 = time.process_time()
    templates = [np.round(kp, 2).tolist() for kp in FRAMES]
    period = 1.0 / fps
    start = time.perf_counter()
    late = 0
    for f in range(n_frames):
        due = start + f * period
        delay = due - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        else:
            late += 1
        # one frame's pose is the same bytes for every robot: encoded once, so that the fleet's
        # own JSON does not take the CPU the service needs (9,000 dumps a second would)
        data = json.dumps({"seq": f, "stamp": due, "width": 480, "height": 320,
                           "keypoints": templates[f % len(templates)]}).encode()
        for r in robots:
            with lock:
                sent_at[(r, f)] = time.perf_counter()
            pubs[r].put(data)
    send_s = time.perf_counter() - start
    deadline = time.perf_counter() + 20
    total = n_frames * len(robots)
    while time.perf_counter() < deadline:
        with lock:
            if sum(received.values()) >= total:
                break
        time.sleep(0.05)
    drain_s = time.perf_counter() - start
    cpu = service.cpu_s() - cpu0
    fleet_cpu = time.process_time() - fleet_cpu0
    threads = {k: v - threads0.get(k, 0.0) for k, v in service.thread_cpu_s().items()}
    procs = {k: round(v - procs0[k], 3) for k, v in service.cpu_by_process().items()}
    sub.undeclare()
    for p in pubs.values():
        p.undeclare()
    del declared  # kept until here; they go with the session
    got = sum(received.values())
    return {"robots": len(robots), "fps": fps, "seconds": seconds, "poses_sent": total,
            "feedback_received": got, "dropped": total - got, "reordered": reordered, "duplicates": duplicates,
            "send_rate_per_s": total / send_s, "drain_s": round(drain_s, 2),
            # over the time to the last feedback (not to the deadline, when one is missing)
            "throughput_per_s": got / (last_at - start) if got else 0.0,
            "robots_short": {r: c for r, c in received.items() if c < n_frames},
            "late_frames_of_sender": late, "service_cpu_s": round(cpu, 3), "cpu_s_by_process": procs,
            "fleet_cpu_s": round(fleet_cpu, 3),
            "poses_per_cpu_s": round(got / cpu, 1) if cpu > 0 else None,
            "cpu_us_per_pose_by_thread": {k: round(v / got * 1e6, 1) for k, v in
                                          sorted(threads.items(), key=lambda kv: -kv[1]) if got and v > 0},
            "p50_ms": percentile(latencies, 50), "p99_ms": percentile(latencies, 99),
            "max_ms": max(latencies) if latencies else float("nan")}


def bench_transport_ceiling(robots: list[str], fps: float, seconds: float) -> dict[str, Any]:
    """The bare echo (bench/echo.py) under the fleet's load, then at three times its rate: the CPU a
    message costs a Python zenoh process that only receives it and puts it back, and so how many
    one core could take (what the service's throughput is to be judged against)."""
    echo = Service(None, robots, echo=True)
    try:
        at_rate = bench_fleet(echo, robots, fps, seconds)
        faster = bench_fleet(echo, robots, 3 * fps, min(seconds, 4.0))
    finally:
        echo.close()
    us = at_rate["service_cpu_s"] / max(at_rate["feedback_received"], 1) * 1e6
    return {"at_fleet_rate": at_rate, "at_3x_rate": faster, "cpu_us_per_message": round(us, 1),
            "messages_per_cpu_s": round(1e6 / us) if us > 0 else None,
            "note": "messages_per_cpu_s is the ceiling of one core for a Python zenoh process doing nothing "
                    "else (from the CPU a message costs at the fleet's rate); at_3x_rate says what one echo "
                    "process achieved with this process as the fleet on the same machine"}


def _time_call(fn: Any, args: tuple, kwargs: dict[str, Any], reps: int) -> float:
    t = time.perf_counter()
    for _ in range(reps):
        fn(*args, **kwargs)
    return (time.perf_counter() - t) / reps


def bench_scoring(params: GWRParams, sizes: list[int], rounds: int = 5) -> dict[str, Any]:
    """The batched distance alone, as the service calls it (a held roll per pair), per batch size.

    numpy and, when installed, torch (:mod:`gwr.torch_backend`) are timed in alternating rounds
    (the median round counts, so a burst of load on the machine hits both alike); torch's result
    must equal numpy's within 1e-6 px, with a per-frame estimated roll too.
    """
    backends: dict[str, Any] = {"numpy": joint_errors}
    if torch_backend.available():  # optional [torch] extra
        backends["torch"] = torch_backend.joint_errors_torch
    out: dict[str, Any] = {name: {} for name in backends}
    compare: dict[str, Any] = {}
    rng = np.random.default_rng(0)
    for n in sizes:
        idx = rng.integers(0, len(FRAMES), n)
        obs, exp = FRAMES[idx], FRAMES[(idx + 1) % len(FRAMES), :, :2]
        roll = rng.uniform(-0.05, 0.05, n)
        reps = max(5, 2000 // n)
        times: dict[str, list[float]] = {name: [] for name in backends}
        for fn in backends.values():
            fn(obs, exp, params, roll=roll)  # warm-up
        for _ in range(rounds):
            for name, fn in backends.items():
                times[name].append(_time_call(fn, (obs, exp, params), {"roll": roll}, reps))
        for name in backends:
            per_call = float(np.median(times[name]))
            out[name][str(n)] = {"us_per_call": per_call * 1e6, "us_per_pose": per_call / n * 1e6}
        if "torch" in backends:
            diff = max(float(np.nanmax(np.abs(backends["torch"](obs, exp, params, roll=r) - joint_errors(obs, exp, params, roll=r))))
                       for r in (roll, None))
            if not diff <= 1e-6:
                raise RuntimeError(f"torch backend differs from numpy by {diff:g} px at n={n}")
            compare[str(n)] = {"torch_over_numpy_time": out["torch"][str(n)]["us_per_call"] / out["numpy"][str(n)]["us_per_call"],
                               "max_abs_diff_px": diff}
    if "torch" in backends:
        torch = torch_backend._torch()
        out["torch_vs_numpy"] = compare
        out["torch_ahead_at"] = [int(n) for n, c in compare.items() if c["torch_over_numpy_time"] < 1.0]
        out["torch_version"], out["torch_threads"] = torch.__version__, torch.get_num_threads()
    else:
        out["torch"] = "not installed (optional [torch] extra)"
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=300)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--latency-poses", type=int, default=300, help="poses per round and target")
    parser.add_argument("--latency-rounds", type=int, default=4)
    parser.add_argument("--out", type=Path, default=HERE / "results" / "service.json")
    args = parser.parse_args()

    params = GWRParams()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        model = save_model(train_model(generate("01", "correct"), params), Path(tmp) / "model.npz")
        profile = profile_pose_path(model, min(args.robots, 300), 130)  # the reps finish within it
        # the latency's case: a batch of one, back to back and paced at the latency's rate (six reps)
        profile_one = {"back_to_back": profile_pose_path(model, 1, 630),
                       "paced": profile_pose_path(model, 1, 630, fps=args.fps)}
        fleet_ids = [f"f{i:03d}" for i in range(args.robots)]
        service = Service(model, ["lat", *fleet_ids])
        echo = Service(None, ["lat"], echo=True)
        try:
            latency = bench_latency(service, echo, args.latency_poses, args.fps, args.latency_rounds)
            echo.close()
            fleet = bench_fleet(service, fleet_ids, args.fps, args.seconds)
        finally:
            exit_code = service.close()
            if echo.proc.poll() is None:
                echo.close()
        ceiling = bench_transport_ceiling(fleet_ids, args.fps, args.seconds)
    fleet["cpu_per_pose_over_echo"] = round(ceiling["messages_per_cpu_s"] / fleet["poses_per_cpu_s"], 2)
    scoring = bench_scoring(params, [1, 10, 100, 1000])
    result = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                    "load_average_before": load_before, "load_average_after": os.getloadavg()},
        "latency": latency, "profile": profile, "profile_one_robot": profile_one, "fleet": fleet,
        "transport_ceiling": ceiling, "scoring": scoring, "serve_exit_code": exit_code,
        "targets": {"latency_p50_over_echo": 1.3, "latency_p99_ms": 3.0, "fleet_poses_per_s": 9000,
                    "transport_ceiling_per_core": ceiling["messages_per_cpu_s"],
                    "latency_met": bool(latency["p50_over_echo"] <= 1.3 and latency["service"]["p99_ms"] < 3.0),
                    "fleet_met": bool(fleet["dropped"] == 0 and fleet["reordered"] == 0
                                      and fleet["throughput_per_s"] >= 9000)},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    lat = latency
    print(f"latency at {lat['fps']:g} fps: service p50 {lat['service']['p50_ms']:.3f} ms, p99 "
          f"{lat['service']['p99_ms']:.3f} ms; echo p50 {lat['echo']['p50_ms']:.3f} ms, p99 {lat['echo']['p99_ms']:.3f} ms;"
          f" p50 {lat['p50_over_echo']:.2f}x the echo")
    for prof in (profile_one["paced"], profile_one["back_to_back"], profile):
        pacing = f"paced at {prof['paced_fps']:g} fps" if prof["paced_fps"] else "back to back"
        print(f"profile (CPU us/pose, {prof['robots_per_batch']} robot(s) a batch, {pacing}): total "
              f"{prof['cpu_us_per_pose_in_process']}: " + ", ".join(f"{k} {v}" for k, v in prof['stages_cpu_us_per_pose'].items()))
    print(f"fleet {fleet['robots']} robots x {fleet['fps']:g} fps: {fleet['feedback_received']}/"
          f"{fleet['poses_sent']} feedback, {fleet['duplicates']} duplicates, {fleet['reordered']} reordered, "
          f"{fleet['throughput_per_s']:.0f}/s ({fleet['poses_per_cpu_s']} per CPU second of the service), "
          f"p50 {fleet['p50_ms']:.2f} ms, p99 {fleet['p99_ms']:.2f} ms; CPU us/pose by thread "
          f"{fleet['cpu_us_per_pose_by_thread']}")
    echo_fleet, echo_3x = ceiling["at_fleet_rate"], ceiling["at_3x_rate"]
    print(f"transport ceiling (bare echo): {ceiling['cpu_us_per_message']} CPU us/message at "
          f"{echo_fleet['throughput_per_s']:.0f}/s ({echo_fleet['dropped']} lost), so "
          f"{ceiling['messages_per_cpu_s']}/s on one core; offered {echo_3x['send_rate_per_s']:.0f}/s it answered "
          f"{echo_3x['throughput_per_s']:.0f}/s; the service costs {fleet['cpu_per_pose_over_echo']}x its CPU a pose")
    for name in ("numpy", "torch"):
        rows = scoring.get(name)
        if isinstance(rows, dict):
            print(f"scoring {name}: " + ", ".join(f"n={n}: {r['us_per_call']:.0f} us/call ({r['us_per_pose']:.2f} us/pose)"
                                                  for n, r in rows.items()))
    print(f"load average {load_before} -> {os.getloadavg()}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
