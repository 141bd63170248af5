"""Algorithm 1, step by step, on tiny networks whose expected values are computed from the paper's formulas.

Each test builds a network in a known state (a two-frame fit, then weights, contexts, habituation
and edges set by hand in the normalised feature space) and runs one step of Algorithm 1's inner
loop, then checks the result against the equation written out in the test.
"""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from tests.naive_gwr import NaiveGWR
from gwr.body25 import N_JOINTS
from gwr.episodic import EpisodicGWR
from gwr.gamma import GammaGWR
from gwr.network import NO_EDGE, GrowingNetwork, NotFittedError
from gwr.params import GWRParams
from gwr.subnode import SubnodeGWR
from sim.dataset import generate

DIM = 2 * N_JOINTS
RNG = np.random.default_rng(7)


def toy_poses(n: int, seed: int = 0) -> np.ndarray:
    """``n`` random poses (n, 25, 2) inside the 480×320 frame."""
    rng = np.random.default_rng(seed)
    return rng.uniform((40.0, 30.0), (440.0, 290.0), size=(n, N_JOINTS, 2))


def toy_network(weights: np.ndarray, *, contexts: np.ndarray | None = None, habituation=None,
                edges: dict[tuple[int, int], int] | None = None, params: GWRParams | None = None,
                cls: type[GrowingNetwork] = GrowingNetwork) -> GrowingNetwork:
    """A fitted network whose first ``len(weights)`` slots hold exactly the given state.

    Without ``contexts`` each node's contexts are its own weight (a held pose), so that a step
    at the start of a sequence (``prev`` None: the sample is its own context) is decided by the
    pose term alone."""
    params = params or GWRParams(max_nodes=8)
    net = cls(params.with_(n_epochs=1)).fit(toy_poses(2))
    n = len(weights)
    K = net.contexts_.shape[1]
    net._nodes[:] = 0.0
    net.weights_[:n] = weights
    net.contexts_[:n] = np.repeat(np.asarray(weights)[:, None], K, axis=1) if contexts is None else contexts
    net.habituation_[:] = 1.0
    if habituation is not None:
        net.habituation_[:n] = habituation
    net.alive_[:] = False
    net.alive_[:n] = True
    net.pinned_[:] = False
    net.frozen_[:] = False
    net.edges_[:] = NO_EDGE
    for (i, j), age in (edges or {}).items():
        net.edges_[i, j] = net.edges_[j, i] = age
    net._high = params.max_nodes
    return net


def edge_set(net: GrowingNetwork) -> dict[tuple[int, int], int]:
    i, j = np.nonzero(np.triu(net.edges_ >= 0))
    return {(int(a), int(b)): int(net.edges_[a, b]) for a, b in zip(i, j)}


def vec(value: float) -> np.ndarray:
    return np.full(DIM, value)


# ----------------------------------------------------------------------------- Eq. (distance)
def test_context_weights_share_the_rest_of_alpha0_proportionally_to_exp_minus_k() -> None:
    p = GWRParams(n_contexts=3)
    raw = [math.exp(-1), math.exp(-2), math.exp(-3)]
    expected = [0.5 * r / sum(raw) for r in raw]
    assert p.alpha0 == 0.5
    assert p.context_weights == pytest.approx(expected)
    assert sum(p.context_weights) == pytest.approx(1.0 - p.alpha0)


def test_distance_is_alpha0_times_pose_norm_plus_alpha_k_times_context_norms() -> None:
    params = GWRParams(n_contexts=2, max_nodes=6)
    W = RNG.uniform(size=(3, DIM))
    Cn = RNG.uniform(size=(3, 2, DIM))
    net = toy_network(W, contexts=Cn, params=params)
    x, C = RNG.uniform(size=DIM), RNG.uniform(size=(2, DIM))
    a1, a2 = params.context_weights
    expected = [0.5 * np.linalg.norm(x - W[j]) + a1 * np.linalg.norm(C[0] - Cn[j, 0])
                + a2 * np.linalg.norm(C[1] - Cn[j, 1]) for j in range(3)]
    d = net.distances(x, C)
    assert d[:3] == pytest.approx(expected)
    assert np.all(np.isinf(d[3:]))  # dead slots never win


def test_the_bmu_is_the_nearest_live_node_and_a_dead_slot_never_is() -> None:
    net = toy_network(np.stack([vec(0.1), vec(0.5), vec(0.9)]))
    net.alive_[1] = False  # slot 1 would be nearest, but it is dead
    b = net._step(vec(0.5), None, learn=False)
    assert b in (0, 2)
    assert net._step(vec(0.95), None, learn=False) == 2


# ------------------------------------------------------------------------- global context
def test_global_context_is_beta_c_bk_plus_one_minus_beta_c_b_k_minus_1_with_c_b0_w_b() -> None:
    # beta != 0.5 so that the two readings of the paper (which term gets beta) differ.
    params = GWRParams(n_contexts=3, beta=0.7, max_nodes=4)
    W = RNG.uniform(size=(2, DIM))
    Cn = RNG.uniform(size=(2, 3, DIM))
    net = toy_network(W, contexts=Cn, params=params)
    C = net.global_context(1)
    assert C[0] == pytest.approx(0.7 * Cn[1, 0] + 0.3 * W[1])
    assert C[1] == pytest.approx(0.7 * Cn[1, 1] + 0.3 * Cn[1, 0])
    assert C[2] == pytest.approx(0.7 * Cn[1, 2] + 0.3 * Cn[1, 1])


def test_global_context_at_the_start_of_a_sequence_is_the_sample_itself() -> None:
    net = toy_network(RNG.uniform(size=(2, DIM)), params=GWRParams(n_contexts=2, max_nodes=4))
    x = RNG.uniform(size=DIM)
    assert np.array_equal(net.global_context(None, x), np.stack([x, x]))


def test_the_first_frame_of_a_sequence_picks_the_node_nearest_to_it_whatever_the_context_norms() -> None:
    # Node 1 is nearer the sample; node 0 has a context of norm zero, which zeros as the starting
    # context would prefer over node 1's.
    W = np.stack([vec(0.3), vec(0.52)])
    Cn = np.stack([np.zeros((1, DIM)), np.full((1, DIM), 0.5)])
    net = toy_network(W, contexts=Cn)
    assert net._step(vec(0.5), None, learn=False) == 1


# ------------------------------------------------------------------- a whole two-frame fit
def test_two_frame_fit_follows_algorithm_1_by_hand() -> None:
    """Algorithm 1 on x0, x1 with one epoch: every value written out from the equations."""
    X = toy_poses(2, seed=3)
    net = SubnodeGWR(GWRParams(n_epochs=1)).fit(X)
    x0, x1 = net.to_features(X)
    # t = 0: C = x0 (a sequence starts at rest), nodes w0 = x0, w1 = x1 with empty contexts:
    # d0 = 0.5|x0| < d1 = 0.5|x0 - x1| + 0.5|x0| -> b = 0, s = 1; h0 = 1 >= h_t -> update.
    w0, c0, w1, c1 = x0.copy(), np.zeros(DIM), x1.copy(), np.zeros(DIM)
    C = x0
    c0 = c0 + 0.2 * 1.0 * (C - c0)  # w0 does not move (x0 - w0 = 0)
    w1, c1 = w1 + 0.001 * 1.0 * (x0 - w1), c1 + 0.001 * 1.0 * (C - c1)  # neighbour, h = 1
    h0, h1 = 1.0 + 0.3 * 1.05 * 0.0 - 0.3, 1.0 + 0.1 * 1.05 * 0.0 - 0.1  # 0.7, 0.9
    # t = 1: C = 0.5 c0 + 0.5 w0 (previous BMU 0).
    C = 0.5 * c0 + 0.5 * w0
    d0 = 0.5 * np.linalg.norm(x1 - w0) + 0.5 * np.linalg.norm(C - c0)
    d1 = 0.5 * np.linalg.norm(x1 - w1) + 0.5 * np.linalg.norm(C - c1)
    assert d1 < d0  # so b = 1, s = 0; h1 = 0.9 >= h_t -> update, whatever the activity
    assert h1 >= 0.3
    w1, c1, w0, c0 = (w1 + 0.2 * h1 * (x1 - w1), c1 + 0.2 * h1 * (C - c1),
                      w0 + 0.001 * h0 * (x1 - w0), c0 + 0.001 * h0 * (C - c0))
    h1, h0 = h1 + 0.3 * 1.05 * (1 - h1) - 0.3, h0 + 0.1 * 1.05 * (1 - h0) - 0.1
    assert net.n_nodes_ == 2 and net.n_insertions_ == 0
    assert net.weights_[0] == pytest.approx(w0, abs=1e-12)
    assert net.weights_[1] == pytest.approx(w1, abs=1e-12)
    assert net.contexts_[0, 0] == pytest.approx(c0, abs=1e-12)
    assert net.contexts_[1, 0] == pytest.approx(c1, abs=1e-12)
    assert net.habituation_[:2] == pytest.approx([h0, h1])
    assert edge_set(net) == {(0, 1): 1}  # reset to 0 when b and s fire together, then aged by 1
    assert net.last_epoch_bmus_.tolist() == [0, 1]
    assert net.trajectories_["squat"].tolist() == [0, 1]


# ------------------------------------------------------------------------- Eq. (habituation)
def test_habituation_of_the_bmu_drops_from_1_to_0_7_then_0_4945_and_neighbours_by_tau_n() -> None:
    # x equals w0: activity 1, so no insertion, only the update and the habituation.
    net = toy_network(np.stack([vec(0.2), vec(0.8), vec(0.9)]), edges={(0, 2): 0})
    net._step(vec(0.2), None)
    assert net.habituation_[:3] == pytest.approx([0.7, 0.9, 0.9])  # 1 is s (new edge), 2 an old neighbour
    net._step(vec(0.2), None)
    assert net.habituation_[0] == pytest.approx(0.7 + 0.3 * 1.05 * 0.3 - 0.3)  # 0.4945
    assert net.habituation_[0] == pytest.approx(0.4945)
    assert net.habituation_[1] == pytest.approx(0.9 + 0.1 * 1.05 * 0.1 - 0.1)


def test_habituation_decays_towards_one_minus_one_over_kappa_and_stays_in_0_1() -> None:
    net = toy_network(np.stack([vec(0.2), vec(0.8)]))
    for _ in range(200):
        net._step(vec(0.2), None)
    assert net.habituation_[0] == pytest.approx(1 - 1 / 1.05)
    assert np.all((net.habituation_ >= 0) & (net.habituation_ <= 1))


# ------------------------------------------------------------------------- Eq. (update_node)
def test_update_moves_bmu_by_epsilon_b_h_and_neighbours_by_epsilon_n_h_towards_x_and_c() -> None:
    W = np.stack([vec(0.50), vec(0.40), vec(0.10), vec(0.45)])
    Cn = 0.01 * RNG.uniform(size=(4, 1, DIM))  # small: the pose term decides b and s
    h = [0.8, 0.6, 0.5, 0.9]  # h_b = 0.8 >= h_t: update, whatever the activity
    net = toy_network(W, contexts=Cn, habituation=h, edges={(0, 1): 3, (2, 3): 4})
    prev = 3
    C = net.global_context(prev)
    x = vec(0.52)
    assert np.argsort(net.distances(x, C))[:2].tolist() == [0, 3]
    assert net._step(x, prev) == 0
    # b = 0; s = 3 (new edge); neighbours of b: 1 and 3. Node 2 is not connected to b.
    assert net.weights_[0] == pytest.approx(W[0] + 0.2 * 0.8 * (x - W[0]))
    assert net.contexts_[0] == pytest.approx(Cn[0] + 0.2 * 0.8 * (C - Cn[0]))
    assert net.weights_[1] == pytest.approx(W[1] + 0.001 * 0.6 * (x - W[1]))
    assert net.weights_[3] == pytest.approx(W[3] + 0.001 * 0.9 * (x - W[3]))
    assert net.contexts_[1] == pytest.approx(Cn[1] + 0.001 * 0.6 * (C - Cn[1]))
    assert np.array_equal(net.weights_[2], W[2]) and np.array_equal(net.contexts_[2], Cn[2])


def test_frozen_nodes_do_not_move() -> None:
    W = np.stack([vec(0.50), vec(0.40)])
    net = toy_network(W, edges={(0, 1): 0})
    net.frozen_[:2] = True
    net._step(vec(0.52), None)
    assert np.array_equal(net.weights_[:2], W)


# -------------------------------------------------------------------- Eq. (new_node), insertion
def test_insertion_when_activity_and_habituation_are_below_threshold() -> None:
    W = np.stack([vec(0.30), vec(0.10), vec(0.55)])  # for x = 0.40: b = 0, s = 2 (already b's neighbour)
    Cn = 0.05 * RNG.uniform(size=(3, 1, DIM))
    net = toy_network(W, contexts=Cn, habituation=[0.1, 0.1, 0.2], edges={(0, 2): 2})
    prev = 2
    C = net.global_context(prev)
    x = vec(0.40)  # far from every node: a = exp(-d_b) < a_t
    d = net.distances(x, C)
    b, s = 0, 2
    assert np.argsort(d)[:2].tolist() == [b, s] and math.exp(-d[b]) < 0.99
    assert net._step(x, prev) == b
    r = 3  # the first free slot
    assert net.alive_[r] and net.n_nodes_ == 4 and net.n_insertions_ == 1
    assert net.weights_[r] == pytest.approx(0.5 * (x + W[b]))
    assert net.contexts_[r] == pytest.approx(0.5 * (C + Cn[b]))
    # h_r set to 1, then habituated as a neighbour of b in the same step (Algorithm 1's order).
    assert net.habituation_[r] == pytest.approx(1.0 - 0.1)
    # The b-s edge is replaced by r-b and r-s; only edges ending in b age.
    assert edge_set(net) == {(0, 3): 1, (2, 3): 0}
    assert np.array_equal(net.weights_[:3], W)  # no update on an insertion


def test_insertion_reuses_the_lowest_free_slot_and_keeps_other_ids() -> None:
    W = np.stack([vec(0.30), vec(0.10), vec(0.90), vec(0.95)])
    net = toy_network(W, habituation=[0.1] * 4, edges={(2, 3): 0})
    net.alive_[1] = False
    net._step(vec(0.40), None)
    assert net.alive_[1]  # the new node took slot 1
    assert net.weights_[1] == pytest.approx(0.5 * (vec(0.40) + W[0]))
    assert np.array_equal(net.weights_[[0, 2, 3]], W[[0, 2, 3]])


@pytest.mark.parametrize("habituation, x", [(0.5, 0.40), (0.1, 0.30)],
                         ids=["habituation-at-or-above-h_t", "activity-at-or-above-a_t"])
def test_no_insertion_unless_both_activity_and_habituation_are_low(habituation: float, x: float) -> None:
    net = toy_network(np.stack([vec(0.30), vec(0.10)]), habituation=[habituation, 1.0])
    net._step(vec(x), None)
    assert net.n_nodes_ == 2 and net.n_insertions_ == 0


def test_node_cap_stops_insertion() -> None:
    net = toy_network(np.stack([vec(0.30), vec(0.10)]), habituation=[0.1, 0.1],
                      params=GWRParams(max_nodes=2))
    net._step(vec(0.40), None)
    assert net.n_nodes_ == 2
    fitted = SubnodeGWR(GWRParams(max_nodes=12, n_epochs=3)).fit(toy_poses(30))
    assert fitted.n_nodes_ <= 12 and fitted.weights_.shape[0] == 12


# ------------------------------------------------------------------------ ageing and pruning
def test_only_edges_ending_in_the_bmu_age() -> None:
    W = np.stack([vec(0.30), vec(0.32), vec(0.60), vec(0.62)])
    net = toy_network(W, edges={(0, 2): 4, (2, 3): 7, (1, 3): 2})
    net._step(vec(0.30), None)  # b = 0, s = 1
    assert edge_set(net) == {(0, 1): 1, (0, 2): 5, (2, 3): 7, (1, 3): 2}


def test_edges_older_than_max_age_are_removed_with_the_nodes_they_isolate() -> None:
    W = np.stack([vec(0.30), vec(0.32), vec(0.60), vec(0.70)])
    net = toy_network(W, edges={(0, 2): 20, (0, 3): 19}, params=GWRParams(max_nodes=8, max_age=20))
    net._step(vec(0.30), None)  # ages 20 -> 21 > μ_age: removed; 19 -> 20 kept
    assert edge_set(net) == {(0, 1): 1, (0, 3): 20}
    assert not net.alive_[2] and net.alive_[[0, 1, 3]].all()
    assert net.n_nodes_ == 3


def test_a_pinned_node_survives_isolation() -> None:
    W = np.stack([vec(0.30), vec(0.32), vec(0.60)])
    net = toy_network(W, edges={(0, 2): 20})
    net.pinned_[2] = True
    net._step(vec(0.30), None)
    assert (0, 2) not in edge_set(net)
    assert net.alive_[2]


# ------------------------------------------------------------------------ trajectories, ids
@pytest.fixture(scope="module")
def squat() -> np.ndarray:
    return generate("01", "correct", "centered")


def test_trajectory_nodes_stay_alive_and_keep_their_slots(squat: np.ndarray) -> None:
    net = SubnodeGWR(random_state=0).fit(squat)
    traj = net.trajectories_["squat"]
    assert len(traj) == len(squat)
    assert net.alive_[traj].all() and net.pinned_[traj].all()
    # The slots still hold the poses they were recorded for.
    err = np.linalg.norm(net.reference_poses() - squat[..., :2], axis=2)
    assert err.mean() < 2.0
    before = net.weights_[traj].copy()
    net.add_exercise(squat[::-1].copy(), "reverse_squat")
    assert net.alive_[traj].all()
    assert np.array_equal(net.weights_[traj], before)
    assert np.array_equal(net.trajectories_["squat"], traj)


def test_a_deep_copied_network_learns_exactly_like_the_original(squat: np.ndarray) -> None:
    # weights_ and contexts_ are views into one node block; a copy must keep them so, or updates
    # and insertions in the copy write to arrays the distances never read.
    original = SubnodeGWR().fit(squat)
    clone = copy.deepcopy(original)
    for net in (original, clone):
        net.add_exercise(squat[::-1].copy(), "reverse_squat")
    assert np.array_equal(clone.weights_, original.weights_)
    assert np.array_equal(clone.contexts_, original.contexts_)
    assert np.array_equal(clone.trajectories_["reverse_squat"], original.trajectories_["reverse_squat"])


@pytest.mark.parametrize("n_contexts", [1, 3])
def test_an_independent_per_node_loop_of_algorithm_1_learns_the_same_network(squat: np.ndarray,
                                                                            n_contexts: int) -> None:
    # tests/naive_gwr.py is written node by node from the paper, like the public toolboxes.
    params = GWRParams(n_contexts=n_contexts, n_epochs=4)
    naive = NaiveGWR(params).fit(squat)
    fast = GrowingNetwork(params).fit(squat)
    assert naive.n_nodes() == fast.n_nodes_ and naive.n_insertions == fast.n_insertions_
    assert naive.trajectory == fast.last_epoch_bmus_.tolist()
    for i, w in enumerate(naive.weights):
        assert (w is not None) == bool(fast.alive_[i])
        if w is not None:
            assert w == pytest.approx(fast.weights_[i], abs=1e-9)
            assert naive.habituation[i] == pytest.approx(fast.habituation_[i], abs=1e-12)
            assert {j: a for j, a in naive.edges[i].items()} == \
                {int(j): int(fast.edges_[i, j]) for j in np.flatnonzero(fast.edges_[i] >= 0)}


def test_two_fits_with_the_same_seed_are_identical(squat: np.ndarray) -> None:
    a = SubnodeGWR(random_state=5).fit(squat)
    b = SubnodeGWR(random_state=5).fit(squat)
    for name in ("weights_", "contexts_", "habituation_", "alive_", "edges_"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.trajectories_["squat"], b.trajectories_["squat"])


def test_random_state_none_starts_from_the_first_two_samples() -> None:
    # With epsilon_n = 0 neither step moves a node: x0 matches w0 exactly, x1 matches w1 exactly.
    X = toy_poses(2, seed=11)
    net = GrowingNetwork(GWRParams(n_epochs=1, epsilon_n=0.0)).fit(X)
    assert net.to_poses(net.weights_[:2]) == pytest.approx(X, abs=1e-9)
    assert net.n_nodes_ == 2


# ------------------------------------------------------------------------------- validation
@pytest.mark.parametrize("name, value", [("a_t", 1.3), ("h_t", 0.0), ("epsilon_b", -0.1), ("beta", 2.0),
                                         ("n_contexts", 0), ("max_nodes", 1), ("n_epochs", 0),
                                         ("max_age", 0), ("tau_b", float("nan"))])
def test_bad_parameters_raise_value_error_naming_them(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=name):
        SubnodeGWR(GWRParams(**{name: value})).fit(toy_poses(3))


@pytest.mark.parametrize("kwargs, name", [({"selection": "best"}, "selection"),
                                          ({"learning_trigger": "sometimes"}, "learning_trigger")])
def test_bad_subnode_options_raise_value_error_naming_them(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        SubnodeGWR(**kwargs).fit(toy_poses(3))


@pytest.mark.parametrize("X", [np.zeros((5, 24, 2)), np.zeros((1, 25, 2)), np.full((3, 25, 2), np.nan)],
                         ids=["wrong-joints", "one-frame", "nan"])
def test_bad_input_sequences_raise_value_error(X: np.ndarray) -> None:
    with pytest.raises(ValueError, match="X"):
        GrowingNetwork().fit(X)


@pytest.mark.parametrize("use", [
    lambda m: m.bmus(toy_poses(3)), lambda m: m.nearest_node(toy_poses(1)[0]),
    lambda m: m.reference_poses(), lambda m: m.score(toy_poses(3)), lambda m: m.learn_user("u1", toy_poses(3)),
], ids=["bmus", "nearest_node", "reference_poses", "score", "learn_user"])
def test_using_an_unfitted_network_raises_not_fitted_error(use) -> None:
    with pytest.raises(NotFittedError):
        use(SubnodeGWR())


@pytest.mark.parametrize("use", [lambda: GammaGWR().successor(0), lambda: EpisodicGWR().recall_next(0)],
                         ids=["gamma-successor", "episodic-recall"])
def test_variant_predictions_before_fit_raise_not_fitted_error(use) -> None:
    with pytest.raises(NotFittedError):
        use()
