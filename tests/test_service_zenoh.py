"""The feedback service on real Zenoh sessions over loopback: in one process, and `coach serve` in
another process driven by a plain zenoh client written here (its own JSON, not the project's codec)."""
from __future__ import annotations

import json
import os
import re
import signal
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

from adapters.zenoh_bus import ZenohBus
from adapters.zenoh_config import default_config
from controller.commands.train import train_model
from gwr.params import GWRParams
from gwr.service import FeedbackService
from gwr.store import save_model
from sim.dataset import generate

WAIT_S = 10.0


def wait_for(condition: Any, timeout: float = WAIT_S, what: Any = "condition") -> None:
    """Until ``condition()``; ``what`` (a text, or a callable giving one) says what was awaited."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what() if callable(what) else what}")
        time.sleep(0.01)


@pytest.fixture(scope="module")
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    model = train_model(generate("01", "correct"), GWRParams())
    return save_model(model, tmp_path_factory.mktemp("zmodel") / "model.npz")


def pose_payload(seq: int, kp: np.ndarray) -> dict[str, Any]:
    return {"seq": seq, "stamp": seq / 30.0, "width": 480, "height": 320, "keypoints": kp.tolist()}


# --------------------------------------------------------------------------- one process
@pytest.fixture
def two_sessions() -> Iterator[tuple[ZenohBus, ZenohBus]]:
    server = ZenohBus(default_config())
    client = None
    try:
        # the client sends its poses in a burst: they block on a full transmit queue rather than
        # being dropped there (a robot's stream at 30 fps drops stale poses), so each is answered
        client = ZenohBus(default_config(connect=server.locators()), blocking_kinds=("events", "feedback", "pose"))
        yield server, client
    finally:
        if client is not None:
            client.close()
        server.close()


def test_service_and_client_in_two_sessions_of_one_process(two_sessions: tuple[ZenohBus, ZenohBus],
                                                           model_path: Path, tmp_path: Path) -> None:
    from gwr.store import load_model
    server, client = two_sessions
    alive: dict[str, bool] = {}
    feedback: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    client.watch_liveliness("coach/*/service", lambda k, a: alive.__setitem__(k, a), direct=True)
    client.subscribe("coach/r1/feedback", lambda _k, p: feedback.append(p), direct=True)
    client.subscribe("coach/r1/events", lambda _k, p: events.append(p), direct=True)
    service = FeedbackService(server, load_model(model_path), ["r1", "r2"], data_dir=tmp_path).start()
    try:
        wait_for(lambda: alive.get("coach/r1/service") and alive.get("coach/r2/service"), what="tokens")
        (reply,) = client.query_sync("coach/r1/control", {"cmd": "start", "user": "", "exercise": "squat"})
        assert reply["ok"] is True
        (bad,) = client.query_sync("coach/r1/control", {"cmd": "fly"})
        assert bad["ok"] is False and "cmd" in bad["error"]
        frames = np.concatenate([generate("01", "correct")] * 2)
        for i, kp in enumerate(frames, start=1):
            client.publish("coach/r1/pose", pose_payload(i, kp))
        wait_for(lambda: len(feedback) == len(frames), what=lambda: f"feedback ({len(feedback)} of {len(frames)})")
        assert [f["seq"] for f in feedback] == list(range(1, len(frames) + 1))
        wait_for(lambda: len([e for e in events if e["event"] == "rep_done"]) == 2, what="rep_done")
    finally:
        service.close()
    wait_for(lambda: alive.get("coach/r1/service") is False, what="token withdrawn")


# --------------------------------------------------------------------------- two processes
@pytest.fixture
def served(model_path: Path, tmp_path: Path) -> Iterator[tuple[subprocess.Popen, str]]:
    """`coach serve` in a subprocess; yields it and the endpoint it listens on."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "controller.cli", "serve", "--model", str(model_path), "--robots", "r1,r2",
         "--data-dir", str(tmp_path / "data")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        match = re.search(r"on (tcp/127\.0\.0\.1:\d+)", line)
        if match is None:
            raise AssertionError(f"coach serve did not start: {line!r} {proc.stderr.read() if proc.poll() is not None else ''}")
        yield proc, match.group(1)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()


@pytest.fixture
def plain_session(served: tuple[subprocess.Popen, str]) -> Iterator[zenoh.Session]:
    """A zenoh session configured here, by hand: peer, no multicast, connected to the service."""
    _, endpoint = served
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    session = zenoh.open(config)
    try:
        yield session
    finally:
        session.close()


def ask(session: zenoh.Session, key: str, request: dict[str, Any]) -> dict[str, Any]:
    replies = list(session.get(key, payload=json.dumps(request).encode(), timeout=5.0))
    assert len(replies) == 1 and replies[0].ok is not None
    return json.loads(replies[0].ok.payload.to_bytes())


def test_contract_with_a_plain_zenoh_client_and_coach_serve_in_another_process(
        served: tuple[subprocess.Popen, str], plain_session: zenoh.Session) -> None:
    proc, _ = served
    session = plain_session
    tokens: dict[str, bool] = {}
    lock = threading.Lock()
    feedback: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []

    def on_token(sample: zenoh.Sample) -> None:
        tokens[str(sample.key_expr)] = sample.kind == zenoh.SampleKind.PUT

    def collect(into: list) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                into.append(json.loads(sample.payload.to_bytes()))
        return on_sample

    watch = session.liveliness().declare_subscriber("coach/*/service", on_token, history=True)
    subs = [session.declare_subscriber("coach/r1/feedback", collect(feedback)),
            session.declare_subscriber("coach/r1/events", collect(events))]
    try:
        wait_for(lambda: tokens.get("coach/r1/service") and tokens.get("coach/r2/service"), what="tokens")
        assert ask(session, "coach/r1/control", {"cmd": "start", "user": "", "exercise": "squat"})["ok"] is True
        assert ask(session, "coach/r1/control", {"cmd": "start", "exercise": "pushup"})["ok"] is False
        frames = generate("01", "arms")
        # sent in a burst, so blocking on a full transmit queue (zenoh's default for a put drops
        # there): every pose is to reach the service, which must answer each
        block = zenoh.CongestionControl.BLOCK
        for i, kp in enumerate(frames, start=1):
            session.put("coach/r1/pose", json.dumps(pose_payload(i, kp)).encode(), congestion_control=block)
        session.put("coach/r1/pose", b"not json", congestion_control=block)  # dropped by the service, which keeps running
        session.put("coach/r1/pose", json.dumps(pose_payload(len(frames) + 1, frames[-1])).encode(),
                    congestion_control=block)
        wait_for(lambda: len(feedback) == len(frames) + 1, what=lambda: f"feedback ({len(feedback)} of {len(frames) + 1})")
        with lock:
            got = list(feedback)
        assert [f["seq"] for f in got] == list(range(1, len(frames) + 2))
        for f in got:
            assert set(f) >= {"seq", "frame", "joint_error_px", "joint_red", "flagged", "d_pose_px",
                              "rep", "phase", "tempo"}
            assert len(f["joint_error_px"]) == 25 and len(f["joint_red"]) == 25
        wait_for(lambda: any(e["event"] == "rep_done" for e in events), what="rep_done")
        rep = next(e for e in events if e["event"] == "rep_done")
        assert rep["dominant_issue"] == "arms"

        proc.send_signal(signal.SIGTERM)
        wait_for(lambda: tokens.get("coach/r1/service") is False and tokens.get("coach/r2/service") is False,
                 what="tokens withdrawn")
        assert proc.wait(timeout=WAIT_S) == 0
    finally:
        for s in subs:
            s.undeclare()
        watch.undeclare()


# `coach serve` whose zenoh session will not close (``session.close`` keeps raising "Already
# borrowed", as when a callback is still inside the session): run with that one method replaced.
_SESSION_STUCK = """
import sys
import adapters.zenoh_bus as zb
def stuck(self):
    raise RuntimeError("Already borrowed")
zb.ZenohBus._close_transport = stuck
from controller.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _serve_then_sigterm(script: str, model_path: Path, tmp_path: Path) -> tuple[int, str]:
    """``coach serve --robots r1`` run by ``script``, stopped by SIGTERM as soon as it says it
    serves: its exit status and what it wrote to stderr (the deadline only detects a hang)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", script, "serve", "--model", str(model_path), "--robots", "r1",
         "--data-dir", str(tmp_path / "data")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        line = proc.stdout.readline()
        assert re.search(r"serving r1 on tcp/127\.0\.0\.1:\d+", line), (line, proc.poll())
        proc.send_signal(signal.SIGTERM)
        status = proc.wait(timeout=WAIT_S)
        return status, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


def test_a_replica_whose_zenoh_session_will_not_close_still_exits_on_sigterm(model_path: Path,
                                                                            tmp_path: Path) -> None:
    """A session left open can hold the interpreter's exit: the replica says so and leaves, status 1,
    with the robots' tokens withdrawn and the profiles flushed before."""
    status, err = _serve_then_sigterm(_SESSION_STUCK, model_path, tmp_path)
    assert status == 1 and "stopped (the zenoh session would not close)" in err, (status, err)


_SLOW_SETUP = """
import gc, sys, time
freeze = gc.freeze
gc.freeze = lambda: (time.sleep(0.5), freeze())
from controller.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_sigterm_right_after_the_service_says_it_serves_stops_it_cleanly(model_path: Path, tmp_path: Path) -> None:
    """A stop asked for while the serving loop is still being set up is kept: exit 0, "stopped",
    not a death by the signal's default action (status -15) with the robots' tokens left to expire.
    The set-up is made to take half a second (``gc.freeze`` slowed), so the signal lands in it."""
    status, err = _serve_then_sigterm(_SLOW_SETUP, model_path, tmp_path)
    assert status == 0 and "stopped" in err, (status, err)
