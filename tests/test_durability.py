"""Nothing lost: profiles survive a SIGKILL at any moment, and a bad file is moved aside, never overwritten."""
from __future__ import annotations

import json
import logging
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from adapters.memory_bus import InMemoryBus
from controller.cli import main as coach
from gwr.service import FeedbackService
from gwr.store import (
    MODEL_VERSION,
    PROFILE_VERSION,
    STALE_TMP_S,
    StoreError,
    load_model,
    load_profile,
    profile_subnodes,
    quarantine,
    save_model,
    save_profile,
)
from gwr.subnode import SubnodeGWR, SubnodeSet
from sim.dataset import generate

REPO = Path(__file__).resolve().parents[1]
N_SAVES = 200
T_STEPS, N_FEATURES = 100, 50

# The child saves version i of one profile for i in [start, N_SAVES): every subnode weight and
# context equals i and the history holds i records numbered 0..i-1, so a torn or mixed file shows.
WRITER = textwrap.dedent(f"""
    import sys
    import numpy as np
    from gwr.store import save_profile
    from gwr.subnode import SubnodeSet

    path, start = sys.argv[1], int(sys.argv[2])
    print("ready", flush=True)
    for i in range(start, {N_SAVES}):
        sets = [SubnodeSet("ana", "squat", np.full(({T_STEPS}, {N_FEATURES}), float(i)),
                           np.full(({T_STEPS}, 1, {N_FEATURES}), float(i)))]
        save_profile(path, "ana", sets, [{{"event": "session", "n": k}} for k in range(i)])
        print(i, flush=True)
""")


def version_on_disk(path: Path) -> int:
    """The one complete version ``path`` holds; fails the test on any mix of versions."""
    user, sets, history = load_profile(path)
    assert user == "ana" and len(sets) == 1
    i = len(history)
    assert [h["n"] for h in history] == list(range(i)), f"{path}: history is not one version"
    assert sets[0].weights.shape == (T_STEPS, N_FEATURES)
    assert (sets[0].weights == i).all() and (sets[0].contexts == i).all(), f"{path}: arrays of another version"
    return i


def run_writer(path: Path, start: int, kill_after_s: float | None) -> list[int]:
    """Run the writer from version ``start``; SIGKILL it ``kill_after_s`` after it is ready. The
    versions it reported saved."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(path), str(start)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "ready", child.stderr.read()
        if kill_after_s is None:
            out, err = child.communicate(timeout=30)
            assert child.returncode == 0, err
        else:
            time.sleep(kill_after_s)
            child.send_signal(signal.SIGKILL)
            out, _ = child.communicate(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    return [int(line) for line in out.split()]


def test_sigkill_during_200_profile_saves_leaves_the_old_or_the_new_version(tmp_path: Path) -> None:
    folder = tmp_path / "profiles"
    path = folder / "ana.npz"
    rng = random.Random(20240611)
    kills, done = 0, -1
    while done < N_SAVES - 1:
        last_kill = kills >= 10
        saved = run_writer(path, done + 1, None if last_kill else rng.uniform(0.0, 0.06))
        kills += not last_kill
        reported = saved[-1] if saved else done
        # every file a loader would look at is a complete version: the reported one, or the one
        # being written when the kill came (its rename may have happened before the print)
        profiles = sorted(folder.glob("*.npz"))
        assert profiles in ([], [path])
        on_disk = version_on_disk(path) if profiles else -1
        assert on_disk in (reported, reported + 1), (on_disk, reported)
        assert not list(folder.glob("*.corrupt-*")) and not list(folder.glob("*.newer-*"))
        done = on_disk
    assert kills == 10 and version_on_disk(path) == N_SAVES - 1
    # all that killed writes can leave is hidden temp files, which no loader looks at
    left = {p.name for p in folder.iterdir()} - {"ana.npz"}
    assert all(name.startswith(".ana.npz.") and name.endswith(".tmp") for name in left), left


def test_a_stale_temp_file_is_removed_by_the_next_save_and_a_fresh_one_is_left(tmp_path: Path) -> None:
    path = tmp_path / "ana.npz"
    stale, fresh = tmp_path / ".ana.npz.dead.tmp", tmp_path / ".ana.npz.live.tmp"
    stale.write_bytes(b"PK\x03\x04 half a zip")
    fresh.write_bytes(b"being written by another process")
    old = time.time() - 2 * STALE_TMP_S
    os.utime(stale, (old, old))
    save_profile(path, "ana", [], [])
    assert not stale.exists() and fresh.exists()
    assert load_profile(path)[0] == "ana"


# ------------------------------------------------------------------------- bad files
def rewrite_meta(path: Path, **changes: Any) -> None:
    """Rewrite the JSON metadata of a saved file (a newer program's file, a foreign one)."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = {**json.loads(arrays.pop("__meta__").tobytes()), **changes}
    blob = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with path.open("wb") as fh:
        np.savez(fh, __meta__=blob, **arrays)


def subnodes(user: str, value: float) -> list[SubnodeSet]:
    return [SubnodeSet(user, "squat", np.full((3, N_FEATURES), value), np.full((3, 1, N_FEATURES), value))]


@pytest.mark.parametrize("kind", ["corrupt", "newer"])
def test_quarantine_moves_a_bad_file_aside_keeping_its_bytes_and_says_why(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, kind: str) -> None:
    path = save_profile(tmp_path / "ana.npz", "ana", subnodes("ana", 1.0))
    if kind == "newer":
        rewrite_meta(path, version=PROFILE_VERSION + 1)
    else:
        path.write_bytes(path.read_bytes()[:-40])
    content = path.read_bytes()
    with pytest.raises(StoreError) as err:
        load_profile(path)
    with caplog.at_level(logging.WARNING, logger="gwr.store"):
        moved = quarantine(path, err.value)
    assert not path.exists() and moved.parent == tmp_path
    assert moved.name.startswith(f"ana.npz.{kind}-") and moved.read_bytes() == content
    assert str(path) in caplog.text and moved.name in caplog.text and str(err.value) in caplog.text
    again = save_profile(path, "ana", subnodes("ana", 2.0))
    assert quarantine(again, "test").name != moved.name  # a second bad file never replaces the first


@pytest.mark.parametrize("kind", ["corrupt", "newer"])
def test_saving_over_an_unreadable_profile_keeps_it_beside_the_new_one(tmp_path: Path, kind: str) -> None:
    path = save_profile(tmp_path / "ana.npz", "ana", subnodes("ana", 1.0))
    if kind == "newer":
        rewrite_meta(path, version=PROFILE_VERSION + 1)
    else:
        path.write_bytes(b"\x00garbage" * 10)
    bad = path.read_bytes()
    save_profile(path, "ana", subnodes("ana", 2.0))
    (kept,) = tmp_path.glob(f"ana.npz.{kind}-*")
    assert kept.read_bytes() == bad
    assert (load_profile(path)[1][0].weights == 2.0).all()


@pytest.mark.parametrize("change", [
    {"exercises": 5}, {"exercises": [1]}, {"history": "x"}, {"history": [1, 2]}, {"exercises": ["squat", "lunge"]},
])
def test_a_profile_with_inconsistent_metadata_is_a_store_error_naming_it(tmp_path: Path, change: dict) -> None:
    path = save_profile(tmp_path / "ana.npz", "ana", subnodes("ana", 1.0))
    rewrite_meta(path, **change)
    with pytest.raises(StoreError, match=str(path)):
        load_profile(path)


# ----------------------------------------------------------------- the service's profiles
@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    model = SubnodeGWR(random_state=0).fit(generate("01", "correct", n_frames=40))
    model.learn_user("ana", generate("04", "correct", n_frames=40), force=True)
    return save_model(model, tmp_path_factory.mktemp("model") / "model.npz")


@pytest.fixture
def service(model_file: Path, tmp_path: Path) -> Iterator[FeedbackService]:
    bus = InMemoryBus()
    svc = FeedbackService(bus, load_model(model_file), ["r1"], data_dir=tmp_path, threaded=False).start()
    yield svc
    svc.close()
    bus.close()


def good_profile(model_file: Path, path: Path, user: str = "ana") -> Path:
    model = load_model(model_file)
    sets = [SubnodeSet(user, s.exercise, s.weights, s.contexts) for s in profile_subnodes(model, "ana")]
    return save_profile(path, user, sets, [{"event": "session", "exercise": "squat", "reps": 3}])


@pytest.mark.parametrize("damage", ["truncated", "newer", "another_user", "garbage"])
def test_a_bad_profile_is_moved_aside_and_the_user_starts_as_new(
        service: FeedbackService, model_file: Path, tmp_path: Path, damage: str) -> None:
    path = tmp_path / "profiles" / "ana.npz"
    if damage == "another_user":
        good_profile(model_file, path, user="bob")
    else:
        good_profile(model_file, path)
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif damage == "newer":
        rewrite_meta(path, version=PROFILE_VERSION + 1)
    elif damage == "garbage":
        path.write_bytes(os.urandom(500))
    bad = path.read_bytes()
    service.model.forget_user("ana")
    reply = service.submit_control("r1", {"cmd": "start", "user": "ana"})
    assert reply["ok"] is True and reply["enrolled"] is False
    (kept,) = path.parent.glob(f"ana.npz.{'newer' if damage == 'newer' else 'corrupt'}-*")
    assert kept.read_bytes() == bad and not path.exists()
    assert service.submit_control("r1", {"cmd": "stop"})["ok"] is True
    service.flush_profiles()  # the session is saved as a fresh profile; the bad one stays beside it
    user, _, history = load_profile(path)
    assert user == "ana" and [h["event"] for h in history] == ["session"]
    assert kept.read_bytes() == bad


def test_a_good_profile_is_loaded_not_moved(service: FeedbackService, model_file: Path, tmp_path: Path) -> None:
    path = good_profile(model_file, tmp_path / "profiles" / "ana.npz")
    service.model.forget_user("ana")
    reply = service.submit_control("r1", {"cmd": "start", "user": "ana"})
    assert reply["ok"] is True and reply["enrolled"] is True
    assert sorted(p.name for p in path.parent.iterdir()) == ["ana.npz"]


# ----------------------------------------------------------------- a user-given model file
@pytest.mark.parametrize("damage", ["truncated", "newer", "profile_not_model", "missing"])
def test_serve_with_a_bad_model_says_so_in_one_line_and_leaves_the_file_alone(
        model_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str) -> None:
    path = tmp_path / "model.npz"
    if damage == "profile_not_model":
        save_profile(path, "ana", [], [])
    elif damage != "missing":
        path.write_bytes(model_file.read_bytes())
        if damage == "newer":
            rewrite_meta(path, version=MODEL_VERSION + 1)
        else:
            path.write_bytes(path.read_bytes()[:1000])
    before = path.read_bytes() if path.exists() else None
    assert coach(["serve", "--model", str(path), "--robots", "r1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and "Traceback" not in err
    if damage == "newer":
        assert "newer" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ([] if before is None else ["model.npz"])
    assert (path.read_bytes() if path.exists() else None) == before
