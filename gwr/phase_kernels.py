"""The phase tracker's arithmetic, for many frames (rows) at once: the array work of :mod:`gwr.phase`.

The feedback service tracks the frames of one round of a batch together (at most one frame per
robot: different robots' frames are independent, each robot's are sequential), and a single
tracker is the same call with one row. Every operation here works row by row — sums run along
a row's own memory, no matrix product mixes rows — so a row's result does not depend on the
other rows of the call: a robot tracked alone or among three hundred gets the same bits
(``tests/test_phase.py`` holds them equal). The frames' part displacements are
:func:`gwr.parts.displacements`.

- :func:`joint_weights`: each joint's share of a frame's cost;
- :func:`costs`: the robust cost at every state of a trajectory (or at some states);
- one transition of each belief, each with its own band: :func:`spread` (the wrap and the
  restart, which do not depend on the band), then :func:`move` (forward within the band);
- :func:`viterbi`: the most likely path of one recording's frames (offline, and a rep seen whole).
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np

from gwr.parts import PART, PART_START
from gwr.rows import stack_rows


def joint_weights(seen: np.ndarray, departure: np.ndarray, informative: np.ndarray,
                  weight_floor: float, count: np.ndarray | None = None) -> np.ndarray:
    """(m, J) each joint's share of the cost: its part's weight (by how far it moved from standing,
    at least ``weight_floor``; 0 for a part that tells nothing, ``informative`` (m, P) or (1, P)),
    the same for every seen joint of the part, the shares summing to 1 (all 0 when nothing
    weighs). ``count`` (m, P): the seen joints of each part, when the caller has them
    (:func:`gwr.parts.measure`).

    Every seen joint of a moving part counts the same: a part with more joints has more say. Split
    evenly by part, a shoulder counted for 1/3 of the trunk's vote and a hip for 1/5 of the legs',
    and a trunk an estimator bends (MediaPipe's shoulders sit lower with the arms hanging) held
    the phase at the bottom against the legs coming up."""
    if count is None:
        count = np.add.reduceat(seen.astype(np.float64), PART_START, axis=1)
    whole = np.count_nonzero(seen) == seen.size  # every joint seen: every count >= 1, the masks change no number
    weight = np.where(informative if whole else (count > 0) & informative, np.maximum(departure, weight_floor), 0.0)
    total = (weight * count).sum(axis=1, keepdims=True)
    share = np.divide(weight, total, out=np.zeros(weight.shape), where=~(total <= 0))
    return share[:, PART] if whole else share[:, PART] * seen


def costs(tx: np.ndarray, ty: np.ndarray, disp: np.ndarray, per_joint: np.ndarray, cap_px: float) -> np.ndarray:
    """(m, S) robust cost px of displacements ``disp`` (m, U, 2) against a trajectory's (S, U) x and
    y displacements: per joint the distance capped at ``cap_px``, weighted by ``per_joint`` (m, U).
    ``tx``, ``ty`` (m, S, U): each row its own states (a window of the trajectory's); a state's cost
    is the same either way."""
    if tx.ndim == 2:  # every row at the trajectory's states (a robot alone, a recording): C order, each row's
        shape = (len(disp),) + tx.shape  # sum along its own memory
        dx = np.subtract(tx[None], disp[:, None, :, 0], out=np.empty(shape))
        dy = np.subtract(ty[None], disp[:, None, :, 1], out=np.empty(shape))
        weight = per_joint[:, None, :]
    else:  # each row its own states (a round of robots): a joint's (rows, states) contiguous, summed plane by plane
        shape = (per_joint.shape[1], len(disp), tx.shape[1])
        dx = np.subtract(tx.transpose(2, 0, 1), disp[:, :, 0].T[:, :, None], out=np.empty(shape))
        dy = np.subtract(ty.transpose(2, 0, 1), disp[:, :, 1].T[:, :, None], out=np.empty(shape))
        weight = per_joint.T[:, :, None]
    dx *= dx
    dy *= dy
    dx += dy
    np.sqrt(dx, out=dx)
    np.minimum(dx, cap_px, out=dx)
    dx *= weight
    return dx.sum(axis=2) if tx.ndim == 2 else plane_sum(dx)


def plane_sum(planes: np.ndarray) -> np.ndarray:
    """``np.moveaxis(planes, 0, -1).sum(axis=-1)`` of (U, ...) planes, U < 128, the same bits: numpy's
    pairwise sum of a contiguous row (eight partial sums, then the rest one by one), done plane
    by plane. A sum along a short last axis costs numpy a loop per row (a third of :func:`costs`
    for a round of robots' gathered states); these are U - 1 whole-array additions (for one row,
    or all rows at every state, the plain sum is as fast or faster: :func:`costs` keeps it there)."""
    u = len(planes)
    if u < 8:
        out = planes[0].copy() if u else np.zeros(planes.shape[1:])
        for plane in planes[1:]:
            out += plane
        return out
    r = planes[:8].copy()
    tail = u - u % 8
    for i in range(8, tail, 8):
        r += planes[i:i + 8]
    out, pair = r[0] + r[1], r[2] + r[3]
    out += pair
    half, pair = r[4] + r[5], r[6] + r[7]
    half += pair
    out += half
    for plane in planes[tail:]:
        out += plane
    return out


def spread(belief: np.ndarray, start: np.ndarray, end: np.ndarray, n_start: np.ndarray | float,
           p_wrap: float, p_restart: float) -> tuple[np.ndarray, np.ndarray]:
    """The first half of one transition of each belief (m, S), the part that does not depend on the
    band (the time to the next frame): the standing end (``end`` (m, S), or (1, S) for every row)
    to the standing start (``start``, ``n_start`` (m,) states) and a rare restart; the beliefs
    after them and their cumulative sums (m, S + 1). The live tracker works it out once a frame's
    feedback is out, for the next frame."""
    b = belief.copy()
    wrapped = p_wrap * np.where(end, b, 0.0).sum(axis=1)
    np.multiply(b, 1.0 - p_wrap, out=b, where=end)
    restart = p_restart * b.sum(axis=1)
    b *= 1.0 - p_restart
    np.add(b, ((wrapped + restart) / n_start)[:, None], out=b, where=start)
    m, n = b.shape
    cs = np.zeros((m, n + 1))
    np.cumsum(b, axis=1, out=cs[:, 1:])
    return b, cs


def spread_beliefs(refs: list[Any], beliefs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`spread` of each belief (S,) along its reference's trajectory (a
    :class:`gwr.phase.PhaseReference`; all with the same states and parameters)."""
    ref0, p = refs[0], refs[0].params
    shared = len(refs) == 1 or all(r is ref0 for r in refs)  # one trajectory: its masks for every row, unstacked
    return spread(stack_rows(beliefs),
                  ref0._start_mask[None] if shared else stack_rows([r._start_mask for r in refs]),
                  ref0._end_mask[None] if shared else stack_rows([r._end_mask for r in refs]),
                  float(len(ref0._start_region)) if shared else
                  np.array([len(r._start_region) for r in refs], dtype=np.float64), p.p_wrap, p.p_restart)


def kinds(refs: list[Any]) -> list[list[int]]:
    """Indices of ``refs`` (:class:`gwr.phase.PhaseReference`) grouped by kind of trajectory (number of
    states and parameters: what one call's rows must share), each group in order. A reference's
    kind is looked up once, not once a row (the parameters' hash alone cost 1.5 us a robot)."""
    by_ref: dict[int, list[int]] = {}
    for i, r in enumerate(refs):
        by_ref.setdefault(id(r), []).append(i)
    if len(by_ref) == 1:
        return list(by_ref.values())
    groups: dict[tuple, list[int]] = {}
    for rows in by_ref.values():
        groups.setdefault((refs[rows[0]].n_states, refs[rows[0]].params), []).extend(rows)
    return [sorted(rows) for rows in groups.values()]


def prepare_many(trackers: list[Any]) -> None:
    """Work out what the next frame of each :class:`gwr.phase.PhaseTracker` needs of its belief
    alone (the band-free part of the transition, :func:`spread`) now, off the next frame's path to
    its feedback: the live service calls it once a round's feedback is out. The same numbers as
    worked out then."""
    for rows in kinds([t.ref for t in trackers]):
        group = [trackers[i] for i in rows]
        b, cs = spread_beliefs([t.ref for t in group], [t._belief for t in group])
        for i, t in enumerate(group):
            t._spread = (b[i], cs[i])


def move(b: np.ndarray, cs: np.ndarray, bands: np.ndarray | int) -> np.ndarray:
    """The second half of a transition: forward within each row's band (m,) states (an int: the
    same for every row) from :func:`spread`'s beliefs ``b`` (m, S) and their cumulative sums
    ``cs`` (m, S + 1): each state the mean of the ``bands + 1`` states up to it (filtering)."""
    n = b.shape[1]
    if isinstance(bands, int):  # one band: its layout cached, the same numbers
        lo, overflow = _band_layout(n, bands)
        out = cs[:, 1:] - cs[:, lo]
        out /= bands + 1
    else:
        idx = np.arange(n)
        out = cs[:, 1:] - np.take_along_axis(cs, np.maximum(idx[None, :] - bands[:, None], 0), axis=1)
        out /= (bands + 1)[:, None]
        overflow = np.maximum(idx[None, :] + bands[:, None] - (n - 1), 0) / (bands + 1)[:, None]
    out[:, -1] += (b * overflow).sum(axis=1)
    return out


@lru_cache(maxsize=256)
def _band_layout(n: int, band: int) -> tuple[np.ndarray, np.ndarray]:
    """For a move of up to ``band`` states over ``n``: the cumulative sum's column each state's
    window starts at (n,), and each state's share past the last state (n,)."""
    idx = np.arange(n)
    lo, overflow = np.maximum(idx - band, 0), np.maximum(idx + band - (n - 1), 0) / (band + 1)
    lo.flags.writeable = overflow.flags.writeable = False
    return lo, overflow


def viterbi(ref: Any, costs: np.ndarray, t: np.ndarray, first: np.ndarray) -> np.ndarray:
    """The most likely state path (n,) given per-frame costs (n, n_states) of frames stamped ``t`` (n,),
    starting in ``first``; ``ref`` a :class:`gwr.phase.PhaseReference` (its moves and standing regions).

    Each frame's states that can be are worked out only, from its first to its last finite cost (a
    rep's window of the live phases: the rest are -inf whatever came before), which the path keeps
    within whenever its score is finite; when it is not (no state of some frame reachable), every
    state of every frame is, as the path is then decided among -inf scores."""
    n, ns = costs.shape
    emit = -np.where(np.isnan(costs), np.inf, costs) / ref.params.sigma_px  # a NaN cost: a state it cannot be
    finite = np.isfinite(emit)
    spans = np.stack((finite.argmax(axis=1), ns - finite[:, ::-1].argmax(axis=1)), axis=1)
    if finite.any(axis=1).all():
        score, back = _forward(ref, emit, t, first, spans.tolist())
        if score.max() > -np.inf:
            return _backtrack(score, back)
    score, back = _forward(ref, emit, t, first, [(0, ns)] * n)
    return _backtrack(score, back)


def _forward(ref: Any, emit: np.ndarray, t: np.ndarray, first: np.ndarray,
             spans: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """The Viterbi scores of the last frame (n_states,) and every frame's back pointers (n, n_states),
    worked out at each frame's states ``spans[i]`` (from, to) only."""
    p = ref.params
    n, ns = emit.shape
    log_wrap, log_stay = math.log(max(p.p_wrap, 1e-300)), math.log(1.0 - p.p_wrap)
    log_restart = math.log(max(p.p_restart, 1e-300))
    score = np.full(ns, -np.inf)
    score[first] = 0.0
    score += emit[0]
    back = np.zeros((n, ns), dtype=np.int32)
    back[0] = np.arange(ns)
    # the standing regions are a first and a last run of states
    start, end = len(ref._start_region), slice(int(ref._end_region[0]), ns)
    # the forward moves as one array: moves[k, j] is the previous score of state j - k (-inf
    # before the first state), written into ``shifted`` once a frame
    widest = ref.band(p.max_gap_s)
    shifted = np.full(widest + ns, -np.inf)
    prev = shifted[widest:]
    moves: dict[int, np.ndarray] = {}
    columns = np.arange(ns)
    for i, (lo, hi) in enumerate(spans[1:], start=1):
        dt = t[i] - t[i - 1]
        band = ref.band(dt if 0.0 < dt <= p.max_gap_s else 1.0 / ref.fps)
        prev[:] = score
        prev[end] += log_stay
        # into the start region: from the best end state (wrap) or anywhere (restart)
        j_end = end.start + int(score[end].argmax())
        j_any = int(score.argmax())
        entry = max((score[j_end] + log_wrap, j_end), (score[j_any] + log_restart, j_any))
        if band not in moves:
            moves[band] = np.lib.stride_tricks.as_strided(prev, (band + 1, ns), (-prev.strides[0], prev.strides[0]),
                                                          writeable=False)
        k = moves[band][:, lo:hi].argmax(axis=0)  # the first largest: the shortest move among equals
        best = moves[band][k, columns[lo:hi]]
        arg = columns[lo:hi] - k
        starts = slice(0, max(min(hi, start) - lo, 0))  # the start region's states among them
        if best[starts].size and best[starts].min() < entry[0]:
            into = best[starts] < entry[0]
            np.copyto(best[starts], entry[0], where=into)
            np.copyto(arg[starts], entry[1], where=into)
        back[i, lo:hi] = arg
        best += emit[i, lo:hi]
        best -= math.log(band + 1)
        score = np.full(ns, -np.inf)
        score[lo:hi] = best
    return score, back


def _backtrack(score: np.ndarray, back: np.ndarray) -> np.ndarray:
    path = np.empty(len(back), dtype=np.intp)
    path[-1] = int(np.argmax(score))
    for i in range(len(back) - 1, 0, -1):
        path[i - 1] = back[i, path[i]]
    return path
