"""The growth machinery of Algorithm 1 (alg:sgwr-algorithm), shared by every GWR variant.

Nodes live in fixed slots of ``(max_nodes, n_features)`` arrays so that a node's id (its slot) is
stable for its whole life: stored trajectories keep pointing at the same nodes however the network
grows or prunes elsewhere (docs/design.md, resolution 6). Removed slots are reused by later insertions.

Inputs are poses of shape ``(n_frames, 25, 2)`` (or ``(n_frames, 25, 3)`` with confidences) in
pixels; the network learns them normalised by the frame size, as the paper does ("key points are
normalized according to the image dimensions"), so the activity threshold ``a_t`` of the paper's
table applies unchanged.
"""
from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from gwr.body25 import N_JOINTS
from gwr.params import GWRParams

logger = logging.getLogger(__name__)

NO_EDGE = -1


class NotFittedError(RuntimeError):
    """Raised when a network is used before ``fit``."""


def as_poses(X: Any, name: str = "X") -> np.ndarray:
    """Check a pose sequence and return its ``(n_frames, 25, 2)`` pixel coordinates as float64."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 3 or X.shape[1] != N_JOINTS or X.shape[2] not in (2, 3):
        raise ValueError(f"{name} must have shape (n_frames, {N_JOINTS}, 2 or 3), got {X.shape}")
    if X.shape[0] < 2:
        raise ValueError(f"{name} needs at least 2 frames, got {X.shape[0]}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return X[:, :, :2]


class GrowingNetwork:
    """Grow-When-Required network with K recurrent contexts (Algorithm 1).

    Parameters
    ----------
    params : GWRParams, default=GWRParams()
        Hyper-parameters; checked at ``fit``.
    random_state : int or None, default=None
        ``None`` initialises the first two nodes with the first two samples, as Algorithm 1
        line 1 does; an integer picks two random samples instead (the paper's text), seeded.

    Attributes
    ----------
    weights_ : ndarray of shape (max_nodes, n_features)
        Node weights ``w_j`` (normalised coordinates); rows of dead slots are meaningless.
    contexts_ : ndarray of shape (max_nodes, K, n_features)
        Node contexts ``c_{j,k}``.
    habituation_ : ndarray of shape (max_nodes,)
        Habituation counters ``h_j`` (Eq. habituation).
    alive_ : ndarray of shape (max_nodes,), bool
        Which slots hold a node.
    edges_ : ndarray of shape (max_nodes, max_nodes), int
        Edge ages, symmetric; ``-1`` where there is no edge.
    pinned_ : ndarray of shape (max_nodes,), bool
        Nodes referenced by a stored trajectory: never pruned.
    frozen_ : ndarray of shape (max_nodes,), bool
        Nodes whose weights no longer move (those of earlier exercises when another is added).
    n_insertions_ : int
        Nodes inserted during training.
    """

    default_n_contexts = 1

    def __init__(self, params: GWRParams | None = None, *, random_state: int | None = None) -> None:
        self.params = params
        self.random_state = random_state

    # ------------------------------------------------------------------ set-up
    def _resolved_params(self) -> GWRParams:
        p = self.params if self.params is not None else GWRParams(n_contexts=self.default_n_contexts)
        return p.validate()

    @property
    def scale_(self) -> np.ndarray:
        """Per-feature scale from pixels to the normalised space, shape (50,)."""
        p = self.params_
        return np.tile(np.array([p.width, p.height], dtype=np.float64), N_JOINTS)

    def to_features(self, X: np.ndarray) -> np.ndarray:
        """Poses (..., 25, 2) in pixels to feature vectors (..., 50) in [0, 1]."""
        X = np.asarray(X, dtype=np.float64)[..., :2]
        return X.reshape(X.shape[:-2] + (2 * N_JOINTS,)) / self.scale_

    def to_poses(self, F: np.ndarray) -> np.ndarray:
        """Feature vectors (..., 50) back to poses (..., 25, 2) in pixels."""
        F = np.asarray(F, dtype=np.float64) * self.scale_
        return F.reshape(F.shape[:-1] + (N_JOINTS, 2))

    def _init_state(self, F: np.ndarray) -> None:
        p = self.params_
        cap, dim, K = p.max_nodes, F.shape[1], p.n_contexts
        # Weights and contexts share one (cap, 1 + K, dim) block so that a distance or an update
        # touches both in one vectorised operation; weights_ and contexts_ are views of it.
        self._nodes = np.zeros((cap, 1 + K, dim))  # Algorithm 1 line 1: empty contexts
        self.habituation_ = np.ones(cap)
        self.alive_ = np.zeros(cap, dtype=bool)
        self.edges_ = np.full((cap, cap), NO_EDGE, dtype=np.int32)
        self.pinned_ = np.zeros(cap, dtype=bool)
        self.frozen_ = np.zeros(cap, dtype=bool)
        if self.random_state is None:
            first = (0, 1)
        else:
            first = tuple(np.random.default_rng(self.random_state).choice(len(F), 2, replace=False))
        self.weights_[:2] = F[list(first)]
        self.alive_[:2] = True
        self.n_insertions_ = 0
        self._high = 2  # slots [0, _high) may be alive: distances are computed over these only
        self._derive()

    def _derive(self) -> None:
        """Caches of the hot path, recomputed from the learned state at the start of every pass
        (so state set by hand between calls is honoured); training keeps them up to date."""
        p = self.params_
        self._alpha = np.array((p.alpha0,) + p.context_weights)
        self._n_alive = int(self.alive_.sum())
        self._target = np.zeros(self._nodes.shape[1:])  # (1 + K, dim): x(t) and C_k(t) side by side
        self._diff = np.empty_like(self._nodes)  # scratch for distances: no allocation per step
        self._norms = np.empty(self._nodes.shape[:2])
        # A step touches the BMU and its neighbours together, laid out as [b, n_1, n_2, ...]: the
        # slots (a buffer sliced to the neighbourhood) and, position by position, ε of Eq.
        # (update_node) and τ·κ, τ of Eq. (habituation), ε_b / τ_b first and ε_n / τ_n after.
        cap = self._nodes.shape[0]
        self._hood = np.empty(cap + 1, dtype=np.intp)
        self._rates = self._per_position(p.epsilon_b, p.epsilon_n, cap)
        self._tau_kappa = self._per_position(p.tau_b * p.kappa, p.tau_n * p.kappa, cap)
        self._tau = self._per_position(p.tau_b, p.tau_n, cap)

    @staticmethod
    def _per_position(bmu: float, neighbour: float, cap: int) -> np.ndarray:
        out = np.full(cap + 1, neighbour)
        out[0] = bmu
        return out

    @property
    def weights_(self) -> np.ndarray:
        """Node weights, a view into the node block (a copy of the network stays consistent)."""
        return self._nodes[:, 0, :]

    @property
    def contexts_(self) -> np.ndarray:
        return self._nodes[:, 1:, :]

    def _check_fitted(self) -> None:
        if not hasattr(self, "_nodes"):
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet: call fit first")

    @property
    def n_nodes_(self) -> int:
        return int(self.alive_.sum())

    # ----------------------------------------------------------------- one step
    def global_context(self, prev_bmu: int | None, x: np.ndarray | None = None, *,
                       out: np.ndarray | None = None) -> np.ndarray:
        """``C_k(t) = β·c_{b,k} + (1−β)·c_{b,k−1}`` of the previous BMU, ``c_{b,0} = w_b``.

        Algorithm 1's "update global context" line (docs/design.md, resolution 3), computed before
        the BMU search. At the start of a sequence (``prev_bmu`` None) there is no previous
        activation: the sample ``x`` is its own context, as if the sequence started at rest. The
        zeros of an "empty" context would favour the nodes whose contexts have the smallest norm,
        and the first frame's BMU, a trajectory's step 0, would be an arbitrary node.
        ``out`` (K, dim) receives the result (training writes it into its target, no allocation).
        """
        block = self._nodes
        if out is None:
            out = np.empty((block.shape[1] - 1, block.shape[2]))
        if prev_bmu is None:
            out[...] = 0.0 if x is None else x
            return out
        node = block[prev_bmu]  # rows: w_b = c_{b,0}, c_{b,1}, ..., c_{b,K}
        beta = self.params_.beta
        np.multiply(node[1:], beta, out=out)
        out += (1.0 - beta) * node[:-1]
        return out

    def distances(self, x: np.ndarray, C: np.ndarray) -> np.ndarray:
        """Eq. (distance) for every slot in use; ``inf`` for dead slots."""
        target = np.concatenate((np.asarray(x)[None], C), axis=0)
        return self._distances_to(target)

    def _distances_to(self, target: np.ndarray) -> np.ndarray:
        """Eq. (distance) to ``target`` (1 + K, dim) = x(t), C_1..C_K(t) for the slots in use.

        Each squared norm is the difference's ``vecdot`` with itself, the dot product
        ``np.linalg.norm`` takes of one vector, so every node's ``‖x − w_j‖`` and ``‖C_k − c_{j,k}‖``
        is bitwise what a per-node loop calling ``np.linalg.norm`` computes.
        """
        h = self._high
        if self._diff.shape != self._nodes.shape:  # the node block was replaced by hand
            self._derive()
        diff, norms = self._diff[:h], self._norms[:h]
        diff[...] = target  # a broadcast copy then a flat subtraction: faster than a broadcasting one
        np.subtract(self._nodes[:h], diff, out=diff)
        np.vecdot(diff, diff, out=norms)
        np.sqrt(norms, out=norms)
        d = np.dot(norms, self._alpha)
        d[~self.alive_[:h]] = np.inf  # dead slots never win
        return d

    def _best_two(self, d: np.ndarray) -> tuple[int, int]:
        """Eq. (bmu): the best and second-best matching nodes."""
        b = int(d.argmin())  # the first of equal distances, as a loop over nodes would find it
        d_b, d[b] = d[b], np.inf
        s = int(d.argmin())
        d[b] = d_b
        return b, s

    def _connect(self, i: int, j: int) -> None:
        self.edges_[i, j] = self.edges_[j, i] = 0

    def _step(self, x: np.ndarray, prev_bmu: int | None, *, learn: bool = True) -> int:
        """One iteration of Algorithm 1's inner loop; returns the BMU."""
        p = self.params_
        target = self._target
        target[0] = x
        self.global_context(prev_bmu, x, out=target[1:])
        d = self._distances_to(target)
        b, s = self._best_two(d)
        if not learn:
            return b
        # Edge between BMU and second BMU, age 0. Resolution: the age is reset whenever b and s
        # fire together (Marsland's GWR and the public toolboxes), not only when the edge is new.
        edges = self.edges_
        self._connect(b, s)
        activity = math.exp(-float(d[b]))  # Eq. (activity)
        insert = activity < p.a_t and self.habituation_[b] < p.h_t and self._n_alive < p.max_nodes
        if insert:
            r = self._insert(target, b)
            edges[b, s] = edges[s, b] = NO_EDGE
            self._connect(r, b)
            self._connect(r, s)
        row = edges[b]  # a view: the BMU's edge ages
        linked = row >= 0
        neighbours = linked.nonzero()[0]
        hood = self._hood[: neighbours.size + 1]  # [b, neighbours...]
        hood[0] = b
        hood[1:] = neighbours
        h = self.habituation_[hood]
        if not insert:
            self._update(target, hood, h)
        # Age the edges ending in the BMU (resolution 6: only those, every step); the age matrix
        # is symmetric, so the BMU's column is its aged row.
        row += linked
        edges[:, b] = row
        self._habituate(hood, h)
        self._prune(b, row)
        return b

    def _insert(self, target: np.ndarray, b: int) -> int:
        """Eq. (new_node): ``w_r = (x + w_b)/2``, ``c_r = (C + c_b)/2`` for every k, ``h_r = 1``."""
        r = int(np.flatnonzero(~self.alive_)[0])
        self._nodes[r] = 0.5 * (target + self._nodes[b])
        self.habituation_[r] = 1.0
        self.alive_[r] = True
        self._n_alive += 1
        self.pinned_[r] = self.frozen_[r] = False
        self.edges_[r, :] = NO_EDGE
        self.edges_[:, r] = NO_EDGE
        self._high = max(self._high, r + 1)
        self.n_insertions_ += 1
        return r

    def _update(self, target: np.ndarray, hood: np.ndarray, h: np.ndarray) -> None:
        """Eq. (update_node) with the sign of docs/design.md resolution 1: ``Δw = ε·h·(x − w)``.

        ``hood`` is the BMU then its neighbours, ``h`` their habituation; ε is ε_b for the BMU and
        ε_n for the neighbours. Weight and contexts of all of them move in one vectorised step
        (one block per node); frozen nodes do not move (their rate is 0).
        """
        rate = h * self._rates[: hood.size]
        rate[self.frozen_[hood]] = 0.0
        moved = self._nodes.take(hood, axis=0)
        step = target - moved
        step *= rate[:, None, None]
        moved += step
        self._nodes[hood] = moved

    def _habituate(self, hood: np.ndarray, h: np.ndarray) -> None:
        """Eq. (habituation): ``Δh = τ·κ·(1 − h) − τ`` with τ_b for the BMU, τ_n for neighbours.

        ``hood`` is the BMU then its neighbours, ``h`` their habituation (updated in place).
        ``h' = h·(1 − τκ) + τ(κ − 1)`` stays within [0, 1] for τκ ≤ 1, so no clipping is needed;
        it decays towards ``1 − 1/κ``.
        """
        m = hood.size
        h += self._tau_kappa[:m] * (1.0 - h) - self._tau[:m]
        self.habituation_[hood] = h

    def _prune(self, b: int, ages: np.ndarray) -> None:
        """Remove the BMU's edges older than μ_age, then the nodes left without an edge.

        ``ages`` is the BMU's row of edge ages (``-1`` where there is none). Only the BMU's
        edges age, so only the BMU and its neighbours can become isolated; pinned nodes (in a
        stored trajectory) are kept even when isolated (resolution 6).
        """
        max_age = self.params_.max_age
        if np.maximum.reduce(ages) <= max_age:
            return
        old = np.flatnonzero(ages > max_age)
        self.edges_[b, old] = NO_EDGE
        self.edges_[old, b] = NO_EDGE
        candidates = np.concatenate(([b], old))
        isolated = candidates[~np.any(self.edges_[candidates] >= 0, axis=1) & ~self.pinned_[candidates]]
        if isolated.size:
            self._remove(isolated)

    def _remove(self, nodes: np.ndarray) -> None:
        self.alive_[nodes] = False
        self._n_alive = int(self.alive_.sum())
        self.edges_[nodes, :] = NO_EDGE
        self.edges_[:, nodes] = NO_EDGE
        self._on_remove(nodes)

    def _on_remove(self, nodes: np.ndarray) -> None:
        """Hook for variants that keep per-node state (the Episodic-GWR's temporal links)."""

    def _on_bmu(self, prev_bmu: int | None, b: int) -> None:
        """Hook called after each training step with the previous and the current BMU."""

    # ------------------------------------------------------------------ training
    def _train(self, F: np.ndarray, n_epochs: int) -> list[int]:
        """Run ``n_epochs`` passes over ``F``; return the BMUs of the last epoch (Eq. store_exercise)."""
        last: list[int] = []
        self._derive()
        for epoch in range(n_epochs):
            prev: int | None = None  # a new pass starts a new sequence: empty global context
            record = epoch == n_epochs - 1
            for x in F:
                b = self._step(x, prev)
                self._on_bmu(prev, b)
                if record:
                    last.append(b)
                    # Pin at once: a node of the trajectory being recorded must not be pruned later
                    # in the same epoch, or the stored trajectory would point at a dead slot.
                    self.pinned_[b] = True
                prev = b
        return last

    def fit(self, X: Any) -> "GrowingNetwork":
        """Learn a pose sequence ``X`` of shape (n_frames, 25, 2) in pixels."""
        self.params_ = self._resolved_params()
        F = self.to_features(as_poses(X))
        self._init_state(F)
        self._fit_features(F)
        logger.debug("%s: %d nodes after %d epochs on %d frames", type(self).__name__,
                     self.n_nodes_, self.params_.n_epochs, len(F))
        return self

    def _fit_features(self, F: np.ndarray) -> None:
        self.last_epoch_bmus_ = np.array(self._train(F, self.params_.n_epochs), dtype=np.int64)

    def bmus(self, X: Any) -> np.ndarray:
        """BMUs of a sequence with the recurrent context, without learning."""
        self._check_fitted()
        F = self.to_features(as_poses(X))
        out = np.empty(len(F), dtype=np.int64)
        self._derive()
        prev: int | None = None
        for t, x in enumerate(F):
            prev = out[t] = self._step(x, prev, learn=False)
        return out

    def nearest_node(self, pose: np.ndarray) -> int:
        """The node whose weight is nearest to one pose (25, 2) in pixels, context ignored."""
        self._check_fitted()
        x = self.to_features(pose)
        d = np.linalg.norm(self.weights_[: self._high] - x, axis=1)
        d[~self.alive_[: self._high]] = np.inf
        return int(np.argmin(d))

    def node_poses(self, nodes: np.ndarray) -> np.ndarray:
        """Weights of ``nodes`` as poses (len, 25, 2) in pixels."""
        return self.to_poses(self.weights_[np.asarray(nodes)])
