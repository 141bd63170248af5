"""Joints a pose estimator places far off for a frame, confidently (gwr.spikes), on real recordings.

The spikes are DERIVED: 1-3 joints of a real clip's frames displaced up to 40 px at confidence
0.35-0.6 (`tests.real_data.spurious_joints` with `CONFIDENT_SPURIOUS`), as OpenPose hangs a limb
on a background part now and then; no licensed clip we have shows them as such, and the guard is
checked to leave the clips' own joints (almost) alone.
"""
from __future__ import annotations

import numpy as np
import pytest

from gwr.body25 import JOINTS
from gwr.spikes import MAX_HELD, SpikeGuard, despike_many, despike_sequence
from sim.dataset import AVATAR_IDS, EXECUTIONS, VIEWS, generate
from tests import real_targets
from tests.real_data import CONFIDENT_SPURIOUS, clip_names, load, spurious_joints
from tests.real_targets import LEAD_IN, MAX_FLAGGED, feedback
from tests.test_real_live import live_against_clean

FPS = 30.0
CLIPS = ("cdc_half_squat_home", "fitnessscape_back_squat_gym", "uiprmd_deep_squat_s01")


def spiked(keypoints: np.ndarray, share: float, n_joints: int, seed: int) -> np.ndarray:
    return spurious_joints(keypoints, share, n_joints, seed=seed, confidence=CONFIDENT_SPURIOUS)


@pytest.mark.parametrize("step", [1, 3, 10], ids=["30 fps", "10 fps", "3 fps"])
def test_the_real_recordings_own_joints_are_left_alone(step: int) -> None:
    """Measured: none of 128,443 at 30 fps (the gym clip's MediaPipe knees mispredict by up to 19 px
    there: their own wobble widens their gate), nor at 10 or 3 poses/s."""
    refused = seen = 0
    for name in clip_names():
        kp = load(name).keypoints[::step]
        refused += despike_sequence(kp, np.arange(len(kp)) * step / FPS)[1]
        seen += int((kp[..., 2] > 0).sum())
    assert refused <= 1e-4 * seen, (refused, seen)


def test_no_simulated_view_execution_or_body_loses_a_joint() -> None:
    """The speed error, the side error's whole-body shift and a 2 px wobble are motion, not spikes."""
    for avatar in AVATAR_IDS[::3]:
        for execution in EXECUTIONS:
            for view in VIEWS:
                kp = generate(avatar, execution, view, jitter_px=2.0, seed=1)
                assert despike_sequence(kp, np.arange(len(kp)) / FPS)[1] == 0, (avatar, execution, view)


def test_confident_spikes_are_taken_as_missing_and_the_clean_joints_kept() -> None:
    """At 30 fps, 20 % of the frames with 2 spiked joints: 86 % of the spikes taken as missing (98 %
    of those over 20 px: the smaller ones lie within the estimator's wobble), 88 clean joints of
    the 128,443 refused (the frame after a small spike let through, mostly)."""
    caught = spikes = big_caught = big = wrong = total = 0
    for name in clip_names():
        kp = load(name).keypoints
        dirty = spiked(kp, 0.2, 2, seed=0)
        hit = np.any(dirty[..., :2] != kp[..., :2], axis=-1) & (kp[..., 2] > 0)
        size = np.linalg.norm(dirty[..., :2] - kp[..., :2], axis=-1)
        out, _ = despike_sequence(dirty, np.arange(len(kp)) / FPS)
        gone = (out[..., 2] == 0) & (dirty[..., 2] > 0)
        caught, spikes = caught + int((gone & hit).sum()), spikes + int(hit.sum())
        big_caught, big = big_caught + int((gone & hit & (size > 20)).sum()), big + int((hit & (size > 20)).sum())
        wrong, total = wrong + int((gone & ~hit).sum()), total + int((kp[..., 2] > 0).sum())
    assert caught >= 0.8 * spikes and big_caught >= 0.95 * big and wrong <= 0.002 * total, (
        caught, spikes, big_caught, big, wrong, total)


def test_a_joint_that_moved_for_good_is_taken_after_max_held_frames() -> None:
    kp = load("uiprmd_deep_squat_s01").keypoints[:60].copy()
    wrist = JOINTS.index("RWrist")
    kp[30:, wrist, 1] -= 60.0  # the estimator's wrist is elsewhere from frame 30 on, for good
    guard = SpikeGuard()
    kept = [guard.update(k, i / FPS)[wrist, 2] > 0 for i, k in enumerate(kp)]
    assert all(kept[:30]) and not any(kept[30:30 + MAX_HELD]) and all(kept[30 + MAX_HELD:])


def test_a_body_that_jumps_as_a_whole_keeps_every_joint() -> None:
    """A camera shake, or frames dropped: every joint 40 px off its path at once is the body moving."""
    kp = load("uiprmd_deep_squat_s01").keypoints[:60].copy()
    kp[30:, :, 0] += 40.0
    assert despike_sequence(kp, np.arange(len(kp)) / FPS)[1] == 0


def test_the_rounds_batch_gives_what_each_guard_gives_alone() -> None:
    """despike_many (one call a round for all robots) against SpikeGuard.update robot by robot."""
    robots = [spiked(load(name).keypoints[:150], 0.2, 3, seed=i) for i, name in enumerate(CLIPS)]
    alone, together = [SpikeGuard() for _ in robots], [SpikeGuard() for _ in robots]
    for f in range(150):
        rows = np.stack([r[f] for r in robots])
        stamps = [f / FPS + 0.001 * i for i in range(len(robots))]
        want = [g.update(rows[i].copy(), stamps[i]) for i, g in enumerate(alone)]
        got = despike_many(together, rows, stamps)
        for w, g in zip(want, got):
            assert np.array_equal(w, g)
    assert [g.refused for g in together] == [g.refused for g in alone] and sum(g.refused for g in alone) > 0


def test_coach_feedback_on_a_real_persons_own_rep_with_confident_spikes_flags_nothing_more() -> None:
    """Before the guard: 2-9 joints flagged on these clips with 20 % of the frames carrying 3 spikes
    (the filter spread them, the standing pose and body height took them up: scale 9 % off)."""
    for name in CLIPS:
        clip = load(name)
        result = feedback(clip.rep_keypoints(1), spiked(clip.rep_keypoints(1, lead_in=LEAD_IN), 0.2, 3, seed=0))
        assert len(result["flagged"]) <= MAX_FLAGGED and len(result["reps"]) == 1, real_targets._rep_summary(result)


def test_the_live_service_gives_a_rep_with_confident_spikes_the_clean_reps_verdict() -> None:
    for name in ("cdc_half_squat_home", "uiprmd_deep_squat_s01"):
        got, want = live_against_clean(name, lambda clean: spiked(clean, 0.2, 3, seed=1))
        assert got["flagged"] == want["flagged"] == [] and got["tempo"] == pytest.approx(want["tempo"], abs=0.02)


def test_a_reference_recorded_with_confident_spikes_trains_about_the_clean_trajectory() -> None:
    """Before the guard, with 20 % of the frames carrying 3 spikes: 99th percentile of the steps'
    joints 8-10.5 px off the clean trajectory, the most 19-27 px; with it 0.9-1.3 and 4-11 px (the
    spikes within the estimator's wobble are smoothed in)."""
    from controller.commands.train import train_model
    from gwr.params import GWRParams
    for name in ("uiprmd_deep_squat_s02", "cdc_half_squat_home"):
        rep = load(name).rep_keypoints(1)
        clean_traj = train_model(rep, GWRParams()).reference_poses()
        dirty_traj = train_model(spiked(rep, 0.2, 3, seed=3), GWRParams()).reference_poses()
        assert clean_traj.shape == dirty_traj.shape
        off = np.abs(dirty_traj - clean_traj)
        assert np.percentile(off, 99) < 1.5 and off.max() < 12.0, (name, np.percentile(off, 99), off.max())
