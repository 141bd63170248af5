"""Left and right labels a pose estimator swaps for a few frames (gwr.swaps), on real recordings.

The swaps are DERIVED: bursts of 1-3 frames of a real clip with a group's left and right labels
exchanged, as OpenPose and MediaPipe do now and then (no licensed clip we have shows one: the guard
finds none in any of them, which is checked too).
"""
from __future__ import annotations

import numpy as np
import pytest

from gwr.body25 import INDEX, JOINTS
from gwr.swaps import MAX_SWAP_S, SWAP_GROUPS, SwapGuard, unswap_sequence
from sim.dataset import AVATAR_IDS, EXECUTIONS, VIEWS, generate
from tests import real_targets
from tests.real_data import clip_names, load, swapped_sides
from tests.real_targets import LEAD_IN, MAX_FLAGGED, feedback
from tests.test_real_live import live_against_clean

FPS = 30.0


@pytest.mark.parametrize("name", clip_names())
def test_no_real_recording_has_a_frame_swapped(name: str) -> None:
    clip = load(name)
    fixed, n = unswap_sequence(clip.keypoints, np.arange(len(clip.keypoints)) / FPS)
    assert n == 0 and np.array_equal(fixed, clip.keypoints)


def test_no_simulated_view_execution_or_body_has_a_frame_swapped() -> None:
    """Side views bring left and right close (the guard must then not decide), the side error moves
    the whole body sideways."""
    for avatar in AVATAR_IDS[::3]:
        for execution in EXECUTIONS:
            for view in VIEWS:
                kp = generate(avatar, execution, view, jitter_px=2.0, seed=1)
                assert unswap_sequence(kp, np.arange(len(kp)) / FPS)[1] == 0, (avatar, execution, view)


@pytest.mark.parametrize("step", [1, 3, 10], ids=["30 fps", "10 fps", "3 fps"])
def test_swapped_bursts_are_put_back_at_any_pose_rate(step: int) -> None:
    wrong = right = total = frames = 0
    for name in clip_names():
        kp = load(name).keypoints[::step]
        for seed, groups in enumerate((("legs",), ("legs", "hips"), ("arms", "shoulders", "face"))):
            attempt, hit = swapped_sides(kp, 0.1, groups, seed=seed)
            fixed, _ = unswap_sequence(attempt, np.arange(len(kp)) * step / FPS)
            same = np.all(fixed == kp, axis=(1, 2))
            wrong += int(np.sum(~same))
            right += int(np.sum(hit & same))
            total += int(hit.sum())
            frames += len(kp)
    assert right >= 0.97 * total and wrong <= 0.01 * frames, (right, total, wrong, frames)


def test_a_labelling_kept_longer_than_max_swap_s_is_the_persons() -> None:
    """From frame 60 on the legs keep the other labels (the person turned, or the estimator's
    labels changed for good): swapped back for at most MAX_SWAP_S, then given as seen."""
    kp = load("cdc_half_squat_home").keypoints[:200]
    attempt = kp.copy()
    for name in SWAP_GROUPS["legs"]:
        left, right = INDEX["L" + name], INDEX["R" + name]
        attempt[60:, left], attempt[60:, right] = kp[60:, right], kp[60:, left]
    fixed, n = unswap_sequence(attempt, np.arange(len(kp)) / FPS)
    assert 0 < n <= MAX_SWAP_S * FPS + 1
    assert np.array_equal(fixed[60 + n + 1:], attempt[60 + n + 1:]) and np.array_equal(fixed[:60], kp[:60])


def test_a_swap_after_frames_with_the_pair_missing_is_found_against_where_it_was_last_seen() -> None:
    """The legs are decided together (an estimator swaps a leg's joints together): all of them here."""
    kp = load("uiprmd_deep_squat_s01").keypoints[:80].copy()
    lefts = [INDEX["L" + n] for n in SWAP_GROUPS["legs"]]
    rights = [INDEX["R" + n] for n in SWAP_GROUPS["legs"]]
    guard = SwapGuard()
    out = []
    for i, frame in enumerate(kp):
        frame = frame.copy()
        if 30 <= i < 34:
            frame[lefts + rights] = 0.0  # not seen for four frames
        if i == 34:
            frame[lefts + rights] = frame[rights + lefts]  # back, swapped
        out.append(guard.update(frame, i / FPS))
    assert np.array_equal(out[34], kp[34]) and guard.swapped == 1
    assert np.array_equal(np.array(out[35:]), kp[35:])


def test_coach_feedback_on_a_real_persons_own_rep_with_swapped_frames_flags_nothing_more() -> None:
    """Before the guard: 10-13 joints on each clip with the legs swapped in 10 % of the frames."""
    for name in ("cdc_half_squat_home", "fitnessscape_back_squat_gym", "uiprmd_deep_squat_s02"):
        clip = load(name)
        attempt, _ = swapped_sides(clip.rep_keypoints(1, lead_in=LEAD_IN), 0.1, ("legs", "arms"), seed=2)
        result = feedback(clip.rep_keypoints(1), attempt)
        assert len(result["flagged"]) <= MAX_FLAGGED and len(result["reps"]) == 1, real_targets._rep_summary(result)


def test_the_live_service_gives_a_rep_with_swapped_frames_the_clean_reps_verdict() -> None:
    """Before the guard, live: 14 or more joints flagged on each clip."""
    for name in ("cdc_half_squat_home", "uiprmd_deep_squat_s01"):
        got, want = live_against_clean(name, lambda clean: swapped_sides(clean, 0.1, ("legs", "arms"), seed=1)[0])
        assert got["flagged"] == want["flagged"] == [] and got["tempo"] == pytest.approx(want["tempo"], abs=0.01)


def test_a_reference_recorded_with_swapped_frames_trains_the_clean_trajectory() -> None:
    from controller.commands.train import train_model
    from gwr.params import GWRParams
    clip = load("uiprmd_deep_squat_s02")
    rep = clip.rep_keypoints(1)
    dirty, _ = swapped_sides(rep, 0.15, ("legs", "arms"), seed=3)
    clean_traj = train_model(rep, GWRParams()).reference_poses()
    dirty_traj = train_model(dirty, GWRParams()).reference_poses()
    assert clean_traj.shape == dirty_traj.shape
    assert np.abs(dirty_traj - clean_traj).max() < 1.0, [JOINTS[j] for j in np.unique(
        np.argwhere(np.abs(dirty_traj - clean_traj) >= 1.0)[:, 1])]
