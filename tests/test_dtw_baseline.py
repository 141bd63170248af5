"""The DTW baseline: warping absorbs timing, per-joint errors after it flag what is wrong in the pose."""
from __future__ import annotations

import numpy as np
import pytest

from gwr.body25 import INDEX, JOINTS
from gwr.params import GWRParams
from gwr.poses import resample
from sim.dataset import generate
from sim.dtw_baseline import dtw_score, warping_path

ARMS = {"RElbow", "RWrist", "LElbow", "LWrist"}


def _names(mask: np.ndarray) -> set[str]:
    return {JOINTS[j] for j in np.flatnonzero(mask)}


def _slower(keypoints: np.ndarray, n: int) -> np.ndarray:
    out = resample(keypoints, n)
    out[..., 2] = keypoints[0, :, 2]
    return out


def test_a_slower_correct_rep_is_warped_onto_the_reference_and_nothing_is_flagged():
    reference = generate("01", "correct", jitter_px=1.0, seed=0)
    attempt = _slower(generate("01", "correct", jitter_px=1.0, seed=2), 140)
    score = dtw_score(attempt, reference)
    assert _names(score.flagged) == set()
    assert score.errors.shape == (140, 25) and np.nanmean(score.errors) < 2.5  # the jitter of two draws
    assert score.tempo == pytest.approx(100 / 140, rel=0.1) and not score.too_fast


def test_arms_that_do_not_rise_are_flagged_exactly_at_the_same_length():
    reference = generate("01", "correct", jitter_px=1.0, seed=0)
    score = dtw_score(generate("01", "arms", jitter_px=1.0, seed=2), reference)
    assert _names(score.flagged) == ARMS
    assert np.nanmax(score.errors[:, INDEX["RWrist"]]) > 30.0  # horizontal arms against hanging ones


def test_a_slower_arms_error_drags_the_warping_and_the_arms_stay_the_worst():
    # The arms' mismatch is smallest against the reference's earlier frames (arms still low), so
    # the path lags the descent and the torso is red too: the weakness of warping whole poses.
    reference = generate("01", "correct", jitter_px=1.0, seed=0)
    score = dtw_score(_slower(generate("01", "arms", jitter_px=1.0, seed=2), 140), reference)
    assert ARMS <= _names(score.flagged)
    assert not _names(score.flagged) & {"RAnkle", "LAnkle", "RHeel", "LHeel", "RBigToe", "LBigToe"}
    red = score.red.mean(axis=0)
    assert min(red[INDEX[j]] for j in ARMS) > max(red[j] for j in range(25) if JOINTS[j] not in ARMS)


def test_the_path_runs_from_first_to_last_frame_monotonically():
    reference, attempt = generate("01", "correct"), generate("04", "legs", n_frames=70)
    path = warping_path(attempt, reference)
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (69, 99)
    assert (np.diff(path, axis=0) >= 0).all() and (np.diff(path, axis=0).sum(axis=1) >= 1).all()


def test_the_speed_error_is_too_fast_by_its_tempo_but_no_joint_is_flagged():
    reference = generate("01", "correct", jitter_px=1.0, seed=0)
    score = dtw_score(generate("01", "speed", jitter_px=1.0, seed=2), reference)
    assert score.tempo == pytest.approx(1 / 0.6, rel=0.1) and score.tempo > GWRParams().too_fast_tempo
    assert score.too_fast and not score.flagged.any()  # DTW absorbs timing: what the tempo rule is for


def test_missing_joints_stay_unscored_and_bad_input_is_refused():
    reference = generate("01", "correct")
    attempt = generate("01", "correct", jitter_px=1.0, seed=3)
    attempt[20:30, INDEX["LWrist"]] = 0.0
    score = dtw_score(attempt, reference)
    assert np.isnan(score.errors[20:30, INDEX["LWrist"]]).all() and not score.flagged.any()
    with pytest.raises(ValueError, match="shape"):
        dtw_score(attempt[..., 0], reference)
    with pytest.raises(ValueError, match="no frame with a person"):
        dtw_score(np.zeros_like(attempt), reference)
    with pytest.raises(ValueError, match="flag_fraction"):
        dtw_score(attempt, reference, flag_fraction=0.0)
