"""gwr.enrolment: the baseline's own standing and the holds of its path (hand-computed and real clips)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.commands.train import train_model
from gwr.enrolment import own_standing, spread_holds
from gwr.feedback import body_scale
from gwr.params import GWRParams
from gwr.phase import Alignment, PhaseReference, align
from gwr.scoring import Prepared, check_performance, prepare
from tests.real_data import load
from tests.real_targets import LEAD_IN, MOCAP_S01, MOCAP_S02

PATH = np.array([0.0, 0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 2.0, 3.0, 4.0, 4.0])


def poses_moving_in_the_hold(px: float) -> np.ndarray:
    """Poses (11, 25, 2): still except a joint that moves ``px`` over the hold at step 2 (frames 4-7)."""
    poses = np.zeros((len(PATH), 25, 2))
    poses[4:8, 0, 0] = np.linspace(0.0, px, 4)
    poses[8:, 0, 0] = px
    return poses


def test_a_hold_the_person_moves_on_in_is_spread_over_the_steps_either_side() -> None:
    spread = spread_holds(PATH, poses_moving_in_the_hold(12.0), hold_px=10.0)
    # step 2 at the hold's middle, frame 5.5; frames 4-7 on the lines to (3, 1) and (8, 3)
    expected = PATH.copy()
    expected[4:8] = [1.4, 1.8, 2.2, 2.6]
    np.testing.assert_allclose(spread, expected, atol=1e-6)
    assert np.all(np.diff(spread) > 0)


def test_a_hold_the_person_stays_in_and_the_standing_at_the_ends_are_kept() -> None:
    kept = spread_holds(PATH, poses_moving_in_the_hold(8.0), hold_px=10.0)
    np.testing.assert_allclose(kept, PATH, atol=1e-6)
    assert np.all(np.diff(kept) > 0)  # strictly increasing, for the steps' look-up


@pytest.fixture(scope="module")
def subject_2_on_subject_1() -> tuple[Prepared, Alignment]:
    """Subject 2's rep 1 after its lead-in, prepared and aligned to subject 1's trajectory as
    ``learn_user`` first does (standing: the frames most like subject 1's standing)."""
    model = train_model(load(MOCAP_S01).rep_keypoints(1), GWRParams())
    parent = model.reference_poses()
    rec = prepare(check_performance(load(MOCAP_S02).rep_keypoints(1, lead_in=LEAD_IN)), None, 30.0,
                  standing_like=parent[0], params=model.params_)
    return rec, align(PhaseReference(parent), rec.keypoints, rec.standing, rec.times,
                      body_scale(rec.standing, parent[0], model.params_))


def test_the_baseline_standing_is_the_persons_own_not_the_frame_most_like_another_body(
        subject_2_on_subject_1: tuple[Prepared, Alignment]) -> None:
    """Subject 2's frames most like subject 1's standing are mid-descent (frame 17 on main); their own
    standing is their still frames before the rep, in the 10-frame lead-in."""
    rec, alignment = subject_2_on_subject_1
    [rep] = alignment.reps
    frame, pose = own_standing(alignment, rep, rec.keypoints, rec.times, rec.usable)
    assert frame < LEAD_IN
    np.testing.assert_allclose(pose[:, :2], np.median(rec.keypoints[:6, :, :2], axis=0), atol=1.0)


@pytest.mark.parametrize("start", [3, 0])
def test_no_still_frames_before_the_rep_gives_no_standing(subject_2_on_subject_1: tuple[Prepared, Alignment],
                                                           start: int) -> None:
    rec, alignment = subject_2_on_subject_1
    rep = replace(alignment.reps[0], start_frame=start)  # a rep from the first frames: nothing before it
    assert own_standing(alignment, rep, rec.keypoints, rec.times, rec.usable) is None
