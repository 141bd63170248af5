"""The feedback on the UI-PRMD subjects it was not tuned on (subjects 4-10, added after the
product's figures on subjects 1-3 were set): the targets that hold on every one of them stay held.

Each subject's rep 1 is the reference (``coach feedback --reference``), as in
``tests/test_real_recordings.py`` for subjects 1-3; ``bench/bench_real_subjects.py`` measures all
ten subjects, with the targets that do not hold (an "incorrect" squat whose fault is not the
torso or the hips), which are left out here and said why.
"""
from __future__ import annotations

import numpy as np
import pytest

from gwr.body25 import JOINTS
from tests import real_targets
from tests.real_data import every_other_frame, load, turned_back
from tests.real_targets import FASTER_TEMPO, LEAD_IN, MAX_FLAGGED, TORSO_OR_HIPS, feedback

NEW_SUBJECTS = list(real_targets.MOCAP_NEW)


def _id(name: str) -> str:
    return name.rsplit("_", 1)[1]


@pytest.mark.parametrize("name", NEW_SUBJECTS, ids=_id)
def test_a_new_subjects_own_rep_after_a_lead_in_flags_at_most_one_joint(name: str) -> None:
    result = real_targets.check_own_rep_after_lead_in(name)
    assert result.passed, result.detail
    [rep] = result.data["reps"]
    assert rep["tempo"] == pytest.approx(1.0, abs=0.05) and rep["too_fast"] is False, result.detail


@pytest.mark.parametrize("name", NEW_SUBJECTS, ids=_id)
def test_a_new_subjects_rep_twice_as_fast_is_reported_faster(name: str) -> None:
    """Rep 1 at twice its speed (DERIVED: every other frame) after the same 10 standing frames."""
    clip = load(name)
    attempt = clip.rep_keypoints(1, lead_in=LEAD_IN)
    result = feedback(clip.rep_keypoints(1), np.concatenate([attempt[:LEAD_IN], every_other_frame(attempt[LEAD_IN:])]))
    [rep] = result["reps"]
    assert rep["too_fast"] is True and rep["tempo"] >= FASTER_TEMPO, real_targets._rep_summary(result)
    assert rep["tempo"] == pytest.approx(2.0, rel=0.05), real_targets._rep_summary(result)


@pytest.mark.parametrize("name", NEW_SUBJECTS, ids=_id)
def test_a_new_subjects_three_rep_recording_gives_three_reps_and_two_after_the_reference(name: str) -> None:
    result = real_targets.check_three_rep_recording(name)
    assert result.passed, result.detail
    for found, expected in zip(result.data["found"], result.data["expected"]):
        for (start, end), (a, b) in zip(found, expected):
            assert a <= start <= a + 0.15 * (b - a + 1) and b - 0.15 * (b - a + 1) <= end <= b + 2, result.detail


# s06's reps 2 and 3 go 5 px (about 5 cm) deeper than its rep 1: at the bottom the whole upper body
# sat below the trajectory's deepest step, the hands twice as far as the hips (folding forward, seen
# from the front), and 3-4 arm joints were flagged. The bottom is now continued the way the
# trajectory reaches it (gwr.depth.Bottom): 0 joints flagged, as for the other subjects.
@pytest.mark.parametrize("name", NEW_SUBJECTS, ids=_id)
def test_a_new_subjects_next_rep_flags_at_most_one_joint(name: str) -> None:
    result = real_targets.check_next_rep_after_lead_in(name)
    assert result.passed, result.detail
    [rep] = result.data["reps"]
    assert rep["too_fast"] is False and len(result.data["flagged"]) <= MAX_FLAGGED


FEET = [JOINTS.index(n) for n in ("RAnkle", "LAnkle", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")]
ARMS = ("RElbow", "RWrist", "LElbow", "LWrist")


def _hips_over_feet(keypoints: np.ndarray) -> np.ndarray:
    return keypoints[:, JOINTS.index("MidHip"), 1] - keypoints[:, FEET, 1].mean(axis=1)


@pytest.mark.parametrize("rep", [2, 3])
@pytest.mark.parametrize("move", [(10.0, 0.0), (0.0, 10.0)], ids=["out", "down"])
def test_an_arm_error_at_the_bottom_of_a_deeper_squat_is_still_flagged(rep: int, move: tuple[float, float]) -> None:
    """DERIVED: s06's deeper rep with the elbows and wrists 10 px off (twice ``d_pose``) only in the
    frames where the hips are deeper than rep 1's deepest: going deeper pardons no arm error."""
    clip = load("uiprmd_deep_squat_s06")
    reference, attempt = clip.rep_keypoints(1), clip.rep_keypoints(rep, lead_in=LEAD_IN)
    deeper = _hips_over_feet(attempt) > _hips_over_feet(reference).max()
    assert deeper.sum() >= 0.15 * (len(attempt) - LEAD_IN)
    assert feedback(reference, attempt)["flagged"] == []
    for j in ARMS:
        attempt[deeper, JOINTS.index(j), :2] += move
    assert set(feedback(reference, attempt)["flagged"]) == set(ARMS)


@pytest.mark.parametrize("rep", [2, 3])
def test_live_a_deeper_next_rep_flags_no_arms_and_an_arm_error_there_still_is(rep: int) -> None:
    """The live service, after 2 s of standing (DERIVED: the first frame held, so the wobble is
    measured and the red thresholds are ``d_pose`` itself, not the ``max_noise_px`` cap a 10-frame
    lead-in leaves them at): s06's deeper rep flags no joint (before: 1-2 wrists), and with the
    elbows and wrists 15 px lower in its deeper frames, all four (the live thresholds of the arms
    are 9-11 px here: the wobble of the causal filter's frames; offline, 10 px is flagged)."""
    from controller.commands.train import train_model
    from gwr.params import GWRParams
    from tests.test_real_live import live_reps
    clip = load("uiprmd_deep_squat_s06")
    model = train_model(clip.rep_keypoints(1), GWRParams())
    attempt = clip.rep_keypoints(rep, lead_in=LEAD_IN, tail=LEAD_IN)
    attempt = np.concatenate([np.repeat(attempt[:1], 60, axis=0), attempt])
    (done,) = live_reps(model, attempt)
    assert done["flagged"] == [] and done["too_fast"] is False, done["flagged"]
    deeper = _hips_over_feet(attempt) > _hips_over_feet(clip.rep_keypoints(1)).max()
    for j in ARMS:
        attempt[deeper, JOINTS.index(j), 1] += 15.0
    (done,) = live_reps(model, attempt)
    assert set(done["flagged"]) == set(ARMS), done["flagged"]


@pytest.mark.parametrize("rep", [2, 3])
def test_live_the_tablet_shows_a_deeper_reps_arms_green_and_an_arm_error_there_red(rep: int) -> None:
    """The per-frame verdict the tablet draws judges a deeper frame as the rep verdict does
    (:func:`gwr.depth.deeper_errors` in :mod:`gwr.rounds`): s06's deeper frames had an arm red in
    10 of their 12-13 frames; with the elbows and wrists 15 px lower there, 11-12 still are."""
    from controller.commands.train import train_model
    from gwr.params import GWRParams
    from tests.test_real_live import live_session
    clip = load("uiprmd_deep_squat_s06")
    model = train_model(clip.rep_keypoints(1), GWRParams())
    attempt = clip.rep_keypoints(rep, lead_in=LEAD_IN, tail=LEAD_IN)
    attempt = np.concatenate([np.repeat(attempt[:1], 60, axis=0), attempt])
    deeper = _hips_over_feet(attempt) > _hips_over_feet(clip.rep_keypoints(1)).max()
    arms = [JOINTS.index(j) for j in ARMS]
    for lower_px in (0.0, 15.0):
        moved = attempt.copy()
        moved[np.ix_(deeper, arms, [1])] += lower_px
        _, feedback = live_session(model, moved)
        red = np.array([[f["joint_red"][j] for j in arms] for f in feedback]).any(axis=1)[deeper]
        assert (red.sum() == 0) if lower_px == 0.0 else (red.mean() >= 0.8), (lower_px, red)


# An "incorrect" squat that stays shallow (hip drop under half the correct one's) turns back before
# the trajectory's deepest step: a rep not deep enough (gwr.reps: RepSpan.depth), judged against the
# trajectory's bottom (subjects 7 and 10's rep 1; before, "no complete rep found" and nothing scored).
# Subject 8's incorrect rep 1 differs from their correct squats only at the knees (as deep, the same
# lean; the knees 1.08 against 1.28 ankle widths apart): its torso and hips stay within 3 px of the
# correct squat's, and the right knee is flagged (below), not the torso; left out here.
INCORRECT_REPS = [(n, r) for n in NEW_SUBJECTS for r in (1, 2) if (n, r) != ("uiprmd_deep_squat_s08", 1)]


@pytest.mark.parametrize("name,rep", INCORRECT_REPS, ids=[f"{_id(n)} incorrect rep {r}" for n, r in INCORRECT_REPS])
def test_a_new_subjects_incorrect_squat_flags_the_torso_or_the_hips(name: str, rep: int) -> None:
    """The subject's "incorrect" rep (10 standing frames before, up to 10 after) against their
    correct rep 1: one rep, and the torso or the hips flagged."""
    bad = load(f"{name}_incorrect")
    tail = min(LEAD_IN, len(bad.keypoints) - 1 - bad.rep(rep).end)
    result = feedback(load(name).rep_keypoints(1), bad.rep_keypoints(rep, lead_in=LEAD_IN, tail=tail))
    assert len(result["reps"]) == 1, real_targets._rep_summary(result)
    assert set(TORSO_OR_HIPS) & set(result["flagged"]), result["flagged"]


def test_subject_8s_knees_in_squat_flags_a_knee() -> None:
    bad = load("uiprmd_deep_squat_s08_incorrect")
    result = feedback(load("uiprmd_deep_squat_s08").rep_keypoints(1), bad.rep_keypoints(1, lead_in=LEAD_IN, tail=LEAD_IN))
    assert len(result["reps"]) == 1 and {"RKnee", "LKnee"} & set(result["flagged"]), result["flagged"]


def test_the_derived_shallow_rep_is_the_persons_own_poses_turned_back_at_that_depth() -> None:
    clip = load(NEW_SUBJECTS[0])
    rep = clip.rep_keypoints(1, lead_in=LEAD_IN)
    half = turned_back(rep, 0.5, LEAD_IN)
    turn = (len(half) - 1) // 2  # the frames: down to the turn, back up, standing again
    assert np.array_equal(half[:turn + 1], rep[:turn + 1]) and np.array_equal(half[turn + 1:-LEAD_IN], rep[LEAD_IN:turn][::-1])
    drop = half[:, JOINTS.index("MidHip"), 1] - np.median(rep[:LEAD_IN, JOINTS.index("MidHip"), 1])
    deepest = rep[:, JOINTS.index("MidHip"), 1].max() - np.median(rep[:LEAD_IN, JOINTS.index("MidHip"), 1])
    assert 0.5 * deepest <= drop.max() < 0.6 * deepest


# A squat that turns back at half the reference's depth (DERIVED: the person's own rep 1 followed
# down to half its depth and back up) is a rep not deep enough, with the hips flagged: judged against
# the trajectory's bottom (gwr.phase.PhaseReference.deepened). Before, a broken-off rep: no rep and
# nothing flagged, offline and live (bench/bench_real_subjects.py, target f).
@pytest.mark.parametrize("name", NEW_SUBJECTS, ids=_id)
def test_a_squat_turned_back_at_half_depth_is_a_rep_with_the_hips_flagged(name: str) -> None:
    clip = load(name)
    result = feedback(clip.rep_keypoints(1), turned_back(clip.rep_keypoints(1, lead_in=LEAD_IN), 0.5, LEAD_IN))
    assert len(result["reps"]) == 1, real_targets._rep_summary(result)
    assert {"MidHip", "RHip", "LHip"} & set(result["flagged"]), result["flagged"]
    (rep,) = result["reps"]
    assert rep["depth"] < 1.0 and rep["dominant_issue"] == "legs" and rep["too_fast"] is False
    assert 0.7 <= rep["tempo"] <= 1.15, rep["tempo"]  # its own speed: timed on the way down


@pytest.mark.parametrize("name", ["uiprmd_deep_squat_s01", "uiprmd_deep_squat_s07", "cdc_half_squat_home"])
def test_live_a_half_squat_gets_a_verdict_and_a_fast_one_is_too_fast(name: str) -> None:
    """The live service: a rep_done not deep enough, the legs its dominant issue (before: no rep_done,
    Pepper said nothing); the same half squat at twice the speed reads faster (a shallow rep is
    timed on its few frames down: at 2x, 1.2-1.9, not always past ``too_fast``)."""
    from controller.commands.train import train_model
    from gwr.params import GWRParams
    from tests.test_real_live import live_reps
    clip = load(name)
    model = train_model(clip.rep_keypoints(1), GWRParams())
    half = turned_back(clip.rep_keypoints(1, lead_in=LEAD_IN), 0.5, LEAD_IN)
    standing = np.repeat(half[-1:], 10, axis=0)
    (rep,) = live_reps(model, np.concatenate([half, standing]))
    assert rep["depth"] < 1.0 and rep["dominant_issue"] == "legs" and {"MidHip", "RHip", "LHip"} & set(rep["flagged"])
    assert 0.7 <= rep["tempo"] <= 1.15 and rep["too_fast"] is False, rep["tempo"]
    lead, fast = half[:LEAD_IN], every_other_frame(half[LEAD_IN:])
    (quick,) = live_reps(model, np.concatenate([lead, fast, standing]))
    assert quick["depth"] < 1.0 and quick["tempo"] >= 1.3 * rep["tempo"], (quick["tempo"], rep["tempo"])
