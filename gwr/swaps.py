"""Left and right labels the pose estimator swapped for a few frames, put back.

OpenPose and MediaPipe now and then give a person's left knee and ankle the right ones' labels and
the reverse, for a frame or a few: where the legs pass each other, in a three-quarter view, under
motion blur. Scored as seen, the swapped frames put every joint of the pair tens of pixels off:
with the legs swapped in 10 % of a real person's own rep (bursts of 1-3 frames), `coach feedback`
flagged 10-13 joints on each of four real clips.

A swap shows as a turn: in one frame the vector from the right joint of a pair to the left one
points the other way than in the frame before. :class:`SwapGuard` follows one person frame by frame
and swaps a group of pairs back when their vectors turned round lie much nearer the last frame it
gave than as seen.
The same causal rule serves the live service (one guard per robot) and a whole recording
(:func:`unswap_sequence`). A labelling kept longer than :data:`MAX_SWAP_S` is the person's (they
turned, or the guard took a real jump for a swap): the guard stops swapping then, so one wrong
decision costs at most that long.
"""
from __future__ import annotations

import numpy as np

from gwr.body25 import INDEX

SWAP_GROUPS: dict[str, tuple[str, ...]] = {  # the pairs an estimator swaps together, by their side-free name
    "hips": ("Hip",),
    "legs": ("Knee", "Ankle", "BigToe", "SmallToe", "Heel"),
    "shoulders": ("Shoulder",),
    "arms": ("Elbow", "Wrist"),
    "face": ("Eye", "Ear"),
}
SWAP_RATIO = 0.5  # swapped labels this much nearer the last frame (mean distance a joint) ...
SWAP_GAIN_PX = 8.0  # ... and nearer by this much a pair: a swap, not the wobble
MAX_SWAP_S = 1.0  # a labelling kept longer than this is the person's

_LEFT = np.array([INDEX["L" + n] for names in SWAP_GROUPS.values() for n in names])
_RIGHT = np.array([INDEX["R" + n] for names in SWAP_GROUPS.values() for n in names])
_GROUP = np.array([g for g, names in enumerate(SWAP_GROUPS.values()) for _ in names])
_STARTS = np.flatnonzero(np.r_[True, _GROUP[1:] != _GROUP[:-1]])
_SIDES = np.zeros((len(_LEFT), 25))  # left minus right of each pair, as one matrix
_SIDES[np.arange(len(_LEFT)), _LEFT], _SIDES[np.arange(len(_LEFT)), _RIGHT] = 1.0, -1.0


class SwapGuard:
    """One person's poses with swapped left/right groups put back, frame by frame.

    Each pair is compared by its left-minus-right vector: the person's movement between two frames
    (a whole body 30 px lower at 3 poses/s) moves both sides alike and leaves it, a swap turns it
    round. ``last`` holds each pair's vector as last given (n_pairs, 2) where both sides were seen;
    ``since`` when each group began to be swapped back (NaN: it is not)."""

    def __init__(self) -> None:
        self.last = np.zeros((len(_LEFT), 2))
        self.seen = np.zeros(len(_LEFT), bool)
        self.since = np.full(len(SWAP_GROUPS), np.nan)
        self.swapped = 0  # frames with a group swapped back
        self._all_seen = self._swapping = False

    def update(self, keypoints: np.ndarray, stamp: float) -> np.ndarray:
        """``keypoints`` (25, 3) of the frame at ``stamp`` seconds, its swapped groups put back
        (the same array when none is; a copy when one is)."""
        vector = _SIDES @ keypoints[:, :2]  # (pairs, 2) left minus right, in one call: this runs every pose
        every = keypoints[:, 2].min() > 0
        if self._all_seen and every and not self._swapping and np.einsum("ij,ij->i", vector, self.last).min() >= 0:
            self.last = vector  # the usual pose, every pair seen now and before, none turned round (a
            return keypoints  # swapped pair's product is < 0): nothing to do
        return self._turned(keypoints, vector, every, stamp)

    def _turned(self, keypoints: np.ndarray, vector: np.ndarray, every: bool, stamp: float) -> np.ndarray:
        """:meth:`update` of a pose that is not the usual one (``every``: all its joints seen)."""
        if self._all_seen and every:
            seen_now = both = np.ones(len(_LEFT), bool)
        else:
            c = keypoints[:, 2]
            seen_now = (c[_LEFT] > 0) & (c[_RIGHT] > 0)
            both = seen_now & self.seen
        kp = keypoints
        swap = np.zeros(len(SWAP_GROUPS), bool)
        if both.any():
            keep = np.where(both, np.linalg.norm(vector - self.last, axis=1), 0.0)
            cross = np.where(both, np.linalg.norm(vector + self.last, axis=1), 0.0)
            count = np.add.reduceat(both.astype(float), _STARTS)
            keep_g, cross_g = np.add.reduceat(keep, _STARTS), np.add.reduceat(cross, _STARTS)
            swap = (count > 0) & (cross_g < SWAP_RATIO * keep_g) & (keep_g - cross_g > SWAP_GAIN_PX * count)
            swap &= ~(stamp - self.since > MAX_SWAP_S)  # kept too long: the person's labelling
        self.since = np.where(swap, np.where(np.isnan(self.since), stamp, self.since), np.nan)
        self._swapping = bool(swap.any())
        if swap.any():
            self.swapped += 1
            pairs = swap[_GROUP]
            kp = kp.copy()
            kp[_LEFT[pairs]], kp[_RIGHT[pairs]] = keypoints[_RIGHT[pairs]], keypoints[_LEFT[pairs]]
            vector[pairs] = -vector[pairs]
        self.last = np.where(seen_now[:, None], vector, self.last)
        self.seen |= seen_now
        self._all_seen = bool(self.seen.all())
        return kp


def update_many(guards: list[SwapGuard], keypoints: np.ndarray, stamps: list[float]) -> list[np.ndarray]:
    """:meth:`SwapGuard.update` of each guard's frame ``keypoints[i]`` (n, 25, 3) at ``stamps[i]``
    (distinct guards, one per robot of a round): the usual pose's test worked out for all at once
    (the same numbers: ``_SIDES @ k`` is ``k[_LEFT] - k[_RIGHT]`` exactly), the others decided one
    by one. A usual pose's result is its row of ``keypoints``, a view."""
    if len(guards) == 1:
        return [guards[0].update(keypoints[0], stamps[0])]
    vectors = keypoints[:, _LEFT, :2] - keypoints[:, _RIGHT, :2]  # (n, pairs, 2)
    every = (keypoints[:, :, 2].min(axis=1) > 0).tolist()
    usual = [g._all_seen and e and not g._swapping for g, e in zip(guards, every)]
    rows = [i for i, u in enumerate(usual) if u]
    if rows:
        lasts = np.array([guards[i].last for i in rows])
        kept = (np.einsum("nij,nij->ni", vectors[rows], lasts).min(axis=1) >= 0).tolist()
        for i, k in zip(rows, kept):
            usual[i] = k
    out = []
    for i, g in enumerate(guards):
        if usual[i]:
            g.last = vectors[i]
            out.append(keypoints[i])
        else:
            out.append(g._turned(keypoints[i], vectors[i].copy(), every[i], stamps[i]))
    return out


def unswap_sequence(keypoints: np.ndarray, stamps: np.ndarray) -> tuple[np.ndarray, int]:
    """A recording (n, 25, 3) stamped ``stamps`` (n,) with its swapped groups put back, frame by
    frame as the live service does it; and how many frames had a group swapped back."""
    guard = SwapGuard()
    kp = np.asarray(keypoints, dtype=np.float64)
    out = np.array([guard.update(k, float(t)) for k, t in zip(kp, stamps)]).reshape(kp.shape)
    return out, guard.swapped
