"""OpenPose JSON written at a video's own resolution is fitted into the coach's frame
(adapters.coach_frame), and `coach feedback` on it judges as on keypoints of the coach's frame."""
from __future__ import annotations

import numpy as np
import pytest

from adapters.coach_frame import fit_keypoints, read_keypoints, source_size
from adapters.openpose import write_sequence
from tests.real_data import load
from tests.real_targets import LEAD_IN, feedback


def _at(keypoints: np.ndarray, factor: float) -> np.ndarray:
    """Keypoints as a video ``factor`` times the coach's resolution has them."""
    out = keypoints.copy()
    out[..., :2] *= factor
    return out


def test_keypoints_inside_the_coach_frame_are_left_as_they_are() -> None:
    kp = load("uiprmd_deep_squat_s01").keypoints
    assert source_size(kp) == (480, 320)
    fitted, factor = fit_keypoints(kp)
    assert factor == 1.0 and fitted is kp


@pytest.mark.parametrize(("factor", "size"), [(2.25, (1024, 768)), (4.0, (2560, 1440)), (1.5, (640, 480))])
def test_keypoints_beyond_it_are_taken_as_the_smallest_video_holding_them(factor: float, size: tuple) -> None:
    kp = _at(load("uiprmd_deep_squat_s01").keypoints, factor)
    assert source_size(kp) == size
    fitted, scale = fit_keypoints(kp)
    assert scale == pytest.approx(min(480 / size[0], 320 / size[1]))
    seen = fitted[..., 2] > 0
    assert fitted[..., 0][seen].max() <= 480 and fitted[..., 1][seen].max() <= 320
    assert fitted[..., :2][seen].min() >= 0
    # the same camera's other recording gets the same factor; unseen joints stay 0, 0, 0
    other = _at(load("uiprmd_deep_squat_s02").keypoints, factor)
    other[5, 3] = 0.0
    fitted_other, other_scale = fit_keypoints(other)
    assert other_scale == scale and (fitted_other[5, 3] == 0.0).all()


def test_a_portrait_phone_video_is_taken_as_portrait() -> None:
    kp = load("uiprmd_deep_squat_s01").keypoints.copy()
    kp[..., 1] *= 5.0  # a person some 1,200 px tall, upright in a 3:4 phone video
    kp[..., 0] *= 1.5
    assert source_size(kp) == (1080, 1440)


def test_read_keypoints_fits_an_openpose_folder(tmp_path) -> None:
    kp = _at(load("uiprmd_deep_squat_s01").keypoints, 2.25)
    write_sequence(tmp_path / "native", kp)
    fitted = read_keypoints(tmp_path / "native")
    assert np.allclose(fitted, fit_keypoints(kp)[0], atol=0.01)  # written with 2 decimals


@pytest.mark.parametrize("name", ["fitnessscape_back_squat_gym", "uiprmd_deep_squat_s01"])
def test_coach_feedback_on_openpose_json_at_a_videos_own_resolution_judges_as_in_the_coach_frame(name: str) -> None:
    """Reference and attempt both written at a 1080p-like video's resolution (a person 2.25 times as
    tall): the person's own rep and next rep flag what they flag in the coach's frame."""
    clip = load(name)
    for rep in (1, 2):
        attempt = clip.rep_keypoints(rep, lead_in=LEAD_IN)
        here = feedback(clip.rep_keypoints(1), attempt)
        native = feedback(_at(clip.rep_keypoints(1), 2.25), _at(attempt, 2.25))
        assert len(native["reps"]) == 1 and len(native["flagged"]) <= max(1, len(here["flagged"])), native["flagged"]
        assert native["reps"][0]["tempo"] == pytest.approx(here["reps"][0]["tempo"], abs=0.05)
