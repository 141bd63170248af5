"""The tests' per-node reference, and the baseline of ``bench/bench_gwr.py``: Algorithm 1 written
as a plain per-node Python loop.

This is the style of the public GWR toolboxes (one ``compute_distance`` call per node in a
``for`` loop, nodes as Python lists of arrays, neighbours looked up and updated one by one, a
scan over all nodes for isolated ones after every step). It implements the *same* algorithm
as :class:`gwr.network.GrowingNetwork` — the same initialisation, global context, Eq.
(distance), insertion and update rules, ageing of the BMU's edges only, pruning, stable node
ids and the last-epoch trajectory — so that timing the two compares implementations, not
algorithms, and so that the tests can check the vectorised network against it node by node.
"""
from __future__ import annotations

import math

import numpy as np

from gwr.params import GWRParams


class NaiveGWR:
    """Per-node-loop Grow-When-Required network with K contexts (Algorithm 1)."""

    def __init__(self, params: GWRParams | None = None) -> None:
        self.params = (params or GWRParams()).validate()
        p = self.params
        self.alphas = [p.alpha0] + list(p.context_weights)

    # --------------------------------------------------------------------- node helpers
    def compute_distance(self, i: int, x: np.ndarray, context: list[np.ndarray]) -> float:
        d = self.alphas[0] * np.linalg.norm(x - self.weights[i])
        for k in range(self.params.n_contexts):
            d += self.alphas[k + 1] * np.linalg.norm(context[k] - self.contexts[i][k])
        return float(d)

    def find_bmus(self, x: np.ndarray, context: list[np.ndarray]) -> tuple[int, int, float]:
        best, second = -1, -1
        d_best, d_second = math.inf, math.inf
        for i in range(len(self.weights)):
            if self.weights[i] is None:
                continue
            d = self.compute_distance(i, x, context)
            if d < d_best:
                best, second, d_second, d_best = i, best, d_best, d
            elif d < d_second:
                second, d_second = i, d
        return best, second, d_best

    def global_context(self, prev: int | None, dim: int) -> list[np.ndarray]:
        K, beta = self.params.n_contexts, self.params.beta
        if prev is None:  # the start of a sequence: the sample is its own context
            return [self._x.copy() for _ in range(K)]
        out = []
        for k in range(K):
            lower = self.weights[prev] if k == 0 else self.contexts[prev][k - 1]
            out.append(beta * self.contexts[prev][k] + (1.0 - beta) * lower)
        return out

    def connect(self, i: int, j: int) -> None:
        self.edges[i][j] = 0
        self.edges[j][i] = 0

    def disconnect(self, i: int, j: int) -> None:
        self.edges[i].pop(j, None)
        self.edges[j].pop(i, None)

    def n_nodes(self) -> int:
        return sum(1 for w in self.weights if w is not None)

    def add_node(self, x: np.ndarray, context: list[np.ndarray], b: int) -> int:
        w = 0.5 * (x + self.weights[b])
        c = [0.5 * (context[k] + self.contexts[b][k]) for k in range(self.params.n_contexts)]
        for r in range(len(self.weights)):
            if self.weights[r] is None:
                break
        else:
            r = len(self.weights)
            self.weights.append(None)
            self.contexts.append(None)
            self.habituation.append(1.0)
            self.edges.append({})
            self.pinned.append(False)
        self.weights[r], self.contexts[r], self.habituation[r] = w, c, 1.0
        self.edges[r], self.pinned[r] = {}, False
        self.n_insertions += 1
        return r

    def update_node(self, i: int, rate: float, x: np.ndarray, context: list[np.ndarray]) -> None:
        step = rate * self.habituation[i]
        self.weights[i] = self.weights[i] + step * (x - self.weights[i])
        for k in range(self.params.n_contexts):
            self.contexts[i][k] = self.contexts[i][k] + step * (context[k] - self.contexts[i][k])

    def habituate(self, i: int, tau: float) -> None:
        self.habituation[i] += tau * self.params.kappa * (1.0 - self.habituation[i]) - tau

    def remove_isolated_nodes(self) -> None:
        for i in range(len(self.weights)):
            if self.weights[i] is not None and not self.edges[i] and not self.pinned[i]:
                self.weights[i] = self.contexts[i] = None

    # ------------------------------------------------------------------------ training
    def step(self, x: np.ndarray, prev: int | None) -> int:
        p = self.params
        self._x = x
        context = self.global_context(prev, len(x))
        b, s, d_b = self.find_bmus(x, context)
        self.connect(b, s)
        if math.exp(-d_b) < p.a_t and self.habituation[b] < p.h_t and self.n_nodes() < p.max_nodes:
            r = self.add_node(x, context, b)
            self.disconnect(b, s)
            self.connect(r, b)
            self.connect(r, s)
        else:
            self.update_node(b, p.epsilon_b, x, context)
            for n in list(self.edges[b]):
                self.update_node(n, p.epsilon_n, x, context)
        for n in list(self.edges[b]):
            self.edges[b][n] += 1
            self.edges[n][b] += 1
        self.habituate(b, p.tau_b)
        for n in self.edges[b]:
            self.habituate(n, p.tau_n)
        for n in list(self.edges[b]):
            if self.edges[b][n] > p.max_age:
                self.disconnect(b, n)
        self.remove_isolated_nodes()
        return b

    def fit(self, X: np.ndarray) -> "NaiveGWR":
        """Learn poses ``X`` (n_frames, 25, 2|3) in pixels; sets ``trajectory`` (last-epoch BMUs)."""
        p = self.params
        X = np.asarray(X, dtype=np.float64)[:, :, :2]
        scale = np.tile([float(p.width), float(p.height)], X.shape[1])
        samples = [frame.reshape(-1) / scale for frame in X]
        K = p.n_contexts
        self.weights = [samples[0].copy(), samples[1].copy()]
        self.contexts = [[np.zeros(len(scale)) for _ in range(K)] for _ in range(2)]
        self.habituation = [1.0, 1.0]
        self.edges: list[dict[int, int]] = [{}, {}]
        self.pinned = [False, False]
        self.n_insertions = 0
        self.trajectory: list[int] = []
        for epoch in range(p.n_epochs):
            prev = None
            for x in samples:
                b = self.step(x, prev)
                if epoch == p.n_epochs - 1:
                    self.trajectory.append(b)
                    self.pinned[b] = True
                prev = b
        return self
