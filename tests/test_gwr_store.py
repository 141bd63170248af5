"""Model and profile files: exact round trips, no pickle, one-line errors naming the file."""
from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from gwr.episodic import EpisodicGWR
from gwr.gamma import GammaGWR
from gwr.store import (
    MODEL_VERSION,
    NewerFormatError,
    StoreError,
    atomic_write_bytes,
    install_profile,
    load_model,
    load_profile,
    profile_subnodes,
    save_model,
    save_profile,
)
from gwr.subnode import SubnodeGWR
from sim.dataset import generate


def squat(avatar: str, execution: str = "correct") -> np.ndarray:
    return generate(avatar, execution, "centered")


def build_enrolled() -> SubnodeGWR:
    """The expert's network with two users' subnodes and a second exercise."""
    model = SubnodeGWR(selection="window", selection_window=5).fit(squat("01"))
    model.learn_user("u04", squat("04"), force=True)
    model.learn_user("u03", squat("03"), force=True)
    model.add_exercise(squat("01", "legs"), "half_squat")
    model.learn_user("u04", squat("04", "legs"), "half_squat", force=True)
    return model


@pytest.fixture(scope="module")
def enrolled() -> SubnodeGWR:
    return build_enrolled()


def rewrite(path: Path, change) -> None:
    """Load a saved file's members, let ``change(meta, arrays)`` edit them, save them back."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(arrays.pop("__meta__").tobytes())
    change(meta, arrays)
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    path.write_bytes(buf.getvalue())


# ------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("avatar, execution", [("01", "correct"), ("01", "arms"), ("04", "correct"),
                                               ("03", "correct"), ("07", "side")])
def test_a_saved_and_loaded_model_gives_identical_scores(enrolled: SubnodeGWR, tmp_path: Path,
                                                         avatar: str, execution: str) -> None:
    loaded = load_model(save_model(enrolled, tmp_path / "model.npz"))
    assert isinstance(loaded, SubnodeGWR)
    X = squat(avatar, execution)
    a, b = enrolled.score(X), loaded.score(X)
    assert np.array_equal(a.errors, b.errors, equal_nan=True)
    assert np.array_equal(a.red, b.red)
    assert (a.selected_user, a.flagged) == (b.selected_user, b.flagged)


def test_a_round_trip_keeps_every_learned_attribute(enrolled: SubnodeGWR, tmp_path: Path) -> None:
    loaded = load_model(save_model(enrolled, tmp_path / "model.npz"))
    for name in ("weights_", "contexts_", "habituation_", "alive_", "edges_", "pinned_", "frozen_"):
        assert np.array_equal(getattr(loaded, name), getattr(enrolled, name)), name
    assert loaded.params_ == enrolled.params_
    assert (loaded.selection, loaded.selection_window, loaded.learning_trigger) == ("window", 5, "mean")
    assert list(loaded.trajectories_) == ["squat", "half_squat"]
    for ex, traj in enrolled.trajectories_.items():
        assert np.array_equal(loaded.trajectories_[ex], traj)
    assert loaded.users_ == ["u03", "u04"]
    for ex, per in enrolled.subnodes_.items():
        for user, subs in per.items():
            assert np.array_equal(loaded.subnodes_[ex][user].weights, subs.weights)
            assert np.array_equal(loaded.subnodes_[ex][user].contexts, subs.contexts)
    assert loaded.history_ == enrolled.history_


def test_learning_goes_on_identically_after_a_round_trip(tmp_path: Path) -> None:
    original = build_enrolled()
    loaded = load_model(save_model(original, tmp_path / "model.npz"))
    X = squat("08")
    assert original.learn_user("u08", X, force=True) == loaded.learn_user("u08", X, force=True)
    assert np.array_equal(original.subnodes_["squat"]["u08"].weights, loaded.subnodes_["squat"]["u08"].weights)
    # training a further exercise moves the loaded nodes (weights and contexts) exactly as the original's
    original.add_exercise(squat("01", "side"), "side_bend")
    loaded.add_exercise(squat("01", "side"), "side_bend")
    for name in ("weights_", "contexts_", "edges_", "alive_"):
        assert np.array_equal(getattr(loaded, name), getattr(original, name)), name
    assert np.array_equal(loaded.trajectories_["side_bend"], original.trajectories_["side_bend"])


@pytest.mark.parametrize("cls", [GammaGWR, EpisodicGWR])
def test_gamma_and_episodic_networks_round_trip(cls, tmp_path: Path) -> None:
    X = squat("01")[..., :2]
    net = cls().fit(X)
    loaded = load_model(save_model(net, tmp_path / "net.npz"))
    assert type(loaded) is cls
    assert np.array_equal(loaded.bmus(X), net.bmus(X))
    start = int(net.last_epoch_bmus_[0])
    if cls is GammaGWR:
        assert np.array_equal(loaded.predict_chain(start, 20), net.predict_chain(start, 20))
    else:
        assert np.array_equal(loaded.links_, net.links_)
        assert np.array_equal(loaded.recall(start, 50), net.recall(start, 50))


def test_model_files_load_without_pickle(enrolled: SubnodeGWR, tmp_path: Path) -> None:
    path = save_model(enrolled, tmp_path / "model.npz")
    with np.load(path, allow_pickle=False) as npz:
        members = {k: npz[k] for k in npz.files}
    assert all(a.dtype != object for a in members.values())
    meta = json.loads(members["__meta__"].tobytes())
    assert meta["version"] == MODEL_VERSION and meta["class"] == "SubnodeGWR"


def test_saving_leaves_no_temporary_file_and_replaces_the_old_one(enrolled: SubnodeGWR, tmp_path: Path) -> None:
    path = tmp_path / "sub" / "model.npz"
    save_model(GammaGWR().fit(squat("01")[..., :2]), path)
    save_model(enrolled, path)
    assert [p.name for p in path.parent.iterdir()] == ["model.npz"]
    assert isinstance(load_model(path), SubnodeGWR)


def test_a_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    path = atomic_write_bytes(tmp_path / "f.bin", b"old")
    with pytest.raises(TypeError):
        atomic_write_bytes(path, "not bytes")  # type: ignore[arg-type]
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


# ---------------------------------------------------------------------------------- profiles
def test_a_profile_round_trip_restores_a_users_subnodes_in_another_model(enrolled: SubnodeGWR,
                                                                        tmp_path: Path) -> None:
    path = save_profile(tmp_path / "u04.npz", "u04", profile_subnodes(enrolled, "u04"),
                        [h for h in enrolled.history_ if h.get("user") == "u04"])
    user, sets, history = load_profile(path)
    assert user == "u04" and sorted(s.exercise for s in sets) == ["half_squat", "squat"]
    assert history and all(h["user"] == "u04" for h in history)
    fresh = build_enrolled()
    fresh.forget_user("u04")
    assert fresh.score(squat("04")).selected_user != "u04"
    install_profile(fresh, sets)
    a, b = enrolled.score(squat("04")), fresh.score(squat("04"))
    assert b.selected_user == "u04" and np.array_equal(a.errors, b.errors, equal_nan=True)


def test_a_profile_that_does_not_fit_the_trajectory_is_refused(enrolled: SubnodeGWR, tmp_path: Path) -> None:
    other = SubnodeGWR().fit(squat("01")[:60])
    _, sets, _ = load_profile(save_profile(tmp_path / "u04.npz", "u04", profile_subnodes(enrolled, "u04")[:1]))
    with pytest.raises(StoreError, match="u04"):
        install_profile(other, sets)


def test_a_profile_is_not_a_model(enrolled: SubnodeGWR, tmp_path: Path) -> None:
    path = save_profile(tmp_path / "u04.npz", "u04", profile_subnodes(enrolled, "u04"))
    with pytest.raises(StoreError, match="u04.npz"):
        load_model(path)
    model_path = save_model(enrolled, tmp_path / "model.npz")
    with pytest.raises(StoreError, match="model.npz"):
        load_profile(model_path)


# ---------------------------------------------------------------------------- bad files
@pytest.fixture
def saved(enrolled: SubnodeGWR, tmp_path: Path) -> Path:
    return save_model(enrolled, tmp_path / "model.npz")


def test_a_truncated_file_is_a_store_error_naming_it(saved: Path) -> None:
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 2])
    with pytest.raises(StoreError, match=str(saved)):
        load_model(saved)


@pytest.mark.parametrize("content", [b"", b"garbage, not a zip file at all", b"PK\x03\x04broken"],
                         ids=["empty", "text", "broken-zip"])
def test_a_garbage_file_is_a_store_error_naming_it(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "model.npz"
    path.write_bytes(content)
    with pytest.raises(StoreError, match=str(path)) as info:
        load_model(path)
    assert "\n" not in str(info.value)


def test_a_missing_file_is_a_store_error_naming_it(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="nothing.npz"):
        load_model(tmp_path / "nothing.npz")


def test_a_newer_format_version_is_refused_with_its_own_error(saved: Path) -> None:
    rewrite(saved, lambda meta, arrays: meta.update(version=MODEL_VERSION + 1))
    with pytest.raises(NewerFormatError, match=str(saved)) as info:
        load_model(saved)
    assert f"version {MODEL_VERSION + 1}" in str(info.value)


@pytest.mark.parametrize("change, what", [
    (lambda meta, arrays: arrays.pop("edges_"), "edges_"),
    (lambda meta, arrays: meta.update({"class": "Pickle"}), "class"),
    (lambda meta, arrays: meta["params"].update(a_t=7.0), "a_t"),
    (lambda meta, arrays: meta.pop("version"), "version"),
    (lambda meta, arrays: arrays.update(alive_=np.zeros_like(arrays["alive_"])), "trajectory"),
    (lambda meta, arrays: arrays.update(edges_=np.zeros((3, 3), np.int32)), "max_nodes"),
], ids=["missing-array", "unknown-class", "bad-param", "no-version", "dead-trajectory", "bad-shape"])
def test_an_inconsistent_file_is_a_store_error_naming_file_and_problem(saved: Path, change, what: str) -> None:
    rewrite(saved, change)
    with pytest.raises(StoreError, match=str(saved)) as info:
        load_model(saved)
    assert what in str(info.value)


def test_a_pickled_member_is_never_unpickled(saved: Path) -> None:
    with zipfile.ZipFile(saved, "a") as zf:
        buf = io.BytesIO()
        np.save(buf, np.array([{"evil": 1}], dtype=object), allow_pickle=True)
        zf.writestr("evil.npy", buf.getvalue())
    with pytest.raises(StoreError, match=str(saved)):
        load_model(saved)
