"""``coach feedback`` end to end on OpenPose folders: flags, JSON schema, baselines, bad input."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from adapters.openpose import write_sequence
from controller.cli import main
from gwr.body25 import GROUPS, JOINTS, N_JOINTS
from sim.avatars import make_avatar
from sim.dataset import generate

ARMS = {"RElbow", "RWrist", "LElbow", "LWrist"}
FEET = set(GROUPS["feet"])
EXPERT = "01"
# Another build than the expert's (a shorter or taller body alone is scaled to the trajectory).
OTHER_BODY = make_avatar("other", 1.62, 25.0, leg_ratio=1.12, arm_ratio=0.85, shoulder_ratio=1.15, hip_ratio=1.2)


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """OpenPose --write_json folders of the sequences the tests score."""
    root = tmp_path_factory.mktemp("openpose")
    sequences = {
        "reference": generate(EXPERT, "correct"),
        "arms": generate(EXPERT, "arms", jitter_px=0.5, seed=2),
        "other_baseline": generate(OTHER_BODY, "correct", jitter_px=0.5, seed=1),
        "other_correct": generate(OTHER_BODY, "correct", jitter_px=0.5, seed=2),
    }
    missing = generate(EXPERT, "correct")
    missing[10:20, JOINTS.index("LWrist")] = 0.0  # not detected in frames 10..19
    sequences["missing"] = missing
    out = {}
    for name, keypoints in sequences.items():
        write_sequence(root / name, keypoints)
        out[name] = root / name
    return out


def feedback(tmp_path: Path, *args: str | Path) -> dict:
    out = tmp_path / "result.json"
    assert main(["feedback", *map(str, args), "--out", str(out)]) == 0
    return json.loads(out.read_text())


def test_arms_not_raised_flags_elbows_and_wrists_and_never_the_feet(folders, tmp_path: Path) -> None:
    result = feedback(tmp_path, "--reference", folders["reference"], "--attempt", folders["arms"])
    flagged = set(result["flagged"])
    assert ARMS <= flagged
    assert not flagged & FEET
    assert flagged <= set(GROUPS["arms"]) | {"RShoulder", "LShoulder"}
    assert {n for n, j in result["joints"].items() if j["flagged"]} == flagged


def test_the_json_has_the_issues_schema(folders, tmp_path: Path) -> None:
    result = feedback(tmp_path, "--reference", folders["reference"], "--attempt", folders["missing"],
                      "--width", "480", "--height", "320")
    assert set(result) == {"frames", "joints", "flagged", "reps", "continual_learning", "scale", "mirrored", "reference"}
    assert result["mirrored"] is False
    assert result["reference"]["learnt"] == "as recorded" and result["reference"]["reps"] in (0, 1)
    assert [f["index"] for f in result["frames"]] == list(range(100))
    for frame in result["frames"]:
        assert set(frame) == {"index", "phase", "in_rep", "joint_error_px", "joint_red"}
        assert 0.0 <= frame["phase"] <= 99.0 and isinstance(frame["in_rep"], bool)
        assert len(frame["joint_error_px"]) == len(frame["joint_red"]) == N_JOINTS
        assert all(e is None or (isinstance(e, float | int) and math.isfinite(e) and e >= 0)
                   for e in frame["joint_error_px"])
        assert all(isinstance(r, bool) for r in frame["joint_red"])
    wrist = JOINTS.index("LWrist")
    assert [f["joint_error_px"][wrist] is None for f in result["frames"]] == [10 <= i < 20 for i in range(100)]
    assert list(result["joints"]) == list(JOINTS)
    for summary in result["joints"].values():
        assert set(summary) == {"mean_error_px", "red_fraction", "flagged"}
        assert summary["mean_error_px"] is None or summary["mean_error_px"] >= 0
        assert 0.0 <= summary["red_fraction"] <= 1.0 and isinstance(summary["flagged"], bool)
    assert isinstance(result["flagged"], list) and all(n in JOINTS for n in result["flagged"])
    [rep] = result["reps"]
    assert set(rep) == {"index", "start_frame", "end_frame", "tempo", "too_fast", "flagged", "dominant_issue", "depth"}
    assert rep["index"] == 1 and 0 < rep["start_frame"] < rep["end_frame"] < 100 and rep["depth"] == 1.0
    assert rep["tempo"] == pytest.approx(1.0, abs=0.05) and rep["too_fast"] is False
    assert rep["flagged"] == result["flagged"]
    cl = result["continual_learning"]
    assert set(cl) == {"triggered", "first_frame_d_pose_px"}
    assert cl["triggered"] is False and isinstance(cl["first_frame_d_pose_px"], float)
    # the per-joint summary is the per-frame data of the rep's frames summarised
    inside = np.array([f["in_rep"] for f in result["frames"]])
    assert inside.tolist() == [rep["start_frame"] <= i <= rep["end_frame"] for i in range(100)]
    errors = np.array([[np.nan if e is None else e for e in f["joint_error_px"]] for f in result["frames"]])
    red = np.array([f["joint_red"] for f in result["frames"]])
    assert result["joints"]["LWrist"]["mean_error_px"] == pytest.approx(np.nanmean(errors[inside, wrist]), abs=1e-3)
    assert result["joints"]["RKnee"]["red_fraction"] == pytest.approx(
        red[inside, JOINTS.index("RKnee")].mean(), abs=1e-4)


def test_a_differently_proportioned_user_with_a_baseline_is_not_flagged(folders, tmp_path: Path) -> None:
    without = feedback(tmp_path, "--reference", folders["reference"], "--attempt", folders["other_correct"])
    assert without["flagged"] != []
    assert without["continual_learning"]["triggered"] is False
    adapted = feedback(tmp_path, "--reference", folders["reference"], "--attempt", folders["other_correct"],
                       "--baseline", folders["other_baseline"])
    cl = adapted["continual_learning"]
    assert cl["subnodes_created"] is True and cl["triggered"] is True and "any_joint" in cl["rule"]
    assert cl["first_frame_d_pose_px"] > 1.0
    assert adapted["flagged"] == []


def test_without_out_a_table_is_printed(folders, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["feedback", "--reference", str(folders["reference"]), "--attempt", str(folders["arms"])]) == 0
    out = capsys.readouterr().out
    lines = {line.split()[0]: line for line in out.splitlines() if line.split()}
    assert "RED" in lines["RWrist"] and "RED" not in lines["LAnkle"]
    assert "flagged:" in out and "continual learning" in out


def test_a_malformed_json_file_in_the_attempt_exits_2_with_one_line_naming_it(
        folders, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    attempt = tmp_path / "attempt"
    write_sequence(attempt, generate(EXPERT, "arms", n_frames=20))
    bad = sorted(attempt.iterdir())[7]
    bad.write_text('{"version": 1.3, "people": [{"pose_keypoints_2d": [1, 2,')
    out = tmp_path / "result.json"
    status = main(["feedback", "--reference", str(folders["reference"]), "--attempt", str(attempt),
                   "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2
    assert len(err.strip().splitlines()) == 1
    assert bad.name in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("args, what", [
    (["--attempt", "{missing}"], "missing"),
    (["--width", "0"], "width"),
    (["--flag-fraction", "1.5"], "flag-fraction"),
], ids=["missing-folder", "bad-width", "bad-flag-fraction"])
def test_bad_arguments_exit_2_with_one_line(folders, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             args: list[str], what: str) -> None:
    args = [a.format(missing=tmp_path / "missing") for a in args]
    base = {"--reference": str(folders["reference"]), "--attempt": str(folders["arms"])}
    for flag, value in zip(args[::2], args[1::2]):
        base[flag] = value
    argv = ["feedback"] + [x for kv in base.items() for x in kv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and what in err and "Traceback" not in err


@pytest.mark.parametrize("flag, value", [("--fps", "0"), ("--fps", "-5"), ("--reference-fps", "nan"),
                                         ("--baseline-fps", "0")])
def test_a_frame_rate_that_is_not_positive_exits_2_with_one_line(folders, capsys: pytest.CaptureFixture[str],
                                                                flag: str, value: str) -> None:
    argv = ["feedback", "--reference", str(folders["reference"]), "--attempt", str(folders["arms"]), flag, value]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and flag in err and "Traceback" not in err


def test_an_attempt_with_nobody_in_it_exits_2_naming_it(folders, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty"
    write_sequence(empty, np.zeros((30, 25, 3)))
    assert main(["feedback", "--reference", str(folders["reference"]), "--attempt", str(empty)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "a person was found in 0 of 30 frames" in err


def test_an_attempt_without_a_complete_rep_scores_nothing_and_says_why(folders, tmp_path: Path) -> None:
    half = tmp_path / "half"
    write_sequence(half, generate(EXPERT, "arms")[:45])  # down to the bottom, then the recording stops
    result = feedback(tmp_path, "--reference", folders["reference"], "--attempt", half)
    assert result["reps"] == [] and result["flagged"] == [] and "no complete rep" in result["reps_note"]


def test_a_baseline_without_a_complete_rep_exits_2(folders, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    half = tmp_path / "half"
    write_sequence(half, generate(OTHER_BODY, "correct")[:45])
    argv = ["feedback", "--reference", str(folders["reference"]), "--attempt", str(folders["other_correct"]),
            "--baseline", str(half)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--baseline" in err and "no complete rep" in err


def test_several_reps_at_another_frame_rate_are_scored_rep_by_rep(folders, tmp_path: Path) -> None:
    from sim.lifelike import Variant, perform
    perf = perform(EXPERT, "correct", Variant("3 at 10 fps", lead_in_s=1.0, rest_s=1.0, tail_s=1.0, reps=3,
                                              fps=10.0, tempo=(1.0, 1.7, 1.0)))
    attempt = tmp_path / "attempt"
    write_sequence(attempt, perf.keypoints)
    result = feedback(tmp_path, "--reference", folders["reference"], "--attempt", attempt, "--fps", "10")
    assert [r["too_fast"] for r in result["reps"]] == [False, True, False]
    assert [r["tempo"] for r in result["reps"]] == pytest.approx([1.0, 1.7, 1.0], rel=0.06)
    assert result["flagged"] == []
    out = main(["feedback", "--reference", str(folders["reference"]), "--attempt", str(attempt), "--fps", "10"])
    assert out == 0


@pytest.mark.parametrize("subject", ["s01", "s02", "s10"])
def test_a_whole_set_as_the_reference_is_learnt_as_one_rep_and_each_rep_found_against_it(subject: str) -> None:
    """A real person's whole recording of three reps as ``--reference`` (what a coach hands over):
    before, its three reps were one trajectory, and any one rep of the attempt was no rep at all."""
    from tests.real_data import load
    from tests.real_targets import LEAD_IN, MAX_FLAGGED
    from tests.real_targets import feedback as coach_feedback
    clip = load(f"uiprmd_deep_squat_{subject}")
    for rep in clip.reps:
        result = coach_feedback(clip.keypoints, clip.rep_keypoints(rep.index, lead_in=LEAD_IN))
        assert result["reference"]["reps"] == 3 and result["reference"]["learnt"] == "consensus"
        (scored,) = result["reps"]
        assert len(scored["flagged"]) <= MAX_FLAGGED and 0.85 <= scored["tempo"] <= 1.25, scored
