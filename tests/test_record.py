"""``coach record --from DIR``: a demonstration (OpenPose folders of lifelike performances) learnt as an exercise.

The command runs in this process (``controller.cli.main``) on real OpenPose JSON written to temp
folders; the model is a real ``.npz`` read back with ``gwr.store``. Bad input must leave an
existing model byte for byte as it was (and create none).
"""
from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from adapters.openpose import write_sequence
from controller.cli import main
from gwr.demonstration import DemonstrationParams
from gwr.store import load_model, save_model
from sim.lifelike import Variant, perform

THREE = Variant("three", lead_in_s=1.0, rest_s=1.0, tail_s=1.0, reps=3, tempo=(1.0, 0.85, 1.15), wobble_px=1.0)
TWO = Variant("two", lead_in_s=1.0, rest_s=1.0, tail_s=1.0, reps=2, wobble_px=1.0)
ONE = Variant("one", rest_s=1.0, tail_s=1.0, reps=1, wobble_px=1.0)


def _folder(root: Path, name: str, keypoints: np.ndarray) -> Path:
    write_sequence(root / name, keypoints)
    return root / name


def _coach(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    status = main([str(a) for a in args])
    out = capsys.readouterr()
    return status, out.out, out.err


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def squats(tmp_path_factory: pytest.TempPathFactory):
    """A 3-rep demonstration of avatar 01 as an OpenPose folder, and its ground truth."""
    root = tmp_path_factory.mktemp("squats")
    perf = perform("01", "correct", THREE, seed=1)
    return _folder(root, "squats", perf.keypoints), perf


def test_record_learns_the_demonstration_into_a_new_model_and_says_so_in_json(tmp_path, capsys, squats):
    folder, perf = squats
    model_path = tmp_path / "coach.npz"
    status, out, err = _coach(capsys, "record", "--exercise", "squat", "--from", folder, "--model", model_path, "--json")
    assert status == 0, err
    result = json.loads(out)
    assert {"exercise", "reps_found", "rep_used", "consistency_px", "model"} <= set(result)
    assert result["exercise"] == "squat" and result["model"] == str(model_path) and result["created"] is True
    assert result["reps_found"] == 3
    used = result["rep_used"]
    first, last = perf.reps[used["index"] - 1]
    assert first - 2 <= used["start_frame"] <= first + 10 and last - 10 <= used["end_frame"] <= last + 2
    assert 0 < result["consistency_px"] < DemonstrationParams().warn_px and result["warnings"] == []
    model = load_model(model_path)
    assert model.exercises_ == ["squat"] and model.exercise_fps("squat") == 30.0
    steps = len(model.trajectories_["squat"])
    assert used["end_frame"] - used["start_frame"] < steps <= used["end_frame"] - used["start_frame"] + 1 + 20
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically, nothing left behind


def test_the_table_says_the_same_in_words(tmp_path, capsys, squats):
    folder, _ = squats
    status, out, _ = _coach(capsys, "record", "--exercise", "squat", "--from", folder, "--model", tmp_path / "a.npz",
                            "--json")
    result = json.loads(out)
    status, table, err = _coach(capsys, "record", "--exercise", "squat", "--from", folder, "--model",
                                tmp_path / "b.npz")
    assert status == 0, err
    used = result["rep_used"]
    assert f"reps found: {result['reps_found']} (from the standing pose" in table
    assert result["keep"] == "consensus"  # the default, by measurement (bench/bench_record.py)
    assert (f"learnt: the consensus of the reps at the steps of rep {used['index']} "
            f"(frames {used['start_frame']}-{used['end_frame']}") in table
    assert f"every joint within {result['consistency_px']:.1f} px of the learnt rep" in table
    assert "WARNING" not in table


def test_reps_that_differ_a_little_are_learnt_with_a_warning_to_record_again(tmp_path, capsys):
    # the same body with its knees bent a little less in the last rep: the legs differ, not the exercise
    two = perform("01", "correct", TWO, seed=1).keypoints
    third = perform("01", "correct", ONE, seed=2).keypoints.copy()
    hips = [8, 9, 12]  # MidHip, RHip, LHip 12 px higher at the bottom: a shallower squat
    depth = np.clip((third[:, 8, 1] - third[0, 8, 1]) / max(np.ptp(third[:, 8, 1]), 1.0), 0.0, 1.0)
    third[:, hips, 1] -= 12.0 * depth[:, None]
    folder = _folder(tmp_path, "demo", np.concatenate([two, third]))
    status, out, err = _coach(capsys, "record", "--exercise", "squat", "--from", folder, "--model",
                              tmp_path / "m.npz", "--json")
    assert status == 0, err
    result = json.loads(out)
    p = DemonstrationParams()
    assert result["reps_found"] == 3 and p.warn_px < result["consistency_px"] <= p.max_px
    assert any("the reps disagree" in w and "Hip" in w for w in result["warnings"])
    status, table, _ = _coach(capsys, "record", "--exercise", "squat", "--from", folder, "--model", tmp_path / "n.npz")
    assert "WARNING: the reps disagree" in table and "record" in table.split("WARNING")[1]


def _enrolled_model(path: Path, squats) -> Path:
    """A model of ``squat`` (recorded) with one user enrolled from a baseline of another body."""
    folder, _ = squats
    assert main(["record", "--exercise", "squat", "--from", str(folder), "--model", str(path)]) == 0
    model = load_model(path)
    baseline = perform("05", "correct", TWO, seed=7)
    model.learn_user("ana", baseline.keypoints, "squat", fps=baseline.fps, force=True)
    save_model(model, path)
    return path


def test_a_second_exercise_leaves_the_first_exercises_verdicts_and_users_as_they_were(tmp_path, capsys, squats):
    model_path = _enrolled_model(tmp_path / "coach.npz", squats)
    capsys.readouterr()
    attempt = _folder(tmp_path, "attempt", perform("05", "legs", TWO, seed=9).keypoints)

    def verdicts(tag: str) -> list[dict]:
        outs = []
        for who in ([], ["--user", "ana"]):
            out = tmp_path / f"{tag}{len(who)}.json"
            assert main(["feedback", "--model", str(model_path), "--exercise", "squat", "--attempt", str(attempt),
                         *who, "--out", str(out)]) == 0
            outs.append(json.loads(out.read_text()))
        return outs

    before = verdicts("before")
    assert before[0]["flagged"]  # the legs error is seen: the comparison below can fail
    old = load_model(model_path)
    nod = _folder(tmp_path, "nod", perform("04", "head", THREE, seed=3).keypoints)
    status, out, err = _coach(capsys, "record", "--exercise", "nod", "--from", nod, "--model", model_path, "--json")
    assert status == 0, err
    assert json.loads(out)["created"] is False
    new = load_model(model_path)
    assert new.exercises_ == ["squat", "nod"]
    assert np.array_equal(new.reference_poses("squat"), old.reference_poses("squat"))
    assert np.array_equal(new.user_poses("ana", "squat"), old.user_poses("ana", "squat"))
    assert np.array_equal(new.trajectories_["squat"], old.trajectories_["squat"])
    assert verdicts("after") == before
    status, out, err = _coach(capsys, "model", "info", model_path, "--json")
    info = json.loads(out)
    assert status == 0 and [e["name"] for e in info["exercises"]] == ["squat", "nod"]
    squat, nod_info = info["exercises"]
    assert [u["user"] for u in squat["users"]] == ["ana"] and nod_info["users"] == []
    assert nod_info["steps"] == len(new.trajectories_["nod"]) and nod_info["fps"] == 30.0
    # and the new exercise is learnt well enough to recognise its own rep as correct
    own = perform("04", "head", TWO, seed=11)
    assert new.score(own.keypoints, "nod", fps=own.fps).flagged == []


def test_replace_records_an_exercise_again_aligned_to_its_trajectory(tmp_path, capsys, squats):
    model_path = _enrolled_model(tmp_path / "coach.npz", squats)
    nod = _folder(tmp_path, "nod", perform("04", "head", THREE, seed=3).keypoints)
    assert main(["record", "--exercise", "nod", "--from", str(nod), "--model", str(model_path)]) == 0
    old = load_model(model_path)
    capsys.readouterr()
    again = _folder(tmp_path, "again", perform("01", "correct", THREE, seed=21).keypoints)
    status, out, err = _coach(capsys, "record", "--exercise", "squat", "--from", again, "--model", model_path,
                              "--replace", "--json")
    assert status == 0, err
    result = json.loads(out)
    assert result["reps_by"] == "tracker" and result["reps_found"] == 3
    assert result["users_dropped"] == ["ana"] and any("ana must enrol" in w for w in result["warnings"])
    new = load_model(model_path)
    assert sorted(new.exercises_) == ["nod", "squat"] and "ana" not in new.subnodes_["squat"]
    assert np.array_equal(new.reference_poses("nod"), old.reference_poses("nod"))


def _bad(capsys, *args: object) -> str:
    status, out, err = _coach(capsys, "record", *args)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("coach record: error: "), err
    assert "Traceback" not in err and out == ""
    return lines[0]


@pytest.fixture
def existing(tmp_path, capsys, squats) -> Path:
    path = tmp_path / "coach.npz"
    assert main(["record", "--exercise", "squat", "--from", str(squats[0]), "--model", str(path)]) == 0
    capsys.readouterr()
    return path


@pytest.mark.parametrize("name", ["my squat", "1squat", "squat/2", "", "x" * 65, "squat-2", "é"])
def test_an_exercise_name_that_is_not_a_plain_identifier_is_refused(tmp_path, capsys, squats, existing, name):
    digest = _digest(existing)
    line = _bad(capsys, "--exercise", name, "--from", squats[0], "--model", existing)
    assert "--exercise" in line and "plain identifier" in line
    assert _digest(existing) == digest


def _demonstration(root: Path, case: str) -> tuple[Path, str]:
    """A recording that must be refused, and what the message must say."""
    if case == "nobody":
        return _folder(root, "nobody", np.zeros((40, 25, 3))), "a person was found in 0 of 40 frames"
    if case == "missing":
        return root / "does_not_exist", "does_not_exist"
    two = perform("01", "correct", TWO, seed=1).keypoints
    if case == "still":
        return _folder(root, "still", np.concatenate([two[:25]] * 3)), "no complete rep"
    if case == "cut":  # ends at the bottom of the first rep
        return _folder(root, "cut", two[: int(np.argmax(two[: len(two) // 2, 8, 1]))]), "no complete rep"
    side = perform("01", "side", ONE, seed=2).keypoints
    return _folder(root, "disagree", np.concatenate([two, side])), "the reps disagree"


@pytest.mark.parametrize("case", ["nobody", "still", "cut", "disagree", "missing"])
def test_a_demonstration_that_cannot_be_learnt_leaves_the_model_as_it_was(tmp_path, capsys, existing, case):
    source, says = _demonstration(tmp_path, case)
    digest, listing = _digest(existing), sorted(p.name for p in existing.parent.iterdir())
    line = _bad(capsys, "--exercise", "other", "--from", source, "--model", existing)
    assert says in line and str(source) in line
    assert _digest(existing) == digest and sorted(p.name for p in existing.parent.iterdir()) == listing
    fresh = tmp_path / "fresh.npz"
    _bad(capsys, "--exercise", "other", "--from", source, "--model", fresh)
    assert not fresh.exists()


def test_fewer_reps_than_announced_is_refused(tmp_path, capsys, squats):
    line = _bad(capsys, "--exercise", "squat", "--from", squats[0], "--model", tmp_path / "m.npz", "--reps", "4")
    assert "3 complete rep(s) found, 4 expected" in line
    assert not (tmp_path / "m.npz").exists()


def test_an_exercise_the_model_has_is_only_recorded_again_with_replace(capsys, squats, existing):
    digest = _digest(existing)
    line = _bad(capsys, "--exercise", "squat", "--from", squats[0], "--model", existing)
    assert "already has exercise 'squat'" in line and "--replace" in line
    assert _digest(existing) == digest


def _newer(path: Path) -> None:
    """Rewrite ``path``'s metadata as if a newer program had written it."""
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    meta = np.load(path, allow_pickle=False)["__meta__"].tobytes().decode()
    data = json.loads(meta)
    data["version"] = 99
    blob = json.dumps(data).encode()
    buf = io.BytesIO()
    np.save(buf, np.frombuffer(blob, dtype=np.uint8))
    members["__meta__.npy"] = buf.getvalue()
    with zipfile.ZipFile(path, "w") as z:
        for name, content in members.items():
            z.writestr(name, content)


@pytest.mark.parametrize("damage", ["corrupt", "truncated", "newer"])
def test_a_corrupt_or_newer_model_is_refused_and_left_untouched(tmp_path, capsys, squats, existing, damage):
    if damage == "corrupt":
        existing.write_bytes(b"not a model at all")
    elif damage == "truncated":
        existing.write_bytes(existing.read_bytes()[:500])
    else:
        _newer(existing)
    digest, listing = _digest(existing), sorted(p.name for p in existing.parent.iterdir())
    line = _bad(capsys, "--exercise", "other", "--from", squats[0], "--model", existing)
    assert str(existing) in line and ("newer" in line if damage == "newer" else "readable" in line)
    assert _digest(existing) == digest
    assert sorted(p.name for p in existing.parent.iterdir()) == listing  # not moved aside, no temp file


def test_keep_best_learns_the_medoid_rep_itself(tmp_path, capsys, squats):
    folder, _ = squats
    status, out, err = _coach(capsys, "record", "--exercise", "squat", "--from", folder, "--model", tmp_path / "m.npz",
                              "--keep", "best", "--json")
    assert status == 0, err
    result = json.loads(out)
    used = result["rep_used"]
    assert result["keep"] == "best"
    status, table, _ = _coach(capsys, "record", "--exercise", "squat", "--from", folder, "--model", tmp_path / "n.npz",
                              "--keep", "best")
    assert f"learnt: rep {used['index']} (frames {used['start_frame']}-{used['end_frame']}" in table
    assert "the rep closest to the others" in table
