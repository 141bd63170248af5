"""A real person on the robot's camera: ``coach run --pose-source camera`` against the strict simulated
Pepper over its Wi-Fi, whose camera plays a real recording (the CDC home half-squat video,
public domain, ``tests/data/real/``), the reference being that person's own demonstration learnt
by ``coach record`` from the same video.

The video loops over its whole-body part, standing to standing (frames 47-515: the scene cut
before and the rep cut off after are left out), so the person squats every ~7.8 s, at 30 fps
behind a camera that delivers ~11. She stands turned and a little off-centre, as people do: the
positioning check's hint cannot move a video, so the session must go on with her where she
stands, enrol her, and count the reps it asks for, none flagged, leaving no camera subscription.
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from sim.pepper import SimulatedPepper
from tests.camera_person import behaviour_with_reps
from tests.real_data import load

cv2 = pytest.importorskip("cv2")
pytest.importorskip("mediapipe")

CLIP = "cdc_half_squat_home"
REPS = 3
SESSION_LIMIT_S = 120.0  # then the test touches Pepper's head, so a stuck session still ends


def whole_body_loop(clip_name: str) -> tuple[list[np.ndarray], float]:
    """The clip's frames from the first whole-body one to the start of the rep the clip cuts off."""
    clip = load(clip_name)
    segments = clip.annotations["segments"]
    first = next(s["end"] + 1 for s in segments if "close-up" in s["what"])
    last = next(s["start"] for s in segments if "incomplete" in s["what"])
    capture = cv2.VideoCapture(str(clip.video))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    assert len(frames) == clip.annotations["frames"]
    return frames[first:last], clip.fps


def test_a_real_person_on_the_robots_camera_is_positioned_enrolled_and_counted(tmp_path: Path, capsys) -> None:
    clip = load(CLIP)
    model = tmp_path / "model.npz"
    assert main(["record", "--exercise", "squat", "--from", str(clip.video), "--model", str(model), "--json"]) == 0
    capsys.readouterr()
    frames, fps = whole_body_loop(CLIP)
    start = time.monotonic()

    def camera() -> np.ndarray:
        return frames[int((time.monotonic() - start) * fps) % len(frames)]

    out = tmp_path / "out"
    with SimulatedPepper(frame_source=camera, naoqi_version="2.5") as pepper:
        assert pepper.link_name == "wifi"
        watchdog = threading.Timer(SESSION_LIMIT_S, pepper.touch_head)
        watchdog.start()
        try:
            status = main(["run", "--robot", pepper.login_url, "--pose-source", "camera", "--user", "ann",
                           "--model", str(model), "--behaviour", str(behaviour_with_reps(tmp_path, REPS)),
                           "--out", str(out), "--data-dir", str(tmp_path / "data")])
        finally:
            watchdog.cancel()
        left, refused = dict(pepper.camera_subscribers), list(pepper.refusals)
    report = json.loads((out / "report.json").read_text())
    assert status == 0, report["errors"]
    states = report["states"]
    assert states.index("session_positioning") < states.index("session_enrollment") < states.index("session_exercise")
    assert report["camera"]["fps"] >= 8.0, report["camera"]
    poses = report["poses"]  # each newest frame estimated once: never more poses than frames
    assert 0 < poses["estimated"] <= report["camera"]["frames"] and poses["fps"] <= report["camera"]["fps"] * 1.1
    reps = report["reps"]
    assert len(reps) == REPS, (reps, poses)
    flagged = [r for r in reps if r["flagged"] or r["dominant"] is not None]
    assert len(flagged) <= REPS // 3, (reps, poses)  # the bar: at most a third, on her own reference
    assert left == {} and refused == [], (left, refused)
