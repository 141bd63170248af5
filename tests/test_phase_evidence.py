"""The phase tracker's evidence where an estimator gets a body part wrong (:mod:`gwr.parts`).

Each part weighs by how far it moved from standing, held at the furthest it reached
(:func:`gwr.parts.held_departure`); a joint the person's standing pose lacks is measured in no
frame; a standing pose read at the trajectory's end between reps starts no rep.
"""
from __future__ import annotations

import numpy as np
import pytest

from gwr.body25 import INDEX
from gwr.parts import JOINT, PartObserver, frame_intervals, held_departure
from gwr.phase import PhaseParams, PhaseReference, align
from gwr.reps import RepCounter
from gwr.subnode import SubnodeGWR
from sim.dataset import generate
from sim.lifelike import VARIANTS, perform

EXPERT = "01"


def test_a_held_departure_is_the_furthest_reached_falling_back_at_most_the_rate() -> None:
    rng = np.random.default_rng(3)
    departure = rng.uniform(0.0, 1.0, (60, 5))
    stamps = np.cumsum(rng.uniform(0.01, 0.12, 60))
    stamps[20] = stamps[19]  # a repeated stamp and a gap: one frame at the trajectory's rate
    stamps[40:] += 3.0
    dt = frame_intervals(stamps, 30.0, 1.0)
    assert dt[0] == 0.0 and dt[20] == dt[40] == pytest.approx(1.0 / 30.0)
    held = held_departure(departure, dt, 0.5)
    h = departure[0]
    expected = [h]
    for i in range(1, len(departure)):
        h = np.maximum(departure[i], h - 0.5 * dt[i])
        expected.append(h)
    assert np.allclose(held, expected, rtol=0, atol=1e-12)
    assert (held >= departure).all() and (held > departure).any()


def test_a_joint_the_standing_pose_lacks_is_measured_in_no_frame_and_the_phase_holds() -> None:
    """Before, it was measured from the image's corner: its part read as far from standing in
    every frame (UI-PRMD subject 5's origin without its left wrist: 75 px, the arms' whole range)."""
    ref = PhaseReference(generate(EXPERT, "correct")[..., :2])
    perf = perform(EXPERT, "correct", VARIANTS["three_reps"], seed=2)
    kp = perf.keypoints
    standing = kp[0].copy()
    lacking = standing.copy()
    lacking[INDEX["LWrist"]] = 0.0
    disp, seen, _ = PartObserver(lacking, 1.0, ref.part_range).displacements(kp)
    row = int(np.flatnonzero(JOINT == INDEX["LWrist"])[0])
    assert not seen[:, row].any() and (disp[:, row] == 0).all()
    full = align(ref, kp, standing, perf.stamps)
    part = align(ref, kp, lacking, perf.stamps)
    assert len(part.reps) == len(full.reps) == 3
    for a, b in zip(part.reps, full.reps):
        assert abs(a.start_frame - b.start_frame) <= 2 and abs(a.end_frame - b.end_frame) <= 2
        inside = slice(b.start_frame, b.end_frame + 1)
        assert np.abs(part.phase[inside] - full.phase[inside]).max() <= 2.0


def test_a_standing_pose_read_at_the_trajectorys_end_between_reps_starts_no_rep() -> None:
    """Standing between reps, the live phase may sit at the trajectory's last step (standing too);
    the next rep's frames start where it leaves standing, not where the phase first left the start."""
    ref = PhaseReference(generate(EXPERT, "correct")[..., :2])
    down_up = list(np.linspace(0.0, ref.n_steps - 1, 40))
    rest = [ref.leave_step + 1.0] * 2 + [ref.n_steps - 1.0] * 10
    again = list(np.linspace(ref.start_step + 2.0, ref.n_steps - 1, 35))  # from the end straight into a rep
    phases = down_up + rest + again
    counter = RepCounter(ref)
    for i, p in enumerate(phases):
        counter.update(float(p), i / 30.0, i)
    assert counter.reps == 2
    second = counter.spans[1]
    assert second.start_frame >= len(down_up) + len(rest), second


def test_a_baseline_whose_standing_lacks_a_wrist_grows_subnodes_with_the_wrist_where_it_was() -> None:
    """MediaPipe misses a hanging wrist by the hip in every still frame now and then; the subnodes'
    standing steps took it at (0, 0) and no rep of that person ever ended (avatar 07 of the
    estimated dataset: speed never too fast)."""
    model = SubnodeGWR(random_state=0, learning_trigger="any_joint", selection="user").fit(
        generate(EXPERT, "correct", jitter_px=1.0))
    baseline = perform("04", "correct", VARIANTS["lead_in"], seed=1).keypoints.copy()
    wrist = INDEX["LWrist"]
    still = np.flatnonzero(np.linalg.norm(baseline[:, wrist, :2] - baseline[0, wrist, :2], axis=-1) < 1.0)
    baseline[still, wrist] = 0.0  # unseen wherever the person stands still
    model.learn_user("u04", baseline, force=True)
    poses = model.user_poses("u04")
    seen = baseline[baseline[:, wrist, 2] > 0, wrist, :2]
    nearest = np.linalg.norm(seen[None] - poses[:, None, wrist, :2], axis=-1).min(axis=1)
    assert nearest.max() < 15.0, nearest.max()  # every step's wrist lies where the wrist was seen


def test_the_hold_rate_is_checked() -> None:
    with pytest.raises(ValueError, match="hold_rate"):
        PhaseParams(hold_rate=0.0).check()
