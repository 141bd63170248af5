"""A person deeper than the trajectory's bottom is compared with the bottom continued (gwr.depth),
a little deeper only, and an arm held differently there is still an error."""
from __future__ import annotations

import numpy as np
import pytest

from gwr.body25 import FEET, INDEX
from gwr.depth import DEEPER_SHARE, Bottom
from gwr.feedback import joint_errors
from gwr.params import GWRParams
from gwr.scoring import frame_errors
from sim.dataset import generate

PARAMS = GWRParams()
DROP = 40.0
ARMS = [INDEX[n] for n in ("RElbow", "RWrist", "LElbow", "LWrist")]


def _moves() -> np.ndarray:
    """Each joint's move (25, 2) per px of hip drop: the feet still, the upper body folding."""
    v = np.zeros((25, 2))
    v[:, 1] = 1.0
    v[[INDEX[n] for n in ("Neck", "RShoulder", "LShoulder", "Nose")], 1] = 1.7
    v[ARMS] = [0.1, 2.4]
    v[[INDEX["RKnee"], INDEX["LKnee"]]] = [0.2, 0.1]
    v[list(FEET)] = 0.0
    return v


def _trajectory(moves: np.ndarray) -> np.ndarray:
    standing = generate("01", "correct")[0, :, :2]
    depth = DROP * np.sin(np.linspace(0.0, np.pi, 41))
    return standing + depth[:, None, None] * moves


def _frame(trajectory: np.ndarray, moves: np.ndarray, depth: float) -> np.ndarray:
    pose = trajectory[0] + depth * moves
    return np.concatenate((pose, np.ones((25, 1))), axis=-1)[None]


def test_the_bottom_is_continued_the_way_the_trajectory_reaches_it() -> None:
    moves = _moves()
    trajectory = _trajectory(moves)
    bottom = Bottom(trajectory)
    assert np.allclose(bottom.slope, moves, atol=1e-9)
    assert bottom.extra(_frame(trajectory, moves, DROP - 5.0))[0] == 0.0  # not deeper: as it was
    assert bottom.extra(_frame(trajectory, moves, DROP + 5.0))[0] == pytest.approx(5.0)
    # far deeper: continued DEEPER_SHARE of the hips' drop, the rest shows
    assert bottom.extra(_frame(trajectory, moves, 2 * DROP))[0] == pytest.approx(DEEPER_SHARE * DROP)


def test_a_trajectory_whose_hips_stay_has_no_bottom_to_continue() -> None:
    moves = np.zeros((25, 2))
    moves[ARMS, 1] = -3.0  # the arms rise, the hips stay
    trajectory = _trajectory(moves)
    assert Bottom(trajectory).extra(_frame(trajectory, moves, DROP + 5.0))[0] == 0.0


@pytest.mark.parametrize("extra", [4.0, 8.0])
def test_a_little_deeper_is_no_error_and_an_arm_held_off_there_still_is(extra: float) -> None:
    moves = _moves()
    trajectory = _trajectory(moves)
    deeper = _frame(trajectory, moves, DROP + extra)
    peak = np.array([(len(trajectory) - 1) / 2])
    plain = joint_errors(deeper, trajectory[len(trajectory) // 2][None], PARAMS, roll=0.0)[0]
    assert plain[ARMS].min() > PARAMS.d_pose_px  # against the plain bottom: red arms for going deeper
    errors = frame_errors(deeper, trajectory, peak, PARAMS, 0.0, 1.0)[0]
    assert np.nanmax(errors) < 0.5
    off = deeper.copy()
    off[0, ARMS, 1] += 2 * PARAMS.d_pose_px  # the arms sinking 10 px at that depth
    errors = frame_errors(off, trajectory, peak, PARAMS, 0.0, 1.0)[0]
    assert np.allclose(errors[ARMS], 2 * PARAMS.d_pose_px, atol=0.5)
