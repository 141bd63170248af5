"""Algorithm 2 (continual learning through subnodes), selection, scoring by phase, tolerance."""
from __future__ import annotations

import numpy as np
import pytest

from gwr.body25 import GROUPS, INDEX
from gwr.feedback import body_scale, joint_errors, mean_error, rescale
from gwr.params import GWRParams
from gwr.subnode import SubnodeGWR
from sim.avatars import make_avatar
from sim.dataset import generate
from sim.lifelike import Variant, perform

ARMS = {"RElbow", "RWrist", "LElbow", "LWrist"}
FEET = set(GROUPS["feet"])
CENTRE = (240.0, 160.0)  # of the 480×320 frame
# Avatar 01 is the expert; 04 is about 33 cm shorter; 06 is close to 01 (d_pose below
# d_t,learning); 03 is taller than 01. Heights alone no longer
# count (bodies are scaled to the trajectory's height): 04's proportions put a joint of its
# first frame 5.2 px from the expert's, so the any_joint rule learns it, the mean rule does not.
EXPERT, SHORT, SIMILAR, TALL = "01", "04", "06", "03"
# A body of other proportions: legs 12 % longer, arms 15 % shorter, wider shoulders and hips.
OTHER = make_avatar("other", 1.70, 24.0, leg_ratio=1.12, arm_ratio=0.85, shoulder_ratio=1.15, hip_ratio=1.2)


def squat(avatar: str, execution: str = "correct", **kwargs) -> np.ndarray:
    return generate(avatar, execution, "centered", **kwargs)


@pytest.fixture(scope="module")
def trained() -> SubnodeGWR:
    return SubnodeGWR().fit(squat(EXPERT))


@pytest.fixture
def model() -> SubnodeGWR:
    """A fresh network of the expert, free to enrol users into and train further.

    Fitted anew rather than deep-copied: see test_gwr_network's deepcopy test.
    """
    return SubnodeGWR(learning_trigger="any_joint").fit(squat(EXPERT))


def first_frame_d_pose(model: SubnodeGWR, X: np.ndarray, expected_first: np.ndarray) -> float:
    """Mean joint-wise d_pose of X's first frame against one expected pose (the paper's Eq. distance),
    the body scaled to the expected pose's height first."""
    first = rescale(X[:1], body_scale(X[0], expected_first, model.params_))
    return float(mean_error(joint_errors(first, expected_first[None], model.params_))[0])


def shifted(X: np.ndarray, dx: float, dy: float) -> np.ndarray:
    out = X.copy()
    out[..., 0] += dx
    out[..., 1] += dy
    return out


def rolled(X: np.ndarray, degrees: float, centre: tuple[float, float] = CENTRE) -> np.ndarray:
    t = np.deg2rad(degrees)
    out = X.copy()
    x, y = X[..., 0] - centre[0], X[..., 1] - centre[1]
    out[..., 0] = centre[0] + np.cos(t) * x - np.sin(t) * y
    out[..., 1] = centre[1] + np.sin(t) * x + np.cos(t) * y
    return out


# ----------------------------------------------------------------------- subnode creation
def test_subnode_weights_are_the_baseline_poses_at_each_step_and_contexts_the_parents(model: SubnodeGWR) -> None:
    B = squat(SHORT)  # the expert's own timing: step j is frame j
    result = model.learn_user("u04", B)
    assert result.triggered and result.selected_user is None
    traj = model.trajectories_["squat"]
    subs = model.subnodes_["squat"]["u04"]
    assert subs.weights.shape == (len(traj), 50)
    # w_l = w + (x - w) = x, the baseline's pose at the step (the baseline is smoothed, and a
    # step's time is found by the phase tracker: within a pixel of frame j)
    err = np.linalg.norm(model.user_poses("u04") - B[..., :2], axis=-1)
    assert np.median(err) < 0.5 and err.max() < 3.0
    assert np.array_equal(subs.contexts, model.contexts_[traj])
    assert not np.shares_memory(subs.contexts, model.contexts_)
    # the parent nodes are left as they were
    assert np.array_equal(model.reference_poses(), SubnodeGWR().fit(squat(EXPERT)).reference_poses())
    assert model.users_ == ["u04"]


@pytest.mark.parametrize("factor", [0.5, 2.0], ids=["half the size", "twice the size"])
def test_a_baseline_of_another_camera_gives_subnodes_at_its_own_size_that_score_its_attempts(
        model: SubnodeGWR, factor: float) -> None:
    """A baseline in another camera's pixels (another resolution) is tracked at the trajectory's
    size, but its subnodes are the person's own poses, where and as large as they were recorded;
    the same person's attempts from that camera are scored on them, right and wrong alike."""
    def camera(X: np.ndarray) -> np.ndarray:
        out = X.copy()
        out[..., :2] *= factor
        return out

    B = squat(SHORT)
    assert model.learn_user("u04", camera(B)).triggered
    err = np.linalg.norm(model.user_poses("u04") - camera(B)[..., :2], axis=-1)
    # (smoothed at the trajectory's size, 1.25 times this body's: a fast joint lags a little more)
    assert np.median(err) < 0.5 * factor and err.max() < 4.0 * factor
    correct = model.score(camera(squat(SHORT, jitter_px=1.0, seed=2)), user="u04")
    assert correct.selected_user == "u04" and len(correct.reps) == 1 and correct.flagged == []
    arms = model.score(camera(squat(SHORT, "arms", jitter_px=1.0, seed=2)), user="u04")
    assert len(arms.reps) == 1 and {"RWrist", "LWrist"} <= set(arms.flagged)
    assert not {"RKnee", "LKnee", "Nose"} & set(arms.flagged)


@pytest.mark.parametrize("variant", [Variant("slow, lead-in", lead_in_s=1.0, tail_s=0.5, tempo=0.75),
                                     Variant("fast, 12 fps", lead_in_s=0.5, tail_s=0.5, tempo=1.3, fps=12.0),
                                     Variant("two reps", lead_in_s=0.5, rest_s=1.0, tail_s=0.5, reps=2),
                                     Variant("6 fps", lead_in_s=1.0, tail_s=1.0, fps=6.0)],
                         ids=lambda v: v.name)
def test_a_baseline_with_a_lead_in_another_tempo_or_two_reps_maps_step_to_step(model: SubnodeGWR,
                                                                              variant: Variant) -> None:
    """The baseline's rep is aligned to the trajectory: each step gets the pose of the same phase."""
    B = perform(SHORT, "correct", variant)
    model.learn_user("u04", B.keypoints, stamps=B.stamps)
    err = np.linalg.norm(model.user_poses("u04") - squat(SHORT)[..., :2], axis=-1)
    assert np.median(err) < 1.0 and np.percentile(err, 99) < 4.0


def test_a_joint_the_estimator_missed_in_some_baseline_frames_is_filled_not_taken_as_zero(model: SubnodeGWR) -> None:
    B = squat(SHORT).copy()
    wrist = INDEX["LWrist"]
    B[[0, 30, 31, 32, 60], wrist] = 0.0  # not detected: x = y = c = 0
    model.learn_user("u04", B, force=True)
    err = np.linalg.norm(model.user_poses("u04")[:, wrist] - squat(SHORT)[:, wrist, :2], axis=-1)
    assert err.max() < 5.0  # never pulled towards the image's corner


def test_a_baseline_without_a_complete_rep_is_refused(model: SubnodeGWR) -> None:
    with pytest.raises(ValueError, match="no complete rep"):
        model.learn_user("u04", squat(SHORT)[:50], force=True)  # stops at the bottom of the squat


def test_first_frame_d_pose_is_the_mean_joint_error_against_the_trajectory_start(model: SubnodeGWR) -> None:
    B = squat(SHORT)
    d = first_frame_d_pose(model, B, model.reference_poses()[0])
    assert model.learn_user("u04", B).first_frame_d_pose_px == pytest.approx(d, abs=0.05)  # B smoothed
    assert 0.5 < d < model.params_.d_learning_px


def test_a_body_only_taller_or_farther_away_is_not_told_apart_from_the_expert(model: SubnodeGWR) -> None:
    far = squat(EXPERT).copy()
    feet = far[0, list(np.r_[11, 14, 19:25]), :2].mean(axis=0)
    far[..., :2] = feet + 0.9 * (far[..., :2] - feet)  # 10 % smaller: standing 11 % farther away
    chosen = model.select(far[:1])
    assert chosen.d_pose_px < 0.5 and chosen.max_joint_px < 1.0


@pytest.mark.parametrize("margin, triggered", [(-0.01, True), (+0.01, False)], ids=["above", "below"])
def test_learning_triggers_above_d_learning_and_not_below(trained: SubnodeGWR, margin: float,
                                                           triggered: bool) -> None:
    B = squat(OTHER)
    d = first_frame_d_pose(trained, B, trained.reference_poses()[0])
    model = SubnodeGWR(GWRParams(d_learning_px=d + margin)).fit(squat(EXPERT))
    result = model.learn_user("u06", B)
    assert result.first_frame_d_pose_px == pytest.approx(d, abs=0.05)
    assert result.triggered is triggered
    assert ("u06" in model.subnodes_["squat"]) is triggered
    assert model.history_[-1]["triggered"] is triggered


def test_a_similar_body_does_not_trigger_learning_with_the_mean_test() -> None:
    model = SubnodeGWR().fit(squat(EXPERT))
    result = model.learn_user("u06", squat(SIMILAR))
    assert result.first_frame_d_pose_px < model.params_.d_learning_px
    assert not result.triggered and model.users_ == []


def test_any_joint_trigger_learns_a_body_whose_joints_differ_by_more_than_d_pose(trained: SubnodeGWR) -> None:
    B = squat(SIMILAR)
    model = SubnodeGWR(learning_trigger="any_joint").fit(squat(EXPERT))
    chosen = model.select(B)
    assert chosen.max_joint_px > model.params_.d_pose_px > 0
    assert model.learn_user("u06", B).triggered
    assert model.score(squat(SIMILAR)).flagged == []


def test_force_creates_subnodes_whatever_the_distance(model: SubnodeGWR) -> None:
    assert model.learn_user("u06", squat(SIMILAR), force=True).triggered
    assert model.users_ == ["u06"]


# ------------------------------------------------------------------------------ selection
def test_selection_picks_the_parent_or_the_closest_subnode_set(model: SubnodeGWR) -> None:
    model.learn_user("u04", squat(SHORT))
    model.learn_user("u03", squat(TALL), force=True)
    for avatar, user in ((EXPERT, None), (SHORT, "u04"), (TALL, "u03")):
        X = squat(avatar)
        chosen = model.select(X)
        by_hand = {u: first_frame_d_pose(model, X, poses[0]) for u, poses in model.candidates()}
        assert chosen.user == user == min(by_hand, key=by_hand.get)
        assert chosen.d_pose_px == pytest.approx(by_hand[user])


def test_a_body_like_an_enrolled_users_reuses_their_subnodes() -> None:
    model = SubnodeGWR().fit(squat(EXPERT))
    model.learn_user("uo", squat(OTHER), force=True)
    like = make_avatar("like other", 1.62, 25.0, leg_ratio=1.11, arm_ratio=0.86, shoulder_ratio=1.14, hip_ratio=1.2)
    result = model.learn_user("ul", squat(like))
    assert result.selected_user == "uo" and not result.triggered
    assert model.users_ == ["uo"]


def test_enrolling_a_user_again_replaces_only_that_users_subnodes(model: SubnodeGWR) -> None:
    model.learn_user("u04", squat(SHORT))
    model.learn_user("u03", squat(TALL), force=True)
    kept = model.subnodes_["squat"]["u04"].weights.copy()
    again = squat(TALL, jitter_px=1.0, seed=3)
    before = model.user_poses("u03")
    model.learn_user("u03", again, force=True)
    assert np.array_equal(model.subnodes_["squat"]["u04"].weights, kept)
    assert not np.array_equal(model.user_poses("u03"), before)
    # the new baseline's poses, its jitter smoothed out
    assert np.median(np.linalg.norm(model.user_poses("u03") - squat(TALL)[..., :2], axis=-1)) < 1.0
    model.forget_user("u03")
    assert model.users_ == ["u04"] and np.array_equal(model.subnodes_["squat"]["u04"].weights, kept)


def test_selection_user_follows_the_given_users_own_subnodes(trained: SubnodeGWR) -> None:
    model = SubnodeGWR(selection="user").fit(squat(EXPERT))
    model.learn_user("u04", squat(SHORT), force=True)
    model.learn_user("u03", squat(TALL), force=True)
    attempt = squat(TALL)
    assert model.score(attempt, user="u04").selected_user == "u04"
    assert model.score(attempt, user="u03").selected_user == "u03"
    assert model.score(attempt, user="stranger").selected_user == "u03"  # falls back to the first frame
    assert trained.score(attempt, user="u04").selected_user is None  # first_frame ignores it


def test_someone_not_enrolled_follows_the_parent_unless_another_users_subnodes_fit_clearly_better() -> None:
    """selection="user": among many enrolled bodies the nearest first frame is often chance (the
    expert seen by MediaPipe followed another avatar's subnodes 0.2 px nearer than the parent, and
    its arms execution fell from 0.84 to 0.64); another's subnodes must fit by UNKNOWN_MARGIN_PX."""
    from gwr.subnode import UNKNOWN_MARGIN_PX
    twin = squat(EXPERT, jitter_px=1.0, seed=7)  # the expert's own body, enrolled as someone else
    user_rule, first_rule = SubnodeGWR(selection="user").fit(squat(EXPERT)), SubnodeGWR().fit(squat(EXPERT))
    for m in (user_rule, first_rule):
        m.learn_user("twin", twin, force=True)
        m.learn_user("uo", squat(OTHER), force=True)
    nearer = 0
    for seed in range(30):
        take = squat(EXPERT, jitter_px=2.0, seed=20 + seed)
        by_hand = {u: first_frame_d_pose(user_rule, take, poses[0]) for u, poses in user_rule.candidates()}
        if not -UNKNOWN_MARGIN_PX < by_hand["twin"] - by_hand[None] < 0:
            continue
        nearer += 1  # the twin's subnodes fit this take's first frame a little better than the parent
        chosen = user_rule.select(take)
        assert chosen.user is None and chosen.d_pose_px == pytest.approx(by_hand[None])
        assert first_rule.select(take).user == "twin"  # Algorithm 2: the nearest, however little
    assert nearer >= 3
    assert user_rule.select(squat(OTHER)).user == "uo"  # a body that is clearly theirs


def test_would_follow_is_the_trajectory_select_chooses_scored_or_not() -> None:
    model = SubnodeGWR(selection="user").fit(squat(EXPERT))
    X = squat(TALL)[:1]
    assert np.array_equal(model.would_follow(X), model.reference_poses())  # nobody enrolled: a choice of one
    model.learn_user("u04", squat(SHORT), force=True)
    model.learn_user("u03", squat(TALL), force=True)
    for user in (None, "u04", "u03", "stranger"):  # scored among several; a user's own alone
        assert np.array_equal(model.would_follow(X, user=user), model.select(X, user=user).expected)
    assert np.array_equal(model.would_follow(X, user="u04"), model.user_poses("u04"))
    assert np.array_equal(model.would_follow(X), model.user_poses("u03"))


@pytest.mark.parametrize("user", ["", "../evil", ".hidden", "a" * 65, "x/y"])
def test_user_ids_that_cannot_name_a_file_are_refused(model: SubnodeGWR, user: str) -> None:
    with pytest.raises(ValueError, match="user id"):
        model.learn_user(user, squat(SHORT))


def test_unknown_exercise_is_refused_naming_it(model: SubnodeGWR) -> None:
    with pytest.raises(ValueError, match="lunge"):
        model.learn_user("u04", squat(SHORT), "lunge")


def test_users_are_kept_per_exercise(model: SubnodeGWR) -> None:
    model.add_exercise(squat(EXPERT, "legs"), "half_squat")
    model.learn_user("u04", squat(SHORT, "legs"), "half_squat", force=True)
    assert model.exercise_fps("half_squat") == 30.0
    assert "u04" in model.subnodes_["half_squat"] and "u04" not in model.subnodes_["squat"]
    assert model.score(squat(SHORT)).selected_user is None


# -------------------------------------------------------------------------------- scoring
def test_each_frame_is_compared_at_its_own_phase_whatever_the_standing_before_and_after(
        trained: SubnodeGWR) -> None:
    X = squat(EXPERT)
    n = len(trained.trajectories_["squat"])
    longer = np.concatenate((X[:1].repeat(40, axis=0), X, X[-1:].repeat(20, axis=0)))
    s = trained.score(longer)
    assert [(r.start_frame > 40, r.end_frame < 40 + n) for r in s.reps] == [(True, True)]
    assert s.flagged == [] and not s.red.any()
    inside = s.phase[s.in_rep]
    assert np.all(np.diff(inside) >= 0)  # forward or holding within the rep
    # frame 40 + i shows step i: the tracked phase is within the timing tolerance of it where the
    # trajectory moves (during holds every step of the hold is the same pose)
    moving = np.flatnonzero(np.linalg.norm(np.diff(trained.reference_poses(), axis=0), axis=-1).mean(axis=1) > 1.0)
    assert np.median(np.abs(s.phase[40 + moving] - moving)) <= 1.0
    assert s.expected == pytest.approx(trained.reference_poses()[np.clip(np.round(s.phase).astype(int), 0, n - 1)],
                                       abs=6.0)


def test_frames_before_the_person_appears_are_not_scored(trained: SubnodeGWR) -> None:
    X = squat(EXPERT)
    late = np.concatenate((np.zeros((5, 25, 3)), X))
    s = trained.score(late)
    assert np.isnan(s.errors[:5]).all() and not s.red[:5].any() and not s.in_rep[:5].any()
    assert s.flagged == [] and len(s.reps) == 1


def test_the_experts_correct_squat_flags_nothing_and_arms_not_raised_flags_elbows_and_wrists(
        trained: SubnodeGWR) -> None:
    assert trained.score(squat(EXPERT)).flagged == []
    flagged = set(trained.score(squat(EXPERT, "arms")).flagged)
    assert ARMS <= flagged <= set(GROUPS["arms"]) | {"RShoulder", "LShoulder"}
    assert not flagged & FEET


TOLERATED = [(10, 0, 0), (-10, 0, 0), (0, 10, 0), (0, -10, 0), (7.07, -7.07, 0), (0, 0, 3), (0, 0, -3),
             (10, 0, 3), (-7.07, 7.07, -3)]


@pytest.mark.parametrize("dx, dy, roll", TOLERATED)
def test_a_correct_squat_shifted_up_to_10px_or_rolled_up_to_3_degrees_flags_nothing(
        trained: SubnodeGWR, dx: float, dy: float, roll: float) -> None:
    X = rolled(shifted(squat(EXPERT), dx, dy), roll)
    score = trained.score(X)
    assert score.flagged == [] and not score.red.any()


@pytest.mark.parametrize("dx, dy, roll", TOLERATED)
def test_arms_not_raised_still_flag_elbows_and_wrists_when_shifted_or_rolled(
        trained: SubnodeGWR, dx: float, dy: float, roll: float) -> None:
    flagged = set(trained.score(rolled(shifted(squat(EXPERT, "arms"), dx, dy), roll)).flagged)
    assert ARMS <= flagged and not flagged & FEET


def test_the_tolerance_is_bounded(trained: SubnodeGWR) -> None:
    X = squat(EXPERT)
    aside = X.copy()
    aside[len(X) // 4:] = shifted(X[len(X) // 4:], 40, 0)  # a step aside once the squat is under way
    assert trained.score(aside).flagged != []
    assert trained.score(rolled(squat(EXPERT), 12)).flagged != []
    # where the whole recording stands in the frame is not an error: a recording has no positioning check
    assert trained.score(shifted(X, 40, 0)).flagged == [] and trained.score(shifted(X, 8, 0)).flagged == []


def test_a_differently_proportioned_user_is_adapted_to_through_subnodes(model: SubnodeGWR) -> None:
    correct, arms = squat(OTHER), squat(OTHER, "arms")
    before = model.score(correct).flagged
    assert before != []  # judged against the expert's body, a correct squat looks wrong
    model.learn_user("uo", squat(OTHER, jitter_px=0.5, seed=1))
    after = model.score(correct)
    assert after.selected_user == "uo" and after.flagged == []
    flagged = set(model.score(arms).flagged)
    assert ARMS <= flagged and not flagged & FEET
    # no forgetting: the expert is still judged against the parent nodes
    assert model.score(squat(EXPERT)).selected_user is None
    assert model.score(squat(EXPERT)).flagged == []


def test_scores_name_every_joint_with_its_summary(trained: SubnodeGWR) -> None:
    s = trained.score(squat(EXPERT, "arms"))
    assert list(s.joints) == list(INDEX)
    wrist = s.joints["RWrist"]
    inside = s.in_rep  # the summary is over the rep's frames
    assert 0 < inside.sum() < len(inside)
    assert wrist.flagged and wrist.red_fraction == pytest.approx(s.red[inside, INDEX["RWrist"]].mean())
    assert wrist.mean_error_px == pytest.approx(np.nanmean(s.errors[inside, INDEX["RWrist"]]))
    assert [r.flagged for r in s.reps] == [s.flagged]


def test_bad_attempts_are_refused(trained: SubnodeGWR) -> None:
    with pytest.raises(ValueError, match="shape"):
        trained.score(np.zeros((5, 24, 3)))
    with pytest.raises(ValueError, match="no frame with a person"):
        trained.score(np.zeros((5, 25, 3)))
    with pytest.raises(ValueError, match="NaN"):
        trained.score(np.full((5, 25, 3), np.nan))


def test_params_default_to_the_papers_thresholds(trained: SubnodeGWR) -> None:
    assert trained.params_ == GWRParams().validate()
    assert (trained.params_.d_pose_px, trained.params_.d_learning_px) == (5.0, 15.0)


def test_a_person_whose_toes_and_heels_are_not_seen_is_not_a_person_farther_away() -> None:
    """Heights are compared over the joints the person shows: the same body framed from the
    ankles up (or an estimator missing the small foot points) keeps scale 1."""
    params = GWRParams()
    X = generate("01", "correct")
    unseen = X[0].copy()
    unseen[[INDEX[n] for n in ("LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")], 2] = 0.0
    assert body_scale(unseen, X[0, :, :2], params) == pytest.approx(1.0, abs=1e-12)
    assert body_scale(X[0], X[0, :, :2], params) == 1.0
    farther = X[0].copy()
    farther[:, :2] = CENTRE + (farther[:, :2] - CENTRE) * 0.9
    farther[[INDEX[n] for n in ("LHeel", "RHeel")], 2] = 0.0
    assert body_scale(farther, X[0, :, :2], params) == pytest.approx(0.9, rel=1e-9)
