"""A person who stands as the expert's mirror image (turned the other way, a mirrored video) follows
the mirror image of the trajectory (``gwr.scoring.score_performance``, ``coach feedback``).

No clip is mirrored: the mirrored videos, the one-sided error and the lean are DERIVED from the
real clips (:func:`tests.real_data.mirrored_video`, :func:`tests.real_data.arm_lower`). Measured,
against rep 1 unmirrored: the mirrored rep 1 flagged 25 joints (CDC home), found no rep (gym) and
flagged 6 (UI-PRMD s01); along the mirror image, 0 joints and 1 rep each.
"""
from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from controller.commands.train import train_model
from gwr.body25 import INDEX, JOINTS, MIRROR
from gwr.params import GWRParams
from gwr.poses import mirror_image
from gwr.positioning import body_axis_x
from gwr.scoring import SequenceScore
from gwr.subnode import SubnodeGWR
from sim.dataset import EXECUTIONS, generate
from tests.real_data import arm_lower, load, mirrored_video
from tests.real_targets import LEAD_IN, MAX_FLAGGED, feedback

CLIPS = ("cdc_half_squat_home", "fitnessscape_back_squat_gym", "uiprmd_deep_squat_s01")
ARM = 20.0  # px lower at the bottom: flags the arm on its own


@cache
def rep1_model(clip: str) -> SubnodeGWR:
    return train_model(load(clip).rep_keypoints(1), GWRParams())


def scored(clip: str, keypoints: np.ndarray, *, mirror: bool = True) -> SequenceScore:
    return rep1_model(clip).score(keypoints, stamps=np.arange(len(keypoints)) / load(clip).fps, mirror=mirror)


def swapped(names: list[str]) -> list[str]:
    return sorted(JOINTS[MIRROR[INDEX[n]]] for n in names)


def test_the_mirror_image_swaps_left_and_right_about_the_body_axis_and_keeps_missing_joints() -> None:
    poses = load("cdc_half_squat_home").rep_keypoints(1)[:5].copy()
    poses[2, INDEX["LWrist"]] = 0.0
    out = mirror_image(poses)
    axis = body_axis_x(poses[0])
    assert body_axis_x(out[0]) == pytest.approx(axis)
    assert out[0, INDEX["RWrist"], 0] == pytest.approx(2 * axis - poses[0, INDEX["LWrist"], 0])
    np.testing.assert_array_equal(out[..., 1:], poses[:, list(MIRROR), 1:])
    assert (out[2, INDEX["RWrist"]] == 0).all()
    np.testing.assert_allclose(mirror_image(out), poses)


@pytest.mark.parametrize("clip", CLIPS)
def test_a_mirrored_video_of_the_own_rep_follows_the_mirror_image_and_flags_nothing(clip: str) -> None:
    score = scored(clip, mirrored_video(load(clip).rep_keypoints(1, lead_in=LEAD_IN)))
    assert score.mirrored and len(score.reps) == 1 and len(score.flagged) <= MAX_FLAGGED, score.flagged


@pytest.mark.parametrize("clip", CLIPS)
def test_without_the_mirror_image_the_mirrored_rep_is_judged_wrong(clip: str) -> None:
    score = scored(clip, mirrored_video(load(clip).rep_keypoints(1, lead_in=LEAD_IN)), mirror=False)
    assert not score.reps or len(score.flagged) > MAX_FLAGGED


@pytest.mark.parametrize("clip", CLIPS)
@pytest.mark.parametrize("rep", [1, 2])
def test_an_unmirrored_rep_follows_the_trajectory_as_before(clip: str, rep: int) -> None:
    attempt = load(clip).rep_keypoints(rep, lead_in=LEAD_IN)
    score, before = scored(clip, attempt), scored(clip, attempt, mirror=False)
    assert not score.mirrored and score.flagged == before.flagged
    np.testing.assert_array_equal(score.errors, before.errors)


@pytest.mark.parametrize("clip", CLIPS)
@pytest.mark.parametrize("side", ["L", "R"])
def test_a_one_sided_error_in_a_mirrored_video_is_flagged_on_the_side_seen(clip: str, side: str) -> None:
    attempt = arm_lower(load(clip).rep_keypoints(1, lead_in=LEAD_IN), ARM, side)
    plain, mirrored = scored(clip, attempt), scored(clip, mirrored_video(attempt))
    assert plain.flagged == [f"{side}Elbow", f"{side}Wrist"] and not plain.mirrored
    assert mirrored.mirrored and sorted(mirrored.flagged) == swapped(plain.flagged)


def test_the_avatars_facing_the_camera_never_follow_the_mirror_image() -> None:
    model = train_model(generate("01", "correct", jitter_px=1.0, seed=1), GWRParams())
    for avatar in ("01", "04", "08"):
        for execution in EXECUTIONS:
            for view in ("centered", "rotated"):
                kp = generate(avatar, execution, view, jitter_px=1.0, seed=2)
                assert not model.score(kp).mirrored, (avatar, execution, view)


def test_coach_feedback_reports_that_it_followed_the_mirror_image() -> None:
    clip = load("uiprmd_deep_squat_s01")
    reference, attempt = clip.rep_keypoints(1), clip.rep_keypoints(1, lead_in=LEAD_IN)
    mirrored, plain = feedback(reference, mirrored_video(attempt)), feedback(reference, attempt)
    assert mirrored["mirrored"] is True and mirrored["flagged"] == [] and len(mirrored["reps"]) == 1
    assert plain["mirrored"] is False
