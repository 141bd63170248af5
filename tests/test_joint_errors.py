"""``joint_errors``' path for frames with every joint seen is the general alignment, and a frame's
numbers do not depend on the frames it is scored with.

The live service scores each robot's frame in a batch with other robots' frames and with its own
candidate phases; a frame with every joint seen takes the complex-number path
(``_errors_every_joint_seen``), one with a joint missing the general one (``align``).
"""
from __future__ import annotations

import numpy as np
import pytest

from gwr.body25 import FEET, INDEX
from gwr.feedback import (
    _errors_every_joint_seen,
    aligned_errors,
    joint_errors,
    present_mask,
)
from gwr.params import GWRParams
from sim.dataset import generate

PARAMS = GWRParams()


def _frames(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observed (n, 25, 3) and expected (n, 25, 2) frames of a squat, the observed ones shifted
    (some beyond the clamp), rotated, jittered and with a misplaced foot; and a roll per frame."""
    rng = np.random.default_rng(seed)
    expected = generate("01", "correct")[..., :2]
    expected = expected[rng.integers(0, len(expected), n)]
    observed = generate("03", "arms", jitter_px=1.5, seed=seed)
    observed = observed[rng.integers(0, len(observed), n)].copy()
    observed[..., :2] += rng.normal(0.0, 15.0, (n, 1, 2))  # about a third beyond max_shift_px
    observed[rng.random(n) < 0.3, rng.choice(FEET), :2] += 20.0  # a misplaced foot
    roll = rng.uniform(-0.08, 0.08, n)
    return observed, expected, roll


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_path_for_frames_with_every_joint_seen_is_the_general_alignment(seed: int) -> None:
    observed, expected, roll = _frames(200, seed)
    present = present_mask(observed)
    assert present.all()
    general = aligned_errors(observed, present, expected, PARAMS, roll)
    assert np.allclose(_errors_every_joint_seen(observed, expected, PARAMS.max_shift_px, roll), general,
                       rtol=0.0, atol=1e-9)
    one_roll = aligned_errors(observed, present, expected, PARAMS, 0.03)
    assert np.allclose(_errors_every_joint_seen(observed, expected, PARAMS.max_shift_px, 0.03), one_roll,
                       rtol=0.0, atol=1e-9)
    # the test means something: the frames are far from their expected poses and some are clamped
    assert np.median(general) > 5.0
    feet_shift = np.linalg.norm((observed[:, FEET, :2] - expected[:, FEET]).mean(axis=1), axis=1)
    assert np.count_nonzero(feet_shift > PARAMS.max_shift_px + 5.0) > 20


def test_a_shift_within_the_tolerance_is_undone_and_one_beyond_it_is_not() -> None:
    expected = generate("01", "correct")[::10, :, :2]
    for shift, left in ((PARAMS.max_shift_px - 2.0, 0.0), (PARAMS.max_shift_px + 7.0, 7.0)):
        observed = expected + np.array([shift, 0.0])
        err = joint_errors(observed, expected, PARAMS, roll=0.0)
        assert np.allclose(err, left, atol=1e-9), shift


def test_a_frames_errors_are_the_same_alone_in_a_batch_and_beside_frames_missing_joints() -> None:
    observed, expected, roll = _frames(12, seed=4)
    missing = observed.copy()
    missing[::3, INDEX["LWrist"], 2] = 0.0  # frames 0, 3, 6, 9 miss a wrist
    alone = np.concatenate([joint_errors(missing[i:i + 1], expected[i:i + 1], PARAMS, roll=roll[i:i + 1])
                            for i in range(len(missing))])
    batch = joint_errors(missing, expected, PARAMS, roll=roll)
    assert np.array_equal(alone, batch, equal_nan=True)
    assert np.isnan(batch[::3, INDEX["LWrist"]]).all() and not np.isnan(batch[1::3]).any()
    every_seen = joint_errors(observed[1::3], expected[1::3], PARAMS, roll=roll[1::3])
    assert np.array_equal(batch[1::3], every_seen)
    # one roll for the batch (the offline scorer's) or one per frame give the same numbers
    same_roll = joint_errors(observed, expected, PARAMS, roll=np.full(len(observed), 0.02))
    assert np.array_equal(same_roll, joint_errors(observed, expected, PARAMS, roll=0.02))
