"""Finished reps seen whole: each rep's frames placed again by the Viterbi path within a few steps of
the live phases (:func:`gwr.phase.refine`), for the reps of several robots at once.

The live service's reps end at any time, several in one round of a fleet (all of them, when the
robots move in step). Their frames' costs are worked out in one call (:meth:`gwr.phase.PhaseReference.costs`,
row by row, so each rep gets the numbers it gets alone); each rep's path is then
:func:`gwr.phase_kernels.viterbi`'s.
"""
from __future__ import annotations

import math
from itertools import pairwise
from typing import Any

import numpy as np

from gwr.parts import PartObserver, displacements
from gwr.phase_kernels import viterbi


def window_costs(ref: Any, disp: np.ndarray, seen: np.ndarray, departure: np.ndarray, around: np.ndarray,
                 window_steps: float) -> np.ndarray:
    """Each frame's costs (n, n_states) at the states within ``window_steps`` of its phase ``around``
    (n,) only, +inf elsewhere: what a path kept near known phases needs, at a fraction of the work
    (each state's cost is what it is alone: gwr.phase_kernels)."""
    costs = np.full((len(disp), ref.n_states), np.inf)
    if not len(disp):
        return costs
    # gathered from a few more states than the window holds
    reach = math.ceil(window_steps * ref.params.substeps) + 1
    centre = np.clip(np.nan_to_num(around * ref.params.substeps), -reach - 1, ref.n_states + reach)
    idx = np.rint(centre).astype(np.intp)[:, None] + np.arange(-reach, reach + 1)
    states = np.clip(idx, 0, ref.n_states - 1)
    inside = (idx == states) & (np.abs(ref.states[states] - around[:, None]) <= window_steps)
    rows = np.broadcast_to(np.arange(len(disp))[:, None], idx.shape)
    costs[rows[inside], states[inside]] = ref.costs(disp, seen, departure, states=states)[inside]
    return costs


def refine_many(refs: list[Any], keypoints: list[np.ndarray], standings: list[np.ndarray], stamps: list[np.ndarray],
                scales: list[float], arounds: list[np.ndarray], window_steps: float = 8.0) -> list[np.ndarray]:
    """:func:`gwr.phase.refine` of each rep: ``refs[i]`` (a :class:`gwr.phase.PhaseReference`),
    its frames (n_i, 25, 3), the person's standing pose, stamps (n_i,), scale and live phases (n_i,)."""
    out: list[np.ndarray | None] = [None] * len(refs)
    groups: dict[int, list[int]] = {}
    for i, r in enumerate(refs):
        groups.setdefault(id(r), []).append(i)
    for reps in groups.values():
        ref = refs[reps[0]]
        kps = [np.asarray(keypoints[i], dtype=np.float64) for i in reps]
        around = np.concatenate([np.asarray(arounds[i], dtype=np.float64) for i in reps])
        kp = np.concatenate(kps)
        costs = np.full((len(kp), ref.n_states), np.inf)
        if len(kp):
            # each rep's displacements from its person's origin (row by row: the same bits as all at once)
            measured = []
            for i, k in zip(reps, kps):
                if len(k):
                    observer = PartObserver(standings[i], scales[i], ref.part_range)
                    disp, seen, departure = displacements(k, [observer] * len(k))
                    measured.append((disp, seen, ref.held(departure, stamps[i])))
            disp, seen, departure = (np.concatenate(parts) for parts in zip(*measured))
            costs = window_costs(ref, disp, seen, departure, around, window_steps)
        bounds = np.cumsum([0] + [len(k) for k in kps])
        each = [costs[a:b] for a, b in pairwise(bounds)]
        for i, c in zip(reps, each):
            out[i] = ref.states[viterbi(ref, c, np.asarray(stamps[i], dtype=np.float64),
                                        np.flatnonzero(np.isfinite(c[0])))]
    return out  # type: ignore[return-value]
