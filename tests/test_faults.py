"""Faults during a coaching session ("Nothing lost, nobody in"): each injected for real, its outcome asserted.

The world is ``coach simulate``'s: the simulated Pepper over qi on loopback, the controller and the
feedback service over loopback Zenoh. The service outage kills a real ``coach serve`` process with
SIGKILL; the NAOqi drop stops the simulated Pepper and starts a new one on the same port; the
signal tests run ``coach`` as a subprocess and send it SIGINT/SIGTERM mid-session.
"""
from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from adapters.openpose import write_sequence
from behaviours.loader import load_behaviour
from behaviours.schema import Behaviour, Timeout
from controller.cli import main
from controller.models import simulated_expert_model
from controller.simulation import run_simulation
from gwr.store import load_profile, profile_subnodes, save_model, save_profile
from sim.dataset import generate
from sim.pepper import SimulatedPepper
from sim.scenario import parse_scenario

REPO = Path(__file__).resolve().parents[1]
PAUSE = ("I need a moment.", "Just a moment, please.")
FAST = {"user": "kim", "avatar": "07", "new_user": False, "reaction_frames": 5}


def with_timeout(behaviour: Behaviour, state: str, seconds: float) -> Behaviour:
    spec = behaviour.states[state]
    states = dict(behaviour.states)
    states[state] = dataclasses.replace(spec, timeout=Timeout(seconds, spec.timeout.trigger))
    return dataclasses.replace(behaviour, states=states)


def restored(pepper: dict[str, Any]) -> None:
    """The simulated Pepper's tablet hidden last, awareness and autonomous life as before the session."""
    calls = pepper["calls"]
    assert "ALTabletService.hideWebview" in calls
    assert calls.index("ALTabletService.showWebview") < len(calls) - 1 - calls[::-1].index("ALTabletService.hideWebview")
    assert pepper["awareness_enabled"] is True and pepper["life_state"] == "solitary"
    assert all(pepper["abilities"].values()), pepper["abilities"]


def test_a_killed_coach_serve_pauses_once_and_a_new_one_resumes_the_count(tmp_path: Path):
    scenario = parse_scenario({**FAST, "service": "process", "time_scale": 1, "timeout_s": 40,
                               "coaching": {"reps": 2}, "reps": ["correct", "correct"], "rep_frames": 60,
                               "rest_frames": 15,
                               "faults": [{"kind": "service_down", "after_rep": 1, "seconds": 0.5}]}, "kill.yaml")
    result = run_simulation(scenario, load_behaviour(), tmp_path)
    report = result["report"]
    assert result["ok"], report["errors"]
    (fault,) = report["faults"]
    assert fault["kind"] == "service_down" and fault["after_rep"] == 1
    assert fault["detected_s"] is not None and fault["detected_s"] < 1.0  # the token vanished within 1 s
    assert fault["recovered_s"] is not None
    assert result["world"]["service"].started == 2  # a second coach serve on the same --data-dir
    assert sum(s in PAUSE for s in report["said"]) == 1
    states = report["states"]
    assert states.count("paused") == 1 and states[-2:] == ["session_farewell", "idle"]
    assert [r["index"] for r in report["reps"]] == [1, 2]  # rep 1 kept, rep 2 counted by the new service
    assert report["said"].count("1.") == 1


def test_a_naoqi_drop_reconnects_and_nothing_is_said_twice(tmp_path: Path):
    scenario = parse_scenario({**FAST, "time_scale": 5, "timeout_s": 20, "coaching": {"reps": 3},
                               "reps": ["correct"] * 3,
                               "faults": [{"kind": "naoqi_drop", "after_rep": 1, "seconds": 1.0}]}, "drop.yaml")
    result = run_simulation(scenario, load_behaviour(), tmp_path)
    report = result["report"]
    assert result["ok"], report["errors"]
    first, second = result["world"]["peppers"].instances
    assert first.port == second.port
    said_first = [c.args[0] for c in first.calls_to("ALTextToSpeech", "say")]
    said_second = [c.args[0] for c in second.calls_to("ALTextToSpeech", "say")]
    assert said_first and said_second  # the session spoke before and after the drop
    assert said_first + said_second == report["said"]
    assert len(set(report["said"])) == len(report["said"])  # nothing said twice
    assert [r["index"] for r in report["reps"]] == [1, 2, 3]
    assert second.calls_to("ALAutonomousLife", "setAutonomousAbilityEnabled")  # still posture re-applied


def test_a_person_who_leaves_is_asked_back_then_bid_farewell_and_saved(tmp_path: Path):
    scenario = parse_scenario({**FAST, "time_scale": 5, "timeout_s": 20, "coaching": {"reps": 5},
                               "reps": ["correct"] * 5,
                               "faults": [{"kind": "person_leaves", "after_rep": 2, "seconds": 600}]}, "gone.yaml")
    behaviour = with_timeout(load_behaviour(), "session_waiting", 1.5)
    result = run_simulation(scenario, behaviour, tmp_path)
    report = json.loads((tmp_path / "report.json").read_text())
    assert result["ok"], report["errors"]
    assert report["states"][-3:] == ["session_waiting", "session_farewell", "idle"]
    where = behaviour.phrases["where"].texts["en"]
    assert sum(s in where for s in report["said"]) == 1  # asked to come back, once
    assert report["said"][-1].startswith("Well done, kim! You did 2 squats.")
    _, _, history = load_profile(tmp_path / "profiles" / "kim.npz")
    assert {"event": "session", "exercise": "squat", "reps": 2} in history  # flushed when the service stopped


class Coach:
    """``coach -v ...`` as a subprocess, its log read as it comes (to signal it at the right moment)."""

    def __init__(self, *args: str) -> None:
        self.process = subprocess.Popen([sys.executable, "-m", "controller.cli", "-v", *args], cwd=REPO,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.log: list[str] = []
        self._reader = threading.Thread(target=lambda: self.log.extend(self.process.stderr), daemon=True)
        self._reader.start()

    def wait_for(self, text: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not any(text in line for line in self.log):
            assert self.process.poll() is None, "".join(self.log)
            assert time.monotonic() < deadline, f"no {text!r} in:\n" + "".join(self.log[-20:])
            time.sleep(0.02)

    def finish(self, sig: signal.Signals, timeout: float = 30.0) -> tuple[int, str, str]:
        self.process.send_signal(sig)
        out, _ = self.process.communicate(timeout=timeout)
        self._reader.join(5)
        return self.process.returncode, out, "".join(self.log)

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.communicate()


@pytest.fixture
def coach_process():
    started: list[Coach] = []

    def start(*args: str) -> Coach:
        started.append(Coach(*args))
        return started[-1]
    yield start
    for c in started:
        c.close()


def test_sigint_ends_coach_simulate_with_farewell_restore_and_report(tmp_path: Path, coach_process):
    script = tmp_path / "long.yaml"
    script.write_text("user: kim\navatar: '07'\nnew_user: false\ntime_scale: 3\ntimeout_s: 60\n"
                      "coaching: {reps: 20}\nreps: [" + ", ".join(["correct"] * 20) + "]\n")
    coach = coach_process("simulate", str(script), "--out", str(tmp_path / "out"))
    coach.wait_for("state session_exercise_feedback")  # a rep counted: mid-session
    status, out, log = coach.finish(signal.SIGINT)
    assert status == 130, log
    assert "Traceback" not in log and "stopped by SIGINT" in out
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["stopped_by"] == "SIGINT" and not report["errors"]
    assert report["states"][-2:] == ["session_farewell", "idle"] and report["reps"]
    restored(report["simulated_pepper"])
    _, _, history = load_profile(tmp_path / "out" / "profiles" / "kim.npz")
    assert any(h.get("event") == "session" for h in history)  # the profile was flushed


@pytest.fixture(scope="module")
def replay(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A model, a known user's profile and an OpenPose folder: standing, then two reps."""
    root = tmp_path_factory.mktemp("replay")
    model = simulated_expert_model("01")
    model_path = save_model(model, root / "model.npz")
    model.learn_user("kim", generate("07", "correct"), force=True)
    save_profile(root / "profiles" / "kim.npz", "kim", profile_subnodes(model, "kim"), [])
    reps = [generate("07", "correct", n_frames=60, seed=s) for s in range(2)]
    stand = np.repeat(reps[0][:1], 45, axis=0)  # positioned (two steady verdicts) and started well before rep 1
    rest = np.repeat(reps[0][:1], 15, axis=0)
    write_sequence(root / "poses", np.concatenate([stand] + [x for r in reps for x in (r, rest)]))
    return {"root": root, "model": model_path, "poses": root / "poses"}


def _fresh_out(replay: dict[str, Path], out: Path) -> Path:
    (out / "profiles").mkdir(parents=True)
    (out / "profiles" / "kim.npz").write_bytes((replay["root"] / "profiles" / "kim.npz").read_bytes())
    return out


def test_coach_run_replays_an_openpose_folder_on_a_naoqi_robot(tmp_path: Path, replay):
    out = _fresh_out(replay, tmp_path / "out")
    with SimulatedPepper() as pepper:
        status = main(["run", "--robot", pepper.url, "--pose-source", str(replay["poses"]), "--user", "kim",
                       "--model", str(replay["model"]), "--out", str(out)])
        calls = [f"{c.service}.{c.method}" for c in pepper.calls]
        said = [c.args[0] for c in pepper.calls_to("ALTextToSpeech", "say")]
        state = {"awareness_enabled": pepper.awareness_enabled, "life_state": pepper.life_state,
                 "abilities": dict(pepper.abilities), "calls": calls}
    report = json.loads((out / "report.json").read_text())
    assert status == 0, report["errors"]
    assert report["pose_source"] == "folder" and report["user"] == "kim"
    assert [r["index"] for r in report["reps"]] == [1, 2]
    assert report["states"][-2:] == ["session_farewell", "idle"]
    assert said == report["said"] and said[0].startswith("Hello kim")
    assert said[-1].startswith("Well done, kim! You did 2 squats.")
    restored(state)
    assert calls.count("ALMotion.angleInterpolation") == len(report["gestures"])


def test_sigterm_ends_coach_run_cleanly_and_gives_the_robot_back(tmp_path: Path, replay, coach_process):
    out = _fresh_out(replay, tmp_path / "out")
    with SimulatedPepper() as pepper:
        coach = coach_process("run", "--robot", pepper.url, "--pose-source", str(replay["poses"]), "--user", "kim",
                              "--model", str(replay["model"]), "--out", str(out))
        coach.wait_for("state session_exercise_rep")
        status, out_text, log = coach.finish(signal.SIGTERM)
        state = {"awareness_enabled": pepper.awareness_enabled, "life_state": pepper.life_state,
                 "abilities": dict(pepper.abilities), "calls": [f"{c.service}.{c.method}" for c in pepper.calls]}
        farewell = pepper.calls_to("ALTextToSpeech", "say")[-1].args[0]
    assert status == 0, log
    assert "Traceback" not in log and "stopped by SIGTERM" in out_text
    report = json.loads((out / "report.json").read_text())
    assert report["stopped_by"] == "SIGTERM" and report["states"][-2:] == ["session_farewell", "idle"]
    assert farewell == report["said"][-1] and "kim" in farewell
    restored(state)
    _, _, history = load_profile(out / "profiles" / "kim.npz")
    assert any(h.get("event") == "session" for h in history)  # the profile was flushed
