"""Finished reps seen whole: each rep's frames placed again by the Viterbi path within a few steps of
the live phases (:func:`gwr.phase.refine`), for the reps of several robots at once.

The live service's reps end at any time, several in one round of a fleet (all of them, when the
robots move in step). Their frames' costs are worked out in one call (:meth:`gwr.phase.PhaseReference.costs`,
row by row), and their Viterbi paths step the reps' frames together (:func:`viterbi_many`): each
frame of each rep takes the moves, the scores and the first largest of :func:`gwr.phase_kernels.viterbi`,
worked out over the states any rep of the round can be in at that frame (the others' windows are
-inf for it, as they are alone), so each rep gets the path it gets alone; a rep alone takes
:func:`gwr.phase_kernels.viterbi` itself.
"""
from __future__ import annotations

import math
from itertools import pairwise
from typing import Any

import numpy as np

from gwr.parts import PartObserver, displacements
from gwr.phase_kernels import _backtrack, viterbi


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
            # each frame's cost at the states of its window only (each state's cost is what it is
            # alone: gwr.phase_kernels), gathered from a few more states than the window holds
            reach = math.ceil(window_steps * ref.params.substeps) + 1
            centre = np.clip(np.nan_to_num(around * ref.params.substeps), -reach - 1, ref.n_states + reach)
            idx = np.rint(centre).astype(np.intp)[:, None] + np.arange(-reach, reach + 1)
            states = np.clip(idx, 0, ref.n_states - 1)
            inside = (idx == states) & (np.abs(ref.states[states] - around[:, None]) <= window_steps)
            rows = np.broadcast_to(np.arange(len(kp))[:, None], idx.shape)
            # each rep's displacements from its person's origin (row by row: the same bits as all at once)
            measured = [displacements(k, [PartObserver(standings[i], scales[i], ref.part_range)] * len(k))
                        for i, k in zip(reps, kps) if len(k)]
            disp, seen, departure = (np.concatenate(parts) for parts in zip(*measured))
            costs[rows[inside], states[inside]] = ref.costs(disp, seen, departure, states=states)[inside]
        bounds = np.cumsum([0] + [len(k) for k in kps])
        each = [costs[a:b] for a, b in pairwise(bounds)]
        paths = viterbi_many(ref, each, [np.asarray(stamps[i], dtype=np.float64) for i in reps],
                             [np.flatnonzero(np.isfinite(c[0])) for c in each])
        for i, path in zip(reps, paths):
            out[i] = ref.states[path]
    return out  # type: ignore[return-value]


def viterbi_many(ref: Any, costs: list[np.ndarray], t: list[np.ndarray], first: list[np.ndarray]) -> list[np.ndarray]:
    """:func:`gwr.phase_kernels.viterbi` of each recording's costs (n_i, n_states), stamps and first
    states along ``ref``; those whose path it works out over every state (no finite path within
    the windows), and a recording alone, take it."""
    out: list[np.ndarray | None] = [None] * len(costs)
    emits, spans, rows = [], [], []
    for i, c in enumerate(costs):
        emit = -np.where(np.isnan(c), np.inf, c) / ref.params.sigma_px
        finite = np.isfinite(emit)
        if len(costs) > 1 and len(c) > 1 and finite.any(axis=1).all():
            rows.append(i)
            emits.append(emit)
            spans.append(np.stack((finite.argmax(axis=1), emit.shape[1] - finite[:, ::-1].argmax(axis=1)), axis=1))
    if len(rows) > 1:
        scores, backs = _forward_many(ref, emits, [t[i] for i in rows], [first[i] for i in rows], spans)
        for i, score, back in zip(rows, scores, backs):
            if score.max() > -np.inf:
                out[i] = _backtrack(score, back)
    return [viterbi(ref, c, ti, f) if path is None else path for c, ti, f, path in zip(costs, t, first, out)]


def _forward_many(ref: Any, emits: list[np.ndarray], t: list[np.ndarray], first: list[np.ndarray],
                  spans: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """:func:`gwr.phase_kernels._forward` of m recordings at once (module docstring): each one's
    last scores (n_states,) and back pointers (n_i, n_states)."""
    p = ref.params
    m, ns = len(emits), emits[0].shape[1]
    lengths = [len(e) for e in emits]
    n = max(lengths)
    log_wrap, log_stay = math.log(max(p.p_wrap, 1e-300)), math.log(1.0 - p.p_wrap)
    log_restart = math.log(max(p.p_restart, 1e-300))
    emit = np.full((n, m, ns), -np.inf)
    lo, hi = np.full((n, m), ns), np.zeros((n, m), dtype=np.intp)  # a recording that has ended: no states
    for j, (e, s) in enumerate(zip(emits, spans)):
        emit[:len(e), j] = e
        lo[:len(e), j], hi[:len(e), j] = s[:, 0], s[:, 1]
    score = np.full((m, ns), -np.inf)
    for j, f in enumerate(first):
        score[j, f] = 0.0
    score += emit[0]
    back = np.zeros((n, m, ns), dtype=np.int32)
    last: list[np.ndarray | None] = [score[j].copy() if lengths[j] == 1 else None for j in range(m)]
    start, end = len(ref._start_region), slice(int(ref._end_region[0]), ns)
    widest = ref.band(p.max_gap_s)
    shifted = np.full((m, widest + ns), -np.inf)
    prev = shifted[:, widest:]
    columns, ar = np.arange(ns), np.arange(m)
    for i in range(1, n):
        bands = [1] * m  # a recording that has ended: any band
        for j, tj in enumerate(t):
            if i < lengths[j]:
                dt = tj[i] - tj[i - 1]
                bands[j] = ref.band(dt if 0.0 < dt <= p.max_gap_s else 1.0 / ref.fps)
        a, b = int(lo[i].min()), int(hi[i].max())
        prev[:] = score
        prev[:, end] += log_stay
        # into the start region: from the best end state (wrap) or anywhere (restart), as max() of the pairs
        j_end = end.start + score[:, end].argmax(axis=1)
        j_any = score.argmax(axis=1)
        v_end, v_any = score[ar, j_end] + log_wrap, score[ar, j_any] + log_restart
        restart = (v_any > v_end) | ((v_any == v_end) & (j_any > j_end))
        entry, entry_at = np.where(restart, v_any, v_end), np.where(restart, j_any, j_end)
        widest_now = max(bands)
        moves = np.lib.stride_tricks.as_strided(prev, (m, widest_now + 1, ns),
                                                (prev.strides[0], -prev.strides[1], prev.strides[1]),
                                                writeable=False)[:, :, a:b]
        if min(bands) < widest_now:  # a move longer than a recording's band: not one of its moves
            moves = np.where(np.arange(widest_now + 1)[None, :, None] <= np.array(bands)[:, None, None], moves, -np.inf)
        k = moves.argmax(axis=1)  # the first largest: the shortest move among equals
        best = np.take_along_axis(moves, k[:, None, :], axis=1)[:, 0]
        arg = columns[a:b] - k
        starts = max(min(b, start) - a, 0)  # the start region's states among them
        if starts:
            into = best[:, :starts] < entry[:, None]
            best[:, :starts] = np.where(into, entry[:, None], best[:, :starts])
            arg[:, :starts] = np.where(into, entry_at[:, None], arg[:, :starts])
        back[i, :, a:b] = arg
        best += emit[i, :, a:b]
        best -= np.array([math.log(band + 1) for band in bands])[:, None]
        score = np.full((m, ns), -np.inf)
        score[:, a:b] = best
        for j in range(m):
            if lengths[j] == i + 1:
                last[j] = score[j].copy()
    return last, [back[:k, j] for j, k in enumerate(lengths)]  # type: ignore[return-value]
