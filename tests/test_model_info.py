"""``coach model info``: exercises (steps, fps, duration), users per exercise, when each was learnt,
the format version; a format-1 file still reads; a corrupt or newer file is one line, exit 2."""
from __future__ import annotations

import io
import json
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from gwr.store import MODEL_VERSION, StoreError, load_model, save_model
from gwr.subnode import DEFAULT_FPS, SubnodeGWR
from sim.dataset import generate

REPO = Path(__file__).resolve().parents[1]


def coach(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "controller.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=120)


def members(path: Path) -> tuple[dict, dict]:
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    return json.loads(arrays.pop("__meta__").tobytes()), arrays


def write_members(path: Path, meta: dict, arrays: dict) -> None:
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    path.write_bytes(buf.getvalue())


def parse(stamp: str) -> datetime:
    return datetime.strptime(stamp, "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=timezone.utc)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Squat at 30 fps with u04, a half squat recorded at 15 fps with u03 and u05; the times around it."""
    before = datetime.now(timezone.utc).replace(microsecond=0)
    model = SubnodeGWR(random_state=0).fit(generate("01", "correct"))
    model.learn_user("u04", generate("04", "correct"), force=True)
    model.add_exercise(generate("01", "legs")[::2], "half_squat", fps=15.0)
    model.learn_user("u03", generate("03", "legs"), "half_squat", force=True)
    model.learn_user("u05", generate("05", "legs"), "half_squat", force=True)
    after = datetime.now(timezone.utc)
    path = save_model(model, tmp_path_factory.mktemp("m") / "model.npz")
    return {"model": model, "path": path, "before": before, "after": after}


def test_info_lists_both_exercises_with_steps_fps_duration_and_their_users(built: dict) -> None:
    done = coach("model", "info", str(built["path"]), "--json")
    assert done.returncode == 0, done.stderr
    info = json.loads(done.stdout)
    model = built["model"]
    assert info["format_version"] == MODEL_VERSION and info["class"] == "SubnodeGWR"
    assert [e["name"] for e in info["exercises"]] == ["squat", "half_squat"]
    squat, half = info["exercises"]
    for entry, fps in ((squat, 30.0), (half, 15.0)):
        steps = len(model.trajectories_[entry["name"]])
        assert entry["steps"] == steps and entry["fps"] == fps and entry["fps_stored"] is True
        assert entry["duration_s"] == pytest.approx(steps / fps, abs=1e-3)
    assert [u["user"] for u in squat["users"]] == ["u04"]
    assert [u["user"] for u in half["users"]] == ["u03", "u05"]
    assert info["users"] == ["u03", "u04", "u05"]
    for when in [squat["learnt_at"], half["learnt_at"]] + [u["learnt_at"] for e in info["exercises"] for u in e["users"]]:
        assert built["before"] <= parse(when) <= built["after"]


def test_the_table_says_the_same_in_words(built: dict) -> None:
    done = coach("model", "info", str(built["path"]))
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert f"format version {MODEL_VERSION}" in lines[0] and "2 exercise(s)" in lines[0]
    half = next(line for line in lines if line.strip().startswith("half_squat:"))
    assert "15 fps" in half and "u03" in half and "u05" in half and "u04" not in half


def test_the_frame_rate_and_the_times_survive_a_round_trip(built: dict, tmp_path: Path) -> None:
    loaded = load_model(built["path"])
    assert loaded.fps_ == {"squat": 30.0, "half_squat": 15.0} and loaded.history_ == built["model"].history_
    again = load_model(save_model(loaded, tmp_path / "again.npz"))
    assert again.fps_ == loaded.fps_ and again.exercise_fps("half_squat") == 15.0


def test_a_format_1_model_still_loads_and_says_its_frame_rate_is_assumed(built: dict, tmp_path: Path) -> None:
    meta, arrays = members(built["path"])
    meta["version"] = 1
    del meta["fps"]
    meta["history"] = [{k: v for k, v in h.items() if k not in ("at", "event")}
                       for h in meta["history"] if h.get("event") != "exercise"]
    old = tmp_path / "v1.npz"
    write_members(old, meta, arrays)
    model = load_model(old)
    assert model.fps_ == {} and model.exercise_fps("half_squat") == DEFAULT_FPS
    done = coach("model", "info", str(old), "--json")
    assert done.returncode == 0, done.stderr
    info = json.loads(done.stdout)
    assert info["format_version"] == 1
    for entry in info["exercises"]:
        assert entry["fps"] == DEFAULT_FPS and entry["fps_stored"] is False and entry["learnt_at"] is None
        assert entry["users"] and all(u["learnt_at"] is None for u in entry["users"])
    assert "assumed" in coach("model", "info", str(old)).stdout


@pytest.mark.parametrize("damage", ["truncated", "newer", "garbage", "bad_fps", "fps_of_unknown", "missing"])
def test_a_model_that_cannot_be_used_is_one_line_exit_2_and_left_untouched(built: dict, tmp_path: Path,
                                                                          damage: str) -> None:
    path = tmp_path / "model.npz"
    meta, arrays = members(built["path"])
    if damage == "truncated":
        path.write_bytes(built["path"].read_bytes()[:5000])
    elif damage == "garbage":
        path.write_bytes(b"\x00not a model\n" * 50)
    elif damage != "missing":
        meta.update({"newer": {"version": MODEL_VERSION + 1}, "bad_fps": {"fps": {"squat": -3}},
                     "fps_of_unknown": {"fps": {"lunge": 30}}}[damage])
        write_members(path, meta, arrays)
    before = path.read_bytes() if path.exists() else None
    if damage != "missing":
        with pytest.raises(StoreError, match=str(path)):
            load_model(path)
    done = coach("model", "info", str(path))
    assert done.returncode == 2 and done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("coach model: error: ") and str(path) in lines[0], done.stderr
    assert "Traceback" not in done.stderr
    if damage == "newer":
        assert f"version {MODEL_VERSION + 1} is newer" in lines[0]
    assert (path.read_bytes() if path.exists() else None) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ([] if damage == "missing" else ["model.npz"])


@pytest.mark.parametrize("fps", ["0", "-1", "nan", "inf", "5000"])
def test_train_refuses_a_frame_rate_out_of_range(tmp_path: Path, fps: str) -> None:
    done = coach("train", "--out", str(tmp_path / "m.npz"), "--fps", fps)
    assert done.returncode == 2 and "--fps" in done.stderr and not (tmp_path / "m.npz").exists()


def test_train_stores_the_frame_rate_and_the_exercise_name(tmp_path: Path) -> None:
    done = coach("train", "--out", str(tmp_path / "m.npz"), "--exercise", "deep_squat", "--fps", "60")
    assert done.returncode == 0, done.stderr
    model = load_model(tmp_path / "m.npz")
    assert model.fps_ == {"deep_squat": 60.0}
    bad = coach("train", "--out", str(tmp_path / "n.npz"), "--exercise", "deep squat")
    assert bad.returncode == 2 and "plain identifier" in bad.stderr and not (tmp_path / "n.npz").exists()


def test_train_on_a_whole_set_learns_one_rep_as_coach_record_does(tmp_path: Path) -> None:
    """UI-PRMD subject 2's recording of three reps: the trajectory is their consensus, about one
    rep long, not the whole recording (before: 3 reps and their rests as one trajectory)."""
    from adapters.openpose import write_sequence
    from tests.real_data import load
    clip = load("uiprmd_deep_squat_s02")
    write_sequence(tmp_path / "set", clip.keypoints)
    done = coach("train", "--reference", str(tmp_path / "set"), "--out", str(tmp_path / "m.npz"))
    assert done.returncode == 0, done.stderr
    assert "consensus of its 3 reps" in done.stdout
    steps = len(load_model(tmp_path / "m.npz").trajectories_["squat"])
    longest = max(rep.end - rep.start + 1 for rep in clip.reps)
    assert steps < 2 * longest < len(clip.keypoints), (steps, longest, len(clip.keypoints))
