"""``coach record --robot``: the demonstration recorded live on the simulated Pepper, end to end.

The simulated Pepper (real qi on loopback) serves a rendered person as its camera: avatar 01
standing in view and repeating a squat every 4.5 s (2.5 s of motion, 2 s of standing), whatever
Pepper says. The command reads the frames over qi, estimates the poses with MediaPipe, asks for
three reps and counts them aloud, compares them and learns the exercise into a real model file.
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from controller.cli import main
from gwr.store import load_model
from sim.lifelike import Variant, perform
from sim.pepper import SimulatedPepper
from sim.render import BodyRenderer

pytest.importorskip("mediapipe")

PERIOD_S = 4.5
SQUATTING = Variant("every_4.5s", lead_in_s=2.0, rest_s=PERIOD_S - 2.5, reps=40)
LIMIT_S = 120.0  # then the test touches Pepper's head, so a stuck recording still ends


def squatting_camera() -> tuple[object, list[float]]:
    """A camera showing the person at the present moment; and when it was first looked at."""
    perf = perform("01", "correct", SQUATTING, seed=1)
    renderer = BodyRenderer("01", perf.camera)
    lock, started = threading.Lock(), []

    def next_frame():
        with lock:  # the robot's frame requests arrive on qi's threads
            if not started:
                started.append(time.monotonic())
            t = time.monotonic() - started[0]
            return renderer.render(perf.joints[min(int(t * perf.fps), len(perf.joints) - 1)])
    return next_frame, started


def test_live_recording_counts_the_reps_aloud_and_learns_the_exercise(tmp_path: Path, capsys) -> None:
    camera, _ = squatting_camera()
    model = tmp_path / "coach.npz"
    with SimulatedPepper(frame_source=camera, link="gigabit") as pepper:
        watchdog = threading.Timer(LIMIT_S, pepper.touch_head)
        watchdog.start()
        try:
            status = main(["record", "--exercise", "squat", "--robot", pepper.url, "--model", str(model),
                           "--camera-resolution", "vga", "--json"])
        finally:
            watchdog.cancel()
        said = [c.args[0] for c in pepper.calls_to("ALTextToSpeech") if c.method in ("say", "say_in_language")]
        subscriptions = pepper.calls_to("ALVideoDevice", "subscribeCamera")
        left_subscribed = dict(pepper.camera_subscribers)
        tablet = [c.args[0] for c in pepper.calls_to("ALTabletService") if c.method in ("showWebview", "loadUrl")]
    out = capsys.readouterr()
    assert status == 0, out.err
    result = json.loads(out.out)
    live = result["live"]
    assert live["stopped_by"] is None, live  # ended by itself after the reps asked for
    assert result["reps_found"] >= 2 and live["reps_counted"] == live["reps_asked"] == 3, live
    assert len(said) >= 2 and said == live["said"]
    assert [s for s in said if s.rstrip(".").isdigit() or s.startswith("That's")][:3]  # counted aloud
    assert "recording_positioning" in live["states"] or "recording_still" in live["states"]
    # identical rendered reps: learnt; "inconsistent" only when the estimator, starved of frames beside a
    # CPU hog, places a wrist differently from rep to rep (gwr.demonstration: a joint vs a body part)
    assert live["states"][-1] == "idle" and ({"consistent", "inconsistent"} & set(live["states"])), live["states"]
    assert max(result["part_spread_px"].values()) <= result["consistency_max_px"]
    assert len(subscriptions) == 1 and left_subscribed == {}  # one camera feed, released at the end
    assert tablet and live["camera"]["frames"] > 0  # the live view was shown on the tablet
    assert load_model(model).exercises_ == ["squat"] and result["created"] is True
    # the learnt rep lasts about the person's 2.5 s of motion
    used = next(r for r in result["reps"] if r["index"] == result["rep_used"]["index"])
    assert 1.8 <= used["duration_s"] <= 3.2


def test_a_head_touch_ends_the_recording_with_what_was_recorded(tmp_path: Path, capsys) -> None:
    """Over the simulated Wi-Fi: the camera's resolution measured (auto), about 11 frames a second."""
    camera, _ = squatting_camera()
    model = tmp_path / "coach.npz"
    with SimulatedPepper(frame_source=camera, link="wifi") as pepper:
        def touch_after_two_counts() -> None:
            deadline = time.monotonic() + LIMIT_S
            while time.monotonic() < deadline:
                counts = [c for c in pepper.calls_to("ALTextToSpeech") if c.args and c.args[0] in ("2.", "That's 2.")]
                if counts:
                    break
                time.sleep(0.1)
            pepper.touch_head()
        toucher = threading.Thread(target=touch_after_two_counts, daemon=True)
        toucher.start()
        status = main(["record", "--exercise", "squat", "--robot", pepper.url, "--model", str(model), "--json",
                       "--reps", "5"])
        toucher.join(timeout=5)
        left_subscribed = dict(pepper.camera_subscribers)
    out = capsys.readouterr()
    assert status == 0, out.err
    live = json.loads(out.out)["live"]
    assert live["stopped_by"] is not None and live["stopped_by"].startswith("touch")
    assert live["reps_counted"] >= 2 and live["reps_asked"] == 5
    assert "check" in live["states"] and live["states"][-1] == "idle"
    assert left_subscribed == {} and 8.0 <= live["camera"]["fps"] <= 12.0, live["camera"]


def test_a_robot_that_cannot_be_reached_is_one_line_and_no_model(tmp_path: Path, capsys) -> None:
    with SimulatedPepper() as pepper:
        url = pepper.url
    model = tmp_path / "coach.npz"  # the simulator is gone: nothing listens on its port any more
    status = main(["record", "--exercise", "squat", "--robot", url, "--model", str(model)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and err[-1].startswith(f"coach record: error: --robot {url}: ")
    assert "Traceback" not in "\n".join(err) and not model.exists()


def test_a_language_the_recording_behaviour_lacks_is_refused_before_the_robot_is_called(tmp_path, capsys) -> None:
    with SimulatedPepper() as pepper:
        status = main(["record", "--exercise", "squat", "--robot", pepper.url, "--model", str(tmp_path / "m.npz"),
                       "--language", "fr"])
        calls = list(pepper.calls)
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "--language 'fr'" in err[0] and "en, de" in err[0]
    assert calls == []
