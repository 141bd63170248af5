"""Gamma-GWR: K = 5 recurrent contexts and successor prediction by context (Eq. merge)."""
from __future__ import annotations

from typing import Any

import numpy as np

from gwr.network import GrowingNetwork

SUCCESSORS = ("weight", "merge")


class GammaGWR(GrowingNetwork):
    """Gamma-GWR (Parisi et al.) with chained successor prediction.

    Parameters
    ----------
    params : GWRParams, default=GWRParams(n_contexts=5)
    random_state : int or None, default=None
    successor : {"weight", "merge"}, default="weight"
        Eq. (merge) as docs/design.md resolution 7 reads it, ``"weight"``:
        ``v = argmin_j ‖w_u − c_{j,1}‖``. ``"merge"`` builds the merge vectors of ``u`` as the
        global context it would hand on, ``C_k(u) = β·c_{u,k} + (1−β)·c_{u,k−1}`` (resolution 3),
        and compares them with every node's contexts, weighted by α_k as in Eq. (distance); it
        carries the direction of motion, so rising and falling through the same pose are told apart.

    A node seen over a held pose learns a context equal to its own weight and so predicts itself:
    chained prediction then stays on it, the looping the paper reports at a halting point.
    """

    default_n_contexts = 5

    def __init__(self, params: Any = None, *, random_state: int | None = None,
                 successor: str = "weight") -> None:
        super().__init__(params, random_state=random_state)
        self.successor_rule = successor

    def successor(self, u: int) -> int:
        """Eq. (merge): the predicted next node after ``u``."""
        self._check_fitted()
        h = self._high
        if self.successor_rule == "weight":
            diff = self.contexts_[:h, 0, :] - self.weights_[u]
            d = np.einsum("ij,ij->i", diff, diff)
        elif self.successor_rule == "merge":
            diff = self.contexts_[:h] - self.global_context(u)
            d = np.sqrt(np.einsum("ikj,ikj->ik", diff, diff)) @ self._alpha[1:]
        else:
            raise ValueError(f"successor={self.successor_rule!r} must be one of {', '.join(SUCCESSORS)}")
        return int(np.argmin(np.where(self.alive_[:h], d, np.inf)))

    def predict_chain(self, start: int, n_steps: int) -> np.ndarray:
        """``n_steps`` nodes predicted one after the other from node ``start`` (not included)."""
        out = np.empty(n_steps, dtype=np.int64)
        node = start
        for i in range(n_steps):
            node = out[i] = self.successor(node)
        return out
