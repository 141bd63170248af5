"""Low-confidence joints are taken as missing: in scoring, training and the live service.

OpenPose on a real scene reports flickering limbs and background parts hung on the body at a low
confidence, tens of pixels off. The real clips' own keypoints hold none, so they are DERIVED here
(:func:`tests.real_data.spurious_joints`): measured on a person's own rep 1 against rep 1 with the
joints used as seen, 30 % of the frames with 3 spurious joints flag 8 (CDC home), 4 (gym) and 5
(UI-PRMD s01) joints; dropped below ``GWRParams.min_confidence`` they flag none.
"""
from __future__ import annotations

import itertools
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from adapters.memory_bus import InMemoryBus
from controller.commands.train import train_model
from gwr.params import MIN_CONFIDENCE, GWRParams
from gwr.poses import drop_unreliable
from gwr.service import FeedbackService
from gwr.subnode import SubnodeGWR
from sim.dataset import generate
from tests.real_data import SPURIOUS_CONFIDENCE, load, spurious_joints
from tests.real_targets import (
    LEAD_IN,
    MAX_FLAGGED,
    MOCAP_LEAN,
    MOCAP_S02,
    TORSO_OR_HIPS,
    leaning_rep,
)

OWN_REP_CLIPS = ("cdc_half_squat_home", "fitnessscape_back_squat_gym", "uiprmd_deep_squat_s01")
LEVELS = list(itertools.product((0.1, 0.2, 0.3), (1, 2, 3)))  # share of frames, spurious joints per frame


@cache
def rep1_model(clip: str) -> SubnodeGWR:
    return train_model(load(clip).rep_keypoints(1), GWRParams())


def flagged(clip: str, keypoints: np.ndarray) -> list[str]:
    stamps = np.arange(len(keypoints)) / load(clip).fps
    return rep1_model(clip).score(keypoints, stamps=stamps).flagged


def test_a_joint_below_the_floor_becomes_missing_and_the_rest_stay_as_they_were() -> None:
    kp = np.array([[[10.0, 20.0, 0.9], [30.0, 40.0, 0.29], [50.0, 60.0, 0.3], [0.0, 0.0, 0.0]]])
    out = drop_unreliable(kp, 0.3)
    np.testing.assert_array_equal(out, [[[10.0, 20.0, 0.9], [0.0, 0.0, 0.0], [50.0, 60.0, 0.3], [0.0, 0.0, 0.0]]])
    assert kp[0, 1, 2] == 0.29  # a new array


def test_the_floor_is_the_positioning_check_s_and_lies_above_the_spurious_joints() -> None:
    assert GWRParams().min_confidence == MIN_CONFIDENCE > SPURIOUS_CONFIDENCE[1]
    with pytest.raises(ValueError, match="min_confidence=1.0 must lie in"):
        GWRParams(min_confidence=1.0).validate()


@pytest.mark.parametrize("clip", OWN_REP_CLIPS)
def test_own_rep_with_spurious_low_confidence_joints_flags_at_most_one_joint(clip: str) -> None:
    rep = load(clip).rep_keypoints(1, lead_in=LEAD_IN)
    got = {level: flagged(clip, spurious_joints(rep, *level, seed=0)) for level in LEVELS}
    assert all(len(names) <= MAX_FLAGGED for names in got.values()), got


@pytest.mark.parametrize("guarded", [False, True], ids=["floor alone", "floor and spike guard"])
def test_with_the_joints_used_as_seen_the_same_reps_are_flagged(monkeypatch: pytest.MonkeyPatch, guarded: bool) -> None:
    """A rule is what keeps them clean: with no floor and the spike guard's gate opened, a 30 % x 3
    level flags several joints; with no floor the guard (gwr.spikes) catches them by their motion."""
    import gwr.spikes
    if not guarded:
        monkeypatch.setattr(gwr.spikes, "SPIKE_SHARE", 1e9)
    clip = "cdc_half_squat_home"
    model = train_model(load(clip).rep_keypoints(1), GWRParams(min_confidence=0.0))
    rep = spurious_joints(load(clip).rep_keypoints(1, lead_in=LEAD_IN), 0.3, 3, seed=0)
    flagged = model.score(rep, stamps=np.arange(len(rep)) / load(clip).fps).flagged
    assert (len(flagged) <= MAX_FLAGGED) is guarded, flagged


@pytest.mark.parametrize("clip", OWN_REP_CLIPS[:2])
def test_a_forward_lean_with_spurious_joints_still_flags_the_torso_or_hips(clip: str) -> None:
    lean = leaning_rep(clip, 30.0)  # DERIVED (tests.real_data.forward_lean)
    assert set(flagged(clip, spurious_joints(lean, 0.3, 3, seed=0))) & set(TORSO_OR_HIPS)


def test_a_real_incorrect_squat_with_spurious_joints_still_flags_the_torso_or_hips() -> None:
    lean = load(MOCAP_LEAN[MOCAP_S02]).rep_keypoints(1, lead_in=LEAD_IN, tail=LEAD_IN)
    assert set(flagged(MOCAP_S02, spurious_joints(lean, 0.3, 3, seed=0))) & set(TORSO_OR_HIPS)


def test_a_reference_with_spurious_joints_trains_the_trajectory_of_the_clean_one() -> None:
    clip = load("uiprmd_deep_squat_s01")
    clean = train_model(clip.rep_keypoints(1), GWRParams()).reference_poses()
    noisy = train_model(spurious_joints(clip.rep_keypoints(1), 0.3, 3, seed=1), GWRParams()).reference_poses()
    assert len(noisy) == len(clean)
    # used as seen, a spurious joint drags a step 31 px off
    assert float(np.linalg.norm(noisy - clean, axis=-1).max()) < GWRParams().d_pose_px


def test_the_live_service_takes_low_confidence_joints_as_missing(tmp_path: Path) -> None:
    model = SubnodeGWR(random_state=0, selection="user", learning_trigger="any_joint").fit(generate("01", "correct"))
    poses = spurious_joints(np.concatenate([generate("01", "correct")] * 2), 0.3, 3, seed=2)
    bus, feedback, events = InMemoryBus(), [], []
    bus.subscribe("coach/r1/feedback", lambda _k, p: feedback.append(p))
    bus.subscribe("coach/r1/events", lambda _k, p: events.append(p))
    clock = [100.0]
    with FeedbackService(bus, model, ["r1"], data_dir=tmp_path, clock=lambda: clock[0], threaded=False):
        (reply,) = bus.query_sync("coach/r1/control", {"cmd": "start"}, 2.0)
        assert reply["ok"]
        for seq, kp in enumerate(poses, 1):
            clock[0] += 1 / 30
            pose: dict[str, Any] = {"seq": seq, "stamp": clock[0], "width": 480, "height": 320, "keypoints": kp.tolist()}
            bus.publish("coach/r1/pose", pose)
    bus.close()
    done = [e for e in events if e["event"] == "rep_done"]
    assert len(done) == 2 and all(e["flagged"] == [] for e in done), done
    low = (poses[..., 2] > 0) & (poses[..., 2] < MIN_CONFIDENCE)
    errors = np.array([[np.nan if e is None else e for e in f["joint_error_px"]] for f in feedback])
    assert low.any() and np.isnan(errors[low]).all()
