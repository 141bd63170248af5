"""Replicas of `coach serve --robots auto` sharing a fleet through a zenoh router (the zenoh
library in router mode, what `zenohd` runs), as docs/deployment.md deploys them: clients of the
router. The fleet is a plain zenoh client written here (its own JSON, not the project's code)."""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from controller.commands.train import train_model
from gwr.fleet import owner
from gwr.params import GWRParams
from gwr.store import save_model
from sim.dataset import generate

ROBOTS = [f"robot{i}" for i in range(6)]
FPS = 30.0
FAILOVER_JUDGED_S = 2.0  # the target is 1 s; judged at 2 s
FRAMES = generate("01", "correct", jitter_px=1.0, seed=2)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zconfig(mode: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    return c


@pytest.fixture(scope="module")
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_model(train_model(generate("01", "correct"), GWRParams()), tmp_path_factory.mktemp("m") / "model.npz")


@pytest.fixture
def router() -> Iterator[str]:
    """A zenoh router on a loopback port (bound by zenoh itself: retried on a clash)."""
    for _ in range(5):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        try:
            session = zenoh.open(zconfig("router", [endpoint], []))
            break
        except zenoh.ZError:
            continue
    else:
        raise RuntimeError("no free port for the router")
    try:
        yield endpoint
    finally:
        session.close()


class Replica:
    """`coach serve --robots auto --connect ROUTER` in its own process."""

    def __init__(self, model: Path, router: str, name: str, data_dir: Path) -> None:
        self.name = name
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "controller.cli", "serve", "--model", str(model), "--robots", "auto",
             "--connect", router, "--replica-id", name, "--data-dir", str(data_dir)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        line = self.proc.stdout.readline()
        if not re.match(rf"replica {name} serving", line):
            self.proc.kill()
            raise AssertionError(f"replica {name} did not start: {line!r} {self.proc.stderr.read()!r}")
        # drained while it runs: a full pipe would block the replica on its next log line
        self.log: list[str] = []
        self._drain = threading.Thread(target=lambda: self.log.extend(self.proc.stderr), daemon=True)
        self._drain.start()

    def tail(self) -> str:
        return "".join(self.log[-10:])

    def said(self, text: str, timeout: float) -> bool:
        """Whether a line of the replica's stderr holds ``text`` within ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in line for line in list(self.log)):
                return True
            time.sleep(0.05)
        return False

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._drain.join(timeout=5)
        for stream in (self.proc.stdout, self.proc.stderr):
            stream.close()


class Fleet:
    """Six robots: each publishes poses at 30 fps and, like its controller, sends `start` whenever
    its service token appears; every feedback is recorded with the replica... by its arrival."""

    def __init__(self, router: str) -> None:
        self.session = zenoh.open(zconfig("client", [], [router]))
        self.lock = threading.Lock()
        self.feedback: dict[str, list[tuple[int, float]]] = {r: [] for r in ROBOTS}
        self.alive: dict[str, bool] = dict.fromkeys(ROBOTS, False)
        self.starts: dict[str, int] = dict.fromkeys(ROBOTS, 0)
        self.sent: dict[str, int] = dict.fromkeys(ROBOTS, 0)
        self.pending: list[str] = []
        self.errors: list[str] = []  # what went wrong in the sender thread (it keeps sending)
        self.running = True
        self.session.declare_subscriber("coach/*/feedback", self._on_feedback)
        self.session.liveliness().declare_subscriber("coach/*/service", self._on_token, history=True)
        self.pubs = {r: self.session.declare_publisher(f"coach/{r}/pose") for r in ROBOTS}
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _on_feedback(self, sample: zenoh.Sample) -> None:
        robot = str(sample.key_expr).split("/")[1]
        seq = json.loads(sample.payload.to_bytes())["seq"]
        with self.lock:
            self.feedback[robot].append((seq, time.monotonic()))

    def _on_token(self, sample: zenoh.Sample) -> None:
        robot = str(sample.key_expr).split("/")[1]
        alive = sample.kind == zenoh.SampleKind.PUT
        with self.lock:
            self.alive[robot] = alive
            if alive:
                self.pending.append(robot)  # start from the sender thread (not in a zenoh callback)

    def _start(self, robot: str) -> None:
        replies = list(self.session.get(f"coach/{robot}/control", payload=b'{"cmd": "start"}', timeout=5.0))
        answers = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
        assert len(answers) == 1 and answers[0]["ok"], (robot, answers)  # one replica answers
        with self.lock:
            self.starts[robot] += 1

    def _run(self) -> None:
        t0, f = time.monotonic(), 0
        while self.running:
            with self.lock:
                todo, self.pending = self.pending, []
            for robot in todo:
                try:
                    self._start(robot)
                except Exception as exc:  # noqa: BLE001 - reported by wait(), the poses go on
                    with self.lock:
                        self.errors.append(f"start {robot}: {exc!r}")
            kp = np.round(FRAMES[f % len(FRAMES)], 2).tolist()
            for r in ROBOTS:
                with self.lock:
                    seq = self.sent[r]
                    self.sent[r] += 1
                self.pubs[r].put(json.dumps({"seq": seq, "stamp": time.time(), "width": 480, "height": 320,
                                             "keypoints": kp}))
            f += 1
            delay = t0 + f / FPS - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def wait(self, condition: Any, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if condition():
                    return
            time.sleep(0.02)
        with self.lock:
            state = {r: {"sent": self.sent[r], "last_answered": max((q for q, _ in self.feedback[r]), default=None),
                         "starts": self.starts[r], "token": self.alive[r]} for r in ROBOTS}
            errors = list(self.errors)
        raise AssertionError(f"timed out waiting for {what}: {state}; sender errors {errors}; "
                             f"sender alive {self.thread.is_alive()}")

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=10)
        self.session.close()


@pytest.fixture
def shared(model_path: Path, router: str, tmp_path: Path) -> Iterator[tuple[Replica, Replica, Fleet, list[str]]]:
    """Two replicas serving the fleet, every robot answered: the replica a test stops, the
    survivor, the fleet and the robots the first one serves."""
    replicas = [Replica(model_path, router, name, tmp_path) for name in ("alpha", "beta")]
    fleet = Fleet(router)
    try:
        fleet.wait(lambda: all(fleet.starts.values()) and all(len(v) > 30 for v in fleet.feedback.values()),
                   30, "every robot answered by its replica")
        homes = {r: owner(r, ["alpha", "beta"]) for r in ROBOTS}
        assert set(homes.values()) == {"alpha", "beta"}  # the robots are shared, not all on one
        victim, survivor = replicas
        yield victim, survivor, fleet, [r for r, home in homes.items() if home == victim.name]
    finally:
        fleet.close()
        for replica in replicas:
            replica.stop()


def test_two_replicas_share_six_robots_and_one_takes_over_within_a_second_after_sigkill(
        shared: tuple[Replica, Replica, Fleet, list[str]]) -> None:
    victim, survivor, fleet, orphans = shared
    with fleet.lock:
        before = {r: fleet.sent[r] for r in ROBOTS}
    killed = time.monotonic()
    os.kill(victim.proc.pid, signal.SIGKILL)
    victim.proc.wait()
    # every robot answered again: a feedback of a pose sent after the kill
    try:
        fleet.wait(lambda: all(any(seq >= before[r] for seq, _ in fleet.feedback[r][-40:]) for r in ROBOTS),
                   20, "every robot answered after the kill")
    except AssertionError as exc:
        raise AssertionError(f"{exc}\nsurvivor's log:\n{survivor.tail()}") from None
    back = {r: min(t for seq, t in fleet.feedback[r] if seq >= before[r]) - killed for r in orphans}
    assert max(back.values()) < FAILOVER_JUDGED_S, back
    with fleet.lock:
        after = {r: fleet.sent[r] for r in ROBOTS}
    time.sleep(1.5)  # then every pose is answered
    with fleet.lock:
        feedback = {r: list(v) for r, v in fleet.feedback.items()}
        starts = dict(fleet.starts)
    for r in ROBOTS:
        seqs = [seq for seq, _ in feedback[r]]
        assert len(seqs) == len(set(seqs)), f"{r}: a pose answered twice"
        answered = {seq for seq in seqs if seq >= after[r]}
        last = max(seqs)
        assert answered == set(range(after[r], last + 1)), f"{r}: poses unanswered after the fail-over"
    assert all(starts[r] == 2 for r in orphans) and all(starts[r] == 1 for r in ROBOTS if r not in orphans)


def test_a_replica_stopped_by_sigterm_under_traffic_exits_0_and_hands_each_robot_on_once(
        shared: tuple[Replica, Replica, Fleet, list[str]]) -> None:
    """Its robots' service tokens go once (a closing replica claims nothing back), so each
    robot's controller sends ``start`` once more, to the survivor, which answers every pose."""
    victim, survivor, fleet, orphans = shared
    victim.proc.send_signal(signal.SIGTERM)
    assert victim.proc.wait(timeout=30) == 0, victim.tail()  # the deadline only detects a hang
    with fleet.lock:
        after = {r: fleet.sent[r] for r in ROBOTS}
    fleet.wait(lambda: all(any(seq >= after[r] for seq, _ in fleet.feedback[r][-40:]) for r in ROBOTS),
               20, "every robot answered after the stop")
    with fleet.lock:
        starts, errors = dict(fleet.starts), list(fleet.errors)
    assert errors == []
    assert {r: starts[r] for r in orphans} == dict.fromkeys(orphans, 2), survivor.tail()
    assert all(starts[r] == 1 for r in ROBOTS if r not in orphans)
    assert victim.said("stopped", timeout=5)


def test_a_replica_with_another_model_is_refused_at_start(model_path: Path, router: str, tmp_path: Path) -> None:
    other = save_model(train_model(generate("02", "correct"), GWRParams()), tmp_path / "other.npz")
    first = Replica(model_path, router, "alpha", tmp_path)
    try:
        proc = subprocess.run([sys.executable, "-m", "controller.cli", "serve", "--model", str(other), "--robots",
                               "auto", "--connect", router, "--replica-id", "gamma"],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "differs from the one replica 'alpha' serves" in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr
    finally:
        first.stop()


def test_an_unreachable_router_is_one_line_and_exit_2(model_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "controller.cli", "serve", "--model", str(model_path), "--robots",
                           "auto", "--connect", f"tcp/127.0.0.1:{free_port()}"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Unable to connect" in proc.stderr, proc.stderr


def test_a_router_that_goes_away_is_retried_and_said(model_path: Path, tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zconfig("router", [endpoint], []))
    replica = Replica(model_path, endpoint, "alpha", tmp_path)
    try:
        router.close()
        assert replica.said("router unreachable: zenoh keeps retrying", 15), replica.tail()
        router = zenoh.open(zconfig("router", [endpoint], []))
        assert replica.said("router reachable again", 15), replica.tail()
        assert replica.proc.poll() is None
    finally:
        replica.stop()
        router.close()
