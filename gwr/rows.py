"""Stacking per-robot arrays into the rows of a batch, without a copy for a batch of one.

The feedback service runs each stage of its pose path on a round's robots at once (rows of one
call); a robot alone is a batch of one, the latency's case, where ``np.stack`` costs more than the
arithmetic. :func:`stack_rows` gives a read-only view then: callers must not write into the result.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def stack_rows(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """``np.stack(arrays)`` (n, ...); for one array, a read-only view of it with a leading axis."""
    if len(arrays) == 1:
        view = np.asarray(arrays[0])[None]
        view.flags.writeable = False
        return view
    return np.stack(arrays)


__all__ = ["stack_rows"]
