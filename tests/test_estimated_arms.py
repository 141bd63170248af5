"""Arms that do not rise, seen by a real pose estimator: the phase must still follow the squat.

The avatars are rendered and MediaPipe reports their keypoints (``coach dataset --estimator
mediapipe``), as the paper ran OpenPose over Blender renders. With the arms hanging, MediaPipe
misplaces the knees by 20-30 px where the hands hang by them, and places the shoulders a few
pixels lower than with the arms raised, so the trunk reads as still bent on the way up. Before
the hips and the knees were weighed apart and each part held the say it earned at the bottom
(:func:`gwr.parts.held_departure`), the phase stayed at the bottom on the way up and the head,
neck, shoulders and hips were flagged along with the arms: per-joint accuracy 0.40-0.44.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from adapters.pose_estimator import mediapipe_available
from controller.cli import main
from gwr.body25 import JOINTS
from sim.experiments import IMPROVED, config, continual_learning
from sim.sources import DatasetObservations

needs_mediapipe = pytest.mark.skipif(not mediapipe_available(), reason="mediapipe ([camera] extra) not installed")
UPPER = {"Nose", "Neck", "RShoulder", "LShoulder", "MidHip", "RHip", "LHip", "REye", "LEye", "REar", "LEar"}
ARMS = {"RElbow", "RWrist", "LElbow", "LWrist"}


@pytest.fixture(scope="module")
def estimated(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("arms") / "ds"
    assert main(["dataset", "--estimator", "mediapipe", "--out", str(out), "--avatars", "01,06",
                 "--executions", "correct,arms", "--views", "centered", "--workers", "2"]) == 0
    return out


@needs_mediapipe
def test_arms_that_do_not_rise_are_flagged_and_the_rest_of_the_body_is_not(estimated):
    """The expert (01) and a new body with its baseline (06): the arms' joints flagged, none of the
    head, trunk or hips (the knees, which MediaPipe misplaces, may be)."""
    obs = DatasetObservations(estimated)
    result = continual_learning(config(IMPROVED), obs)
    table = result["table3"]["avatars"]
    for avatar in ("01", "06"):
        assert table[avatar]["arms"] >= 0.8, (avatar, table[avatar])
        assert table[avatar]["correct"] >= 0.96, (avatar, table[avatar])


@needs_mediapipe
def test_the_arms_execution_flags_the_arms_not_the_head_or_trunk(estimated):
    from sim.experiments import joint_verdicts
    from sim.scoring import judge
    obs = DatasetObservations(estimated)
    model = config(IMPROVED).model().fit(obs.train())
    verdict = judge(model, obs.test("01", "arms", "centered"), flag_fraction=obs.protocol.flag_fraction)
    flagged = {JOINTS[j] for j, f in enumerate(joint_verdicts(verdict.score, model.params_)) if f}
    assert verdict.n_reps == 1 and ARMS <= flagged and not flagged & UPPER, sorted(flagged)
