"""``coach record --from VIDEO``: rendered demonstrations written as real video files, through MediaPipe.

The person is :mod:`sim.render`'s shaded body performing a :func:`sim.lifelike.perform` demonstration,
written with OpenCV's ``VideoWriter`` (``sim.video``) into a temp folder and read back by the command
as any phone video would be.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from controller.cli import main
from sim.camera import PinholeCamera
from sim.lifelike import Variant
from sim.render import background
from sim.video import demonstration_video, write_video

pytest.importorskip("mediapipe")

THREE_AND_WALK = Variant("three", lead_in_s=1.0, rest_s=1.0, tail_s=0.8, reps=3, tempo=(1.0, 0.9, 1.1))


def test_three_squats_and_walking_off_are_three_reps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    video = demonstration_video(tmp_path / "home.mp4", THREE_AND_WALK, avatar="06", seed=5)
    assert video.walk_frames > 2 * video.fps  # the person walks for more than 2 s, out of the frame
    status = main(["record", "--exercise", "squat", "--from", str(video.path), "--model", str(tmp_path / "m.npz"),
                   "--json"])
    out = capsys.readouterr()
    assert status == 0, out.err
    result = json.loads(out.out)
    assert result["reps_found"] == 3 and result["frames"] == video.n_frames and result["fps"] == video.fps
    for rep, (first, last) in zip(result["reps"], video.performance.reps):
        assert first - 3 <= rep["start_frame"] <= first + 12 and last - 12 <= rep["end_frame"] <= last + 3
    assert all(rep["end_frame"] < video.n_frames - video.walk_frames for rep in result["reps"])
    assert result["warnings"] == []
    capture = cv2.VideoCapture(str(video.path))  # the file is a real video another program can read
    assert capture.isOpened() and int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == video.n_frames
    capture.release()


def test_a_video_of_an_empty_room_is_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    room = write_video(tmp_path / "room.mp4", [background(PinholeCamera())] * 45, 30.0)
    status = main(["record", "--exercise", "squat", "--from", str(room), "--model", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1
    assert err[0] == f"coach record: error: {room}: no frame with a person in it"
    assert not (tmp_path / "m.npz").exists()


def test_a_file_that_is_no_video_is_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bogus = tmp_path / "clip.mp4"
    bogus.write_bytes(b"\x00\x01 not a video")
    status = main(["record", "--exercise", "squat", "--from", str(bogus), "--model", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and str(bogus) in err[0] and "video" in err[0]
