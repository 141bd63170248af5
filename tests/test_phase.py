"""The phase tracker on lifelike performances: what real people do that the paper's avatars did not.

Each performance (sim.lifelike) comes with its truth: where each rep starts and ends, its tempo,
the joints its error gets wrong. The targets are issue 10's: a correct squat with a lead-in,
another tempo, a pause, three reps, 10-15 fps, wobble up to 2 px or standing 8 % farther flags
nothing; per-joint accuracy >= 0.95 over them with the five errors, for the expert's body and for
a new body with its baseline; too fast above 1.6 x, never for a correct rep.
"""
from __future__ import annotations

import numpy as np
import pytest

from gwr.body25 import JOINTS
from gwr.filters import OneEuroFilter
from gwr.parts import PartObserver, part_displacement
from gwr.phase import PhaseReference, PhaseTracker, align, track_many
from gwr.reps import RepCounter
from gwr.subnode import SubnodeGWR
from sim.avatars import make_avatar
from sim.dataset import generate
from sim.lifelike import VARIANTS, Variant, perform
from sim.motions import EXECUTIONS

EXPERT = "01"
NEW_BODY = make_avatar("new", 1.58, 27.0, leg_ratio=1.08, arm_ratio=0.9, shoulder_ratio=1.1, hip_ratio=1.15)
TARGET_VARIANTS = ("lead_in", "tempo_0.8", "tempo_1.25", "pause_bottom", "three_reps", "fps_10", "fps_15",
                   "wobble", "farther", "everything")
VARIANT = {**VARIANTS, "farther": Variant("farther", lead_in_s=0.5, tail_s=0.5, scale=0.92)}


@pytest.fixture(scope="module")
def model() -> SubnodeGWR:
    """The expert's noisy recording learnt; the new body enrolled from one noisy baseline."""
    m = SubnodeGWR(random_state=0, learning_trigger="any_joint", selection="user").fit(
        generate(EXPERT, "correct", jitter_px=1.0))
    m.learn_user("new", generate(NEW_BODY, "correct", jitter_px=1.0, seed=1), force=True)
    return m


def verdict(model: SubnodeGWR, body, user, execution: str, variant: str) -> tuple[float, object, object]:
    perf = perform(body, execution, VARIANT[variant], seed=3)
    score = model.score(perf.keypoints, user=user, stamps=perf.stamps)
    flagged = np.array([j in score.flagged for j in JOINTS])
    accuracy = float(np.mean(flagged == perf.truth_red)) if score.too_fast == perf.too_fast else 0.0
    return accuracy, score, perf


@pytest.mark.parametrize("body, user", [(EXPERT, None), (NEW_BODY, "new")], ids=["expert", "new body"])
def test_per_joint_accuracy_over_lifelike_performances_with_the_five_errors(model: SubnodeGWR, body,
                                                                          user) -> None:
    accuracies = {}
    for variant in TARGET_VARIANTS:
        for execution in EXECUTIONS:
            accuracies[variant, execution], score, perf = verdict(model, body, user, execution, variant)
            assert len(score.reps) == len(perf.reps), (variant, execution)
            if execution == "correct":
                assert score.flagged == [] and not score.too_fast, (variant, score.flagged)
    assert np.mean(list(accuracies.values())) >= 0.95, {k: v for k, v in accuracies.items() if v < 1}


@pytest.mark.parametrize("execution, group", [("legs", {"RKnee", "LKnee"}), ("arms", {"RWrist", "LWrist"})])
def test_a_part_that_stays_at_standing_reads_as_its_error_not_as_still_standing(model: SubnodeGWR,
                                                                              execution: str, group: set) -> None:
    """Knees that do not bend (arms rising) are a legs error half-way down, and the rep is counted."""
    accuracy, score, perf = verdict(model, EXPERT, None, execution, "three_reps")
    assert len(score.reps) == 3
    assert group <= set(score.flagged)
    assert [r.tempo for r in score.reps] == pytest.approx(perf.tempos, rel=0.08)


LEAN_DEG = 15.0  # more forward pitch of the upper body at the bottom than the exercise's own 40 degrees


@pytest.mark.parametrize("variant", ["lead_in", "everything"])
@pytest.mark.parametrize("body, user", [(EXPERT, None), (NEW_BODY, "new")], ids=["expert", "new body"])
def test_a_forward_lean_flags_the_torso_and_the_same_squat_without_it_nothing(model: SubnodeGWR, body, user,
                                                                            variant: str) -> None:
    """A forward lean (sim.lifelike's lean_deg: an extra check, not one of the paper's five errors)."""
    clean = perform(body, "correct", VARIANT[variant], seed=3)
    leaning = perform(body, "correct", VARIANT[variant], seed=3, lean_deg=LEAN_DEG)
    assert model.score(clean.keypoints, user=user, stamps=clean.stamps).flagged == []
    score = model.score(leaning.keypoints, user=user, stamps=leaning.stamps)
    truth = [j for j, red in zip(JOINTS, leaning.truth_red) if red]
    assert {"Neck", "RShoulder", "LShoulder"} <= set(truth)
    assert score.flagged == truth and len(score.reps) == len(leaning.reps)
    assert {r.summary["dominant_issue"] for r in score.reps} == {"upper body"}


def test_tempo_is_the_experts_duration_over_the_reps_and_identical_reps_agree_within_5_percent(
        model: SubnodeGWR) -> None:
    perf = perform(EXPERT, "correct", Variant("same", lead_in_s=1.0, rest_s=1.0, tail_s=1.0, reps=3, fps=12.0))
    tempos = [r.tempo for r in model.score(perf.keypoints, stamps=perf.stamps).reps]
    assert len(tempos) == 3 and max(tempos) / min(tempos) <= 1.05
    assert np.mean(tempos) == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("tempo, fast", [(0.7, False), (1.0, False), (1.25, False), (1.4, False), (1.6, True),
                                         (2.0, True)])
def test_too_fast_above_the_threshold_only(model: SubnodeGWR, tempo: float, fast: bool) -> None:
    perf = perform(EXPERT, "correct", Variant("t", lead_in_s=0.5, tail_s=0.5, tempo=tempo, fps=15.0))
    (rep,) = model.score(perf.keypoints, stamps=perf.stamps).reps
    assert rep.tempo == pytest.approx(tempo, rel=0.06)
    assert rep.too_fast is fast


def test_live_and_offline_tracking_agree_on_reps_and_tempo(model: SubnodeGWR) -> None:
    perf = perform(EXPERT, "correct", VARIANTS["everything"], seed=4)
    ref = PhaseReference(model.reference_poses(), model.exercise_fps())
    tracker, filt = PhaseTracker(ref, perf.keypoints[0]), OneEuroFilter()
    live, phases = [], []
    for kp, t in zip(perf.keypoints, perf.stamps):
        u = tracker.update(filt.update(kp, t), t)
        phases.append(u.phase)
        if u.finished:
            live.append(u.rep)
        if u.in_rep and len(phases) > 1 and phases[-2] > ref.leave_step:
            assert u.phase >= phases[-2]  # never backward within a rep
    offline = align(ref, perf.keypoints, perf.keypoints[0], perf.stamps)
    assert len(live) == len(offline.reps) == 3
    for a, b in zip(live, offline.reps):
        assert a.tempo == pytest.approx(b.tempo, rel=0.1)
        assert abs(a.start_frame - b.start_frame) <= 3 and abs(a.end_frame - b.end_frame) <= 3


@pytest.mark.parametrize("variant", ["everything", "three_reps", "fps_10"])
def test_an_alignment_searched_near_another_origins_is_the_whole_one_when_the_path_is_near(
        model: SubnodeGWR, variant: str) -> None:
    """The origin search (gwr.scoring.origin_search) ranks candidate origins by their path within a
    few steps of the standing origin's: with the whole path inside that window it is the same path,
    reps and costs, and a path the window cannot hold costs +inf (the search rejects it)."""
    perf = perform(EXPERT, "correct", VARIANTS[variant], seed=5)
    ref = PhaseReference(model.reference_poses(), model.exercise_fps())
    whole = align(ref, perf.keypoints, perf.keypoints[0], perf.stamps)
    near = align(ref, perf.keypoints, perf.keypoints[0], perf.stamps, around=whole.phase, window_steps=8.0)
    assert np.array_equal(near.phase, whole.phase) and np.array_equal(near.cost, whole.cost)
    assert [(r.start_frame, r.end_frame, r.tempo) for r in near.reps] == [
        (r.start_frame, r.end_frame, r.tempo) for r in whole.reps]
    elsewhere = np.clip(whole.phase + 12.0, 0.0, ref.states[-1])
    kept = align(ref, perf.keypoints, perf.keypoints[0], perf.stamps, around=elsewhere, window_steps=4.0)
    outside = np.abs(kept.phase - elsewhere) > 4.0 + 1e-9
    assert np.all(np.isinf(kept.cost[outside])) and np.all(np.isfinite(kept.cost[~outside]))


def test_a_rep_broken_off_half_way_is_not_counted(model: SubnodeGWR) -> None:
    full = perform(EXPERT, "correct", Variant("x", lead_in_s=1.0, tail_s=1.0))
    (start, end) = full.reps[0]
    down = full.keypoints[: (start + end) // 3]  # down a third of the way, then back to standing
    broken = np.concatenate((down, down[::-1], full.keypoints[:30]))
    score = model.score(broken)
    assert score.reps == [] and score.flagged == []


@pytest.mark.parametrize("share", [0.45, 0.6])
def test_a_squat_turned_back_part_of_the_way_down_is_a_rep_not_deep_enough(model: SubnodeGWR, share: float) -> None:
    """Down ``share`` of the hips' drop and back up the same way: one rep, its depth below 1, the
    legs flagged and its dominant issue, at about the expert's tempo; live the same rep, whose
    verdict holds the frames against the trajectory's bottom too (before: a rep broken off,
    nothing said)."""
    from tests.real_data import squat_depth
    full = perform(EXPERT, "correct", Variant("x", lead_in_s=1.0, tail_s=1.0))
    depth = squat_depth(full.keypoints, full.keypoints[0])
    turn = int(np.flatnonzero(depth >= share * depth.max())[0])
    kp = np.concatenate((full.keypoints[:turn + 1], full.keypoints[:turn][::-1], full.keypoints[:30]))
    stamps = np.arange(len(kp)) / 30.0
    score = model.score(kp, stamps=stamps)
    (rep,) = score.reps
    assert rep.summary["depth"] < 1.0 and rep.summary["dominant_issue"] == "legs"
    assert {"RKnee", "LKnee"} & set(rep.flagged) and not rep.too_fast
    assert rep.tempo == pytest.approx(1.0, abs=0.3)
    ref = PhaseReference(model.reference_poses(), model.exercise_fps())
    tracker = PhaseTracker(ref, kp[0])
    live = [u.rep for u in (tracker.update(k, float(t)) for k, t in zip(kp, stamps)) if u.finished]
    assert len(live) == 1 and live[0].depth < 1.0


def test_a_bend_of_a_fifth_of_the_way_is_no_rep(model: SubnodeGWR) -> None:
    from tests.real_data import squat_depth
    full = perform(EXPERT, "correct", Variant("x", lead_in_s=1.0, tail_s=1.0))
    depth = squat_depth(full.keypoints, full.keypoints[0])
    turn = int(np.flatnonzero(depth >= 0.2 * depth.max())[0])
    kp = np.concatenate((full.keypoints[:turn + 1], full.keypoints[:turn][::-1], full.keypoints[:30]))
    assert model.score(kp).reps == []


@pytest.mark.parametrize("execution, lean", [("correct", 0.0), ("arms", 0.0), ("legs", 0.0), ("side", 0.0),
                                           ("correct", 30.0)])
@pytest.mark.parametrize("fps", [30.0, 10.0])
def test_a_recording_cut_as_the_person_stands_up_counts_its_rep_and_one_cut_at_the_bottom_does_not(
        model: SubnodeGWR, execution: str, lean: float, fps: float) -> None:
    """A recording that stops 85 % of the way through its rep (on the way up): the rep is counted and
    flagged as the whole rep is; stopped at the bottom, nothing is."""
    perf = perform(EXPERT, execution, Variant("cut", lead_in_s=1.0, tail_s=0.5, fps=fps), seed=3, lean_deg=lean)
    (start, end) = perf.reps[0]
    whole = model.score(perf.keypoints, stamps=perf.stamps)
    up = start + round(0.85 * (end - start)) + 1
    cut = model.score(perf.keypoints[:up], stamps=perf.stamps[:up])
    assert len(whole.reps) == len(cut.reps) == 1 and cut.flagged == whole.flagged
    bottom = (start + end) // 2 + 1
    assert model.score(perf.keypoints[:bottom], stamps=perf.stamps[:bottom]).reps == []


def test_a_rest_just_short_of_the_trajectorys_end_ends_the_rep_where_the_rest_began() -> None:
    """Back up in a pose a little off the trajectory's end, the path holds short of ``return_step``
    until the next rep: the rep ends where the person stopped, not when they start again."""
    ref = PhaseReference(generate(EXPERT, "correct")[..., :2], fps=30.0)
    way = np.linspace(0.0, (ref.finish_step + ref.return_step) / 2, 60)  # down and up to just short of the end
    rest = np.full(30, way[-1])  # a second's rest there
    counter = RepCounter(ref)
    ends = [i for i, p in enumerate(np.concatenate((way, rest))) if counter.update(float(p), i / 30.0, i)[1]]
    rest_frames = round(ref.params.rest_s * 30.0)
    assert ends == [len(way) - 1 + rest_frames] and counter.spans[0].end_frame == len(way) - 1
    # a shorter stop on the way up does not end it: the rep ends at return_step
    pause = np.full(rest_frames - 2, way[-1])
    counter = RepCounter(ref)
    phases = np.concatenate((way, pause, np.linspace(way[-1], ref.n_steps - 1, 5)))
    ends = [i for i, p in enumerate(phases) if counter.update(float(p), i / 30.0, i)[1]]
    assert len(ends) == 1 and phases[ends[0]] >= ref.return_step


def test_frames_without_a_person_and_a_dropped_frame_do_not_lose_the_rep(model: SubnodeGWR) -> None:
    perf = perform(EXPERT, "correct", Variant("gaps", lead_in_s=1.0, tail_s=1.0, fps=15.0, dropped=2, missing=4))
    kp = perf.keypoints.copy()
    middle = (perf.reps[0][0] + perf.reps[0][1]) // 2
    kp[middle:middle + 2] = 0.0  # nobody seen for two frames mid-rep
    score = model.score(kp, stamps=perf.stamps)
    assert len(score.reps) == 1 and score.flagged == []


def test_the_live_displacement_is_the_batch_one() -> None:
    E = generate(EXPERT, "correct")[..., :2]
    perf = perform(EXPERT, "arms", VARIANTS["wobble"], seed=5)
    obs = PartObserver(perf.keypoints[0], 1.0, PhaseReference(E).part_range)
    batch = part_displacement(perf.keypoints, perf.keypoints[0])
    for k, expected in zip(perf.keypoints, batch):
        disp, seen, _ = obs.displacement(k)
        assert np.array_equal(seen, ~np.isnan(expected[:, 0]))
        assert disp[seen] == pytest.approx(expected[seen], abs=1e-9)


def test_a_trajectory_too_short_or_a_bad_frame_rate_is_refused() -> None:
    E = generate(EXPERT, "correct")[..., :2]
    with pytest.raises(ValueError, match="shape"):
        PhaseReference(E[:1])
    with pytest.raises(ValueError, match="fps"):
        PhaseReference(E, fps=0.0)


def test_trackers_stepped_together_give_the_same_bits_as_each_alone(model: SubnodeGWR) -> None:
    """The service tracks one round of a batch (a frame of each robot) at once (track_many): each
    robot's phases, beliefs and reps must be exactly what it gets tracked on its own, whatever
    the others do (other bodies, errors, frame rates, the parent's or a user's trajectory)."""
    cases = [(EXPERT, "correct", "three_reps", None), (NEW_BODY, "arms", "everything", "new"),
             (EXPERT, "speed", "wobble", None), (NEW_BODY, "legs", "fps_10", "new"), (EXPERT, "correct", "fps_15", None)]
    refs = {u: PhaseReference(model.reference_poses() if u is None else model.user_poses(u)) for u in (None, "new")}
    perfs = [perform(body, ex, VARIANT[v], seed=i) for i, (body, ex, v, _) in enumerate(cases)]
    alone = [PhaseTracker(refs[u], p.keypoints[0], 1.0) for p, (*_, u) in zip(perfs, cases)]
    together = [PhaseTracker(refs[u], p.keypoints[0], 1.0) for p, (*_, u) in zip(perfs, cases)]
    n = max(len(p.keypoints) for p in perfs)
    reps = 0
    for i in range(n):
        rows = [j for j, p in enumerate(perfs) if i < len(p.keypoints)]  # performances end at different frames
        updates = track_many([together[j] for j in rows], np.stack([perfs[j].keypoints[i] for j in rows]),
                             [float(perfs[j].stamps[i]) for j in rows])
        for j, u in zip(rows, updates):
            own = alone[j].update(perfs[j].keypoints[i], float(perfs[j].stamps[i]))
            assert (own.phase, own.in_rep, own.started, own.finished, own.reps, own.tempo) == \
                (u.phase, u.in_rep, u.started, u.finished, u.reps, u.tempo), (cases[j], i)
            assert np.array_equal(alone[j]._belief, together[j]._belief)
            reps += u.finished
    assert reps >= 8  # the reps were there to agree on
