"""gwr.demonstration: reps found from the standing pose, their agreement, the rep learnt (on keypoints)."""
from __future__ import annotations

import numpy as np
import pytest

from gwr.demonstration import DemonstrationParams, analyse, excursion, find_reps, uniform
from gwr.enrolment import NoRepError
from gwr.rep_spread import at_steps, dtw_path
from sim.dataset import CONFIDENCE
from sim.lifelike import Variant, perform
from sim.video import walk_off
from tests.real_data import load

THREE = Variant("three", lead_in_s=1.0, rest_s=1.0, tail_s=1.0, reps=3, tempo=(1.0, 0.85, 1.15), wobble_px=1.0)
TWO = Variant("two", lead_in_s=1.0, rest_s=1.0, tail_s=1.0, reps=2, wobble_px=1.0)
ONE = Variant("one", rest_s=1.0, tail_s=1.0, reps=1, wobble_px=1.0)


def _spans_match(found, truth, fps: float) -> None:
    """Each found rep covers its true motion, give or take the frames within 10 % of standing."""
    assert len(found) == len(truth)
    for rep, (first, last) in zip(found, truth):
        slack = 0.35 * fps
        assert first - 2 <= rep.start_frame <= first + slack, (rep, first)
        assert last - slack <= rep.end_frame <= last + 2, (rep, last)


def test_three_lifelike_reps_are_found_where_they_are() -> None:
    perf = perform("01", "correct", THREE, seed=1)
    demo = analyse(perf.keypoints, fps=perf.fps)
    _spans_match(demo.reps, perf.reps, perf.fps)
    assert not demo.by_tracker and demo.shallow == []


def test_a_rep_cut_off_by_the_end_of_the_recording_is_no_rep() -> None:
    perf = perform("01", "correct", THREE, seed=1)
    first, last = perf.reps[2]
    cut = perf.keypoints[: (first + last) // 2]  # ends at the bottom of rep 3
    demo = analyse(cut, fps=perf.fps)
    _spans_match(demo.reps, perf.reps[:2], perf.fps)


def test_walking_out_of_view_after_the_reps_is_no_rep() -> None:
    perf = perform("05", "correct", THREE, seed=2)
    walk = perf.camera.project(walk_off(perf.joints[-1], perf.fps))
    walk[..., 2] = np.where(walk[..., 2] > 0, CONFIDENCE, 0.0)
    demo = analyse(np.concatenate([perf.keypoints, walk]), fps=perf.fps)
    _spans_match(demo.reps, perf.reps, perf.fps)
    gone = walk[..., 2].sum(axis=1) == 0
    assert gone.any() and not gone[0]  # the person really walked out of the frame


def test_walking_in_before_standing_is_no_rep() -> None:
    perf = perform("05", "correct", TWO, seed=2)
    walk = perf.camera.project(walk_off(perf.joints[0], perf.fps, direction=-1))[::-1]  # walking in from the left
    walk[..., 2] = np.where(walk[..., 2] > 0, CONFIDENCE, 0.0)
    demo = analyse(np.concatenate([walk, perf.keypoints]), fps=perf.fps)
    offset = len(walk)
    _spans_match(demo.reps, [(a + offset, b + offset) for a, b in perf.reps], perf.fps)


def test_the_standing_pose_is_the_one_held_just_before_the_exercise() -> None:
    # the lifter takes the bar's weight after the first still frames: 8 px of trunk and legs
    clip = load("fitnessscape_back_squat_gym")
    demo = analyse(clip.keypoints, fps=clip.fps)
    assert 12 <= demo.prepared.standing_frame <= clip.reps[0].start
    e = demo.excursion
    assert np.nanmedian(e[15:30]) < 0.1 * max(r.excursion_px for r in demo.reps)
    found = np.array([(r.start_frame, r.end_frame) for r in demo.reps])
    assert np.abs(found - np.array([(r.start, r.end) for r in clip.reps])).max() <= 3


def test_a_movement_less_than_half_as_deep_is_reported_not_counted() -> None:
    two = perform("01", "correct", TWO, seed=1)
    arms = perform("01", "arms", ONE, seed=2)  # the arms are not raised: the legs alone move
    demo = analyse(np.concatenate([two.keypoints, arms.keypoints]), fps=two.fps)
    assert len(demo.reps) == 2
    [(a, b)] = demo.shallow
    first, last = arms.reps[0]
    assert a >= len(two.keypoints) + first - 2 and b <= len(two.keypoints) + last + 2


def test_standing_still_throughout_has_no_rep() -> None:
    perf = perform("01", "correct", Variant("still", lead_in_s=3.0, reps=1, wobble_px=1.0), seed=1)
    standing = perf.keypoints[: perf.reps[0][0]]
    with pytest.raises(NoRepError, match="no complete rep"):
        analyse(standing, fps=perf.fps)


def test_a_recording_without_a_person_says_so() -> None:
    with pytest.raises(ValueError, match="demo.mp4: no frame with a person"):
        analyse(np.zeros((60, 25, 3)), fps=30.0, name="demo.mp4")


def test_reps_of_one_movement_agree_and_the_medoid_is_learnt() -> None:
    perf = perform("04", "correct", THREE, seed=4)
    demo = analyse(perf.keypoints, fps=perf.fps)
    p = DemonstrationParams()
    assert demo.consistency_px is not None and demo.consistency_px < p.warn_px
    assert np.all(demo.spread_px[demo.reference] == 0)
    # the medoid: its mean spread to the others is the least
    training = demo.training("best")
    r = demo.rep
    assert len(training) == r.last_frame - r.first_frame + 1
    assert np.allclose(training[..., :2], perf.keypoints[r.first_frame:r.last_frame + 1, :, :2])


@pytest.mark.parametrize("execution", ["head", "side", "legs"])
def test_a_rep_done_differently_disagrees_beyond_the_refusal_spread(execution: str) -> None:
    two = perform("01", "correct", TWO, seed=1)
    other = perform("01", execution, ONE, seed=2)
    demo = analyse(np.concatenate([two.keypoints, other.keypoints]), fps=two.fps)
    assert len(demo.reps) == 3
    part, px = demo.worst_part()
    assert px > DemonstrationParams().max_px
    assert part == {"head": "head", "side": "arms", "legs": "legs"}[execution] or execution == "legs"
    worst = int(np.argmax(np.nanmax(demo.spread_px, axis=1)))
    assert worst == 2 or demo.reference == 2  # the odd rep is the one far from the others


def test_correct_reps_keep_every_body_part_well_within_the_refusal_spread() -> None:
    perf = perform("08", "correct", THREE, seed=8)
    demo = analyse(perf.keypoints, fps=perf.fps)
    assert max(demo.part_spread_px().values()) < DemonstrationParams().warn_px


def test_a_rep_repeated_exactly_has_no_spread() -> None:
    one = perform("01", "correct", Variant("one", lead_in_s=1.0, tail_s=1.0, wobble_px=1.0), seed=1).keypoints
    demo = analyse(np.concatenate([one, one]), fps=30.0)
    assert len(demo.reps) == 2
    assert demo.consistency_px == pytest.approx(0.0, abs=0.2)  # the smoothing differs at the recording's ends
    consensus, best = demo.training("consensus"), demo.training("best")
    assert consensus.shape == best.shape
    assert np.abs(consensus - best)[..., :2].mean() < 0.5  # the same rep, averaged with itself


def test_dtw_matches_a_slower_copy_frame_for_frame() -> None:
    a = np.array([0.0, 1.0, 2.0, 1.0, 0.0])
    b = np.array([0.0, 1.0, 1.0, 2.0, 2.0, 1.0, 0.0])
    as_disp = lambda x: np.stack([x, np.zeros_like(x)], axis=-1)[:, None, :]  # noqa: E731 - (n, 1, 2)
    path = dtw_path(as_disp(a), as_disp(b))
    assert [tuple(p) for p in path] == [(0, 0), (1, 1), (1, 2), (2, 3), (2, 4), (3, 5), (4, 6)]
    assert np.allclose(at_steps(path, as_disp(b), len(a))[:, 0, 0], a)


def test_dtw_never_matches_the_way_down_with_the_way_up() -> None:
    down_up = np.array([0.0, 1.0, 2.0, 3.0, 2.0, 1.0, 0.0])
    slow_down = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 1.5, 0.0])
    disp = lambda x: np.stack([x, np.zeros_like(x)], axis=-1)[:, None, :]  # noqa: E731
    path = dtw_path(disp(down_up), disp(slow_down))
    peak_a, peak_b = 3, 6
    for i, j in path:
        assert (i <= peak_a) == (j <= peak_b) or (i == peak_a or j == peak_b)


def test_uneven_stamps_are_resampled_to_one_pose_per_frame() -> None:
    poses = np.ones((3, 25, 3))
    poses[:, :, 0] = np.array([0.0, 10.0, 40.0])[:, None]
    poses[2, 5, 2] = 0.0  # joint 5 unseen in the last frame
    out = uniform(poses, np.array([0.0, 0.1, 0.4]), fps=10.0)
    assert out.shape == (5, 25, 3)
    assert np.allclose(out[:, 0, 0], [0.0, 10.0, 20.0, 30.0, 40.0]) and (out[:, 0, 2] == 1).all()
    assert (out[:2, 5, 2] == 1).all() and (out[2:, 5] == 0).all()  # not interpolated towards an unseen joint
    gap = uniform(poses, np.array([0.0, 0.1, 0.4]), fps=10.0, max_gap_s=0.2)
    assert (gap[2:4, 0] == 0).all() and gap[1, 0, 0] == 10.0  # the 0.3 s gap is not bridged


def test_the_excursion_of_the_standing_pose_itself_is_zero() -> None:
    perf = perform("01", "correct", ONE, seed=1)
    standing = perf.keypoints[0]
    assert excursion(standing[None], standing)[0] == pytest.approx(0.0)
    e = excursion(perf.keypoints, standing)
    first, last = perf.reps[0]
    assert np.argmax(e) in range(first, last + 1)


def test_the_levels_come_from_the_deepest_complete_excursion() -> None:
    # an excursion cut off at the end, deeper than the complete ones, sets no level
    e = np.concatenate([np.zeros(10), np.full(10, 10.0), np.zeros(10), np.full(10, 10.0), np.zeros(10),
                        np.full(10, 40.0)])
    reps, shallow = find_reps(e, np.arange(len(e)) / 30.0, 200.0, DemonstrationParams())
    assert [(r.start_frame, r.end_frame) for r in reps] == [(9, 20), (29, 40)] and shallow == []


def test_bad_parameters_are_named() -> None:
    with pytest.raises(ValueError, match="warn_px=30"):
        DemonstrationParams(warn_px=30.0).check()
    with pytest.raises(ValueError, match="standing_share"):
        DemonstrationParams(standing_share=1.5).check()
