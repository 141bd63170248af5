"""What arrives on the wire, checked: poses (a fast path for the plainly valid), robot ids, and the
record of one pose on its way through a batch of the feedback service (:mod:`gwr.service`)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import chain
from typing import Any

import numpy as np

from gwr.body25 import N_JOINTS
from gwr.depth import Bottom
from gwr.live import RobotState
from gwr.messages import MAX_DIMENSION, Pose, finite_number
from gwr.phase import PhaseUpdate

_NUMBER_TYPES = {int, float}


def _plain_head(data: Any) -> tuple[int, float, int, int, list] | None:
    """``seq``, ``stamp``, ``width``, ``height`` of a pose whose fields are plainly valid, and its
    keypoints when they are a list of 25 (not yet checked further); None otherwise."""
    if type(data) is not dict:
        return None
    try:
        seq, stamp, width, height, kps = (data["seq"], data["stamp"], data["width"], data["height"],
                                          data["keypoints"])
    except KeyError:
        return None
    if not (type(seq) is int and type(width) is int and type(height) is int
            and type(stamp) in _NUMBER_TYPES and finite_number(stamp)
            and 0 < width <= MAX_DIMENSION and 0 < height <= MAX_DIMENSION
            and type(kps) is list and len(kps) == N_JOINTS):
        return None
    return seq, stamp, width, height, kps


def _fast_pose(data: Any) -> tuple[Pose, np.ndarray] | None:
    """A plainly valid pose and its keypoints (25, 3) checked in a few vectorised steps, else None.

    Accepts a subset of what :meth:`Pose.from_dict` accepts (JSON ints and floats only, no
    integral floats for the integers); anything else goes to it, for its verdict and message.
    """
    head = _plain_head(data)
    if head is None:
        return None
    seq, stamp, width, height, kps = head
    if not (set(map(type, kps)) == _LIST and set(map(len, kps)) == _THREE):
        return None
    flat = list(chain.from_iterable(kps))
    if not set(map(type, flat)) <= _NUMBER_TYPES:
        return None
    # the checks in Python on the flat list: numpy's reductions on 75 numbers cost more than they do
    try:
        if not math.isfinite(sum(flat)):  # a NaN or an infinity anywhere makes the sum one
            return None
    except OverflowError:  # an integer beyond float range
        return None
    xs, ys, cs = flat[0::3], flat[1::3], flat[2::3]
    if not (min(xs) >= -_LIMIT and max(xs) <= _LIMIT and min(ys) >= -_LIMIT and max(ys) <= _LIMIT
            and min(cs) >= 0.0 and max(cs) <= 1.0):
        return None
    arr = np.array(flat, dtype=np.float64).reshape(N_JOINTS, 3)
    return Pose(seq=seq, stamp=float(stamp), width=width, height=height, keypoints=kps), arr


def fast_poses(payloads: list[Any]) -> list[tuple[Pose, np.ndarray] | None]:
    """:func:`_fast_pose` of each payload (a round of robots), the keypoints of all of them
    checked and converted at once: the same verdicts and numbers, the Python work per number
    done in a few calls for the whole round, not in a dozen per pose. A round with a keypoint
    list that is not plainly 25 triples of JSON numbers is checked pose by pose."""
    if len(payloads) < 2:
        return [_fast_pose(d) for d in payloads]
    heads = [_plain_head(d) for d in payloads]
    rows = [i for i, h in enumerate(heads) if h is not None]
    out: list[tuple[Pose, np.ndarray] | None] = [None] * len(payloads)
    if not rows:
        return out
    triples = list(chain.from_iterable(heads[i][4] for i in rows))
    arr = None
    if set(map(type, triples)) == _LIST and set(map(len, triples)) == _THREE:
        flat = list(chain.from_iterable(triples))
        if set(map(type, flat)) <= _NUMBER_TYPES:
            try:
                arr = np.array(flat, dtype=np.float64).reshape(len(rows), N_JOINTS, 3)
            except OverflowError:  # an integer beyond float range
                arr = None
    if arr is None:
        for i in rows:
            out[i] = _fast_pose(payloads[i])
        return out
    with np.errstate(invalid="ignore"):
        xy, c = np.abs(arr[..., :2]).reshape(len(rows), -1), arr[..., 2]
        ok = (xy <= _LIMIT).all(axis=1) & (c >= 0.0).all(axis=1) & (c <= 1.0).all(axis=1)
    for k in np.flatnonzero(ok).tolist():
        seq, stamp, width, height, kps = heads[rows[k]]
        out[rows[k]] = Pose(seq=seq, stamp=float(stamp), width=width, height=height, keypoints=kps), arr[k].copy()
    return out


_LIST = {list}
_THREE = {3}
_LIMIT = 10 * MAX_DIMENSION


@dataclass
class _Frame:
    """One parsed pose on its way through a batch."""

    state: RobotState
    pose: Pose
    keypoints: np.ndarray  # (25, 3) filtered, in the model's frame
    raw: np.ndarray | None = None  # (25, 3) as received, in the model's frame (an enrolment records these)
    mode: str = "idle"  # the robot's mode when the pose arrived
    expected: np.ndarray | None = None  # trajectory followed (T, 25, 2); None: idle
    bottom: Bottom | None = None  # its bottom continued (gwr.depth); None: nothing selected yet
    phase: float = 0.0  # where along it this pose is
    roll: float = 0.0
    scale: float = 1.0
    thresholds: np.ndarray | None = None
    user: str | None = None  # whose subnodes are followed (None: the parent's)
    update: PhaseUpdate | None = None  # None: nothing selected yet
    reps: int = 0  # the robot's reps when this pose was tracked
    tolerance: float = 0.0  # timing tolerance, trajectory steps (gwr.scoring.timing_tolerance)
    usable: bool = False  # enough confident joints to follow
    still: bool = False  # the stillness gate's verdict on it
    gated: bool = False  # the gate took it before tracking (the robot was not tracked yet)
    errors: np.ndarray | None = None  # (25,) its errors, once scored
    red: np.ndarray | None = None  # (25,) its red joints, once scored


def check_robot_id(robot: str) -> str:
    """A robot id is one chunk of a key expression: ``coach/<robot>/pose``."""
    if not isinstance(robot, str) or not robot or "/" in robot or any(c in robot for c in "*$?#"):
        raise ValueError(f"robot id {robot!r} must be a non-empty key chunk without / * $ ? #")
    return robot


def check_robot_ids(text: str) -> list[str]:
    """``"r1,r2"`` → ``["r1", "r2"]``; refuses an empty list or an id that is not a key chunk."""
    robots = [check_robot_id(r.strip()) for r in text.split(",") if r.strip()]
    if not robots:
        raise ValueError("robots: give at least one robot id")
    return robots
