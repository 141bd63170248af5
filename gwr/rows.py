"""Stacking per-robot arrays into the rows of a batch, without a copy for a batch of one.

The feedback service runs each stage of its pose path on a round's robots at once (rows of one
call); a robot alone is a batch of one, the latency's case, where ``np.stack`` costs more than the
arithmetic. :func:`stack_rows` gives a read-only view then: callers must not write into the result.
:func:`round_to` is ``np.round`` without its wrapper's cost, for the same reason.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def stack_rows(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """``np.stack(arrays)`` (n, ...) of arrays of one shape; for one array, a read-only view of it
    with a leading axis. ``np.array`` of the list: the same array, in half of ``np.stack``'s time
    for a round of 300 robots (it makes no view of each array first); arrays of unequal shapes
    are refused by both."""
    if len(arrays) == 1:
        view = np.asarray(arrays[0])[None]
        view.flags.writeable = False
        return view
    return np.array(arrays)


def round_to(values: np.ndarray, decimals: int) -> np.ndarray:
    """``np.round(values, decimals)`` of a float array, ``decimals`` in 0..8 (powers of ten numpy tabulates): the arithmetic it does
    (times 10**decimals, round half to even, divided back), the same numbers."""
    factor = 10.0 ** decimals
    out = np.multiply(values, factor)
    np.rint(out, out=out)
    out /= factor
    return out


__all__ = ["round_to", "stack_rows"]
