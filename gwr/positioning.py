"""Is the person framed well enough to be coached? Each check says which way to move.

The paper's method is evaluated within 5 cm of translation and 5° of rotation of the person, so
the centre and the rotation are checked in body-relative units, not in fractions of the frame
(10 % of the width is about 37 cm at 3 m). Four checks on one standing pose:

- ``joints``: every BODY_25 joint present with confidence ≥ ``MIN_CONFIDENCE``; the missing ones
  are named, and when they are all at one edge of the body the direction says where the body
  is cut off (then in fractions of the frame, ``CENTRE_TOLERANCE``: a cut-off body has no height);
- ``centre``: the body's vertical axis (the mean x of the hips' centre and the ankles' centre,
  which a turn about the feet does not move; the bounding box's midpoint when those are missing)
  within ``CENTRE_TOLERANCE_M`` of the frame's centre, in metres estimated from the body's own
  height: ``metres per pixel = NOMINAL_HEIGHT_M / body height in pixels`` (:func:`metres_per_px`).
  Directions are the *person's own* left and right: the camera faces them, so a body on the
  image's left (small x) is to the person's right and must step to their left;
- ``rotation``: the turn about the vertical axis, seen in 2D from the feet. Standing square to
  the camera, each foot's heel-to-big-toe vector points at the camera and has no horizontal
  extent; turned by ``yaw`` it spans ``foot length × sin(yaw)`` horizontally. With the foot length
  taken as ``FOOT_FRACTION`` of the body height, ``yaw = asin(mean horizontal heel-to-toe
  extent of both feet / (FOOT_FRACTION × body height))`` (:func:`estimate_yaw`), signed:
  positive when the person turned to their own right (clockwise seen from above, their right
  shoulder away from the camera; ``sim.camera``'s ``rotated`` view), who must then
  ``"turn left"``. Within ``ROTATION_TOLERANCE_DEG`` passes;
- ``size``: the body's height (bounding box of the present joints) between ``MIN_HEIGHT`` and
  ``MAX_HEIGHT`` of the frame's height: ``"closer"`` when too small, ``"back"`` when too large.

Approximations and their limits:

- the scale assumes a body of ``NOMINAL_HEIGHT_M`` between its highest and lowest keypoints
  (eyes to soles, about 94 % of the stature of a 1.70 m adult): for a 1.50 m or a 1.95 m person
  the centre tolerance is off by about 15 % (4.3-5.8 cm for 5 cm on the simulated avatars), and
  the person must stand upright (a squat shrinks the height);
- the rotation cue assumes feet pointing forward; a symmetric splay cancels in the mean of the
  two feet, one foot turned out reads as half its turn. Heels and toes are among OpenPose's least
  reliable keypoints in a frontal view: under 1 px of jitter a single frame's estimate scatters
  by about 1.8°, hence the tolerances of 7.5 cm and 8°, half again the paper's 5 cm and 5° (its
  ``rotated`` and ``translated`` views pass, 10 cm and 20° fail). Feet missing: the rotation is
  not judged (the ``joints`` check fails anyway). The shoulder width is no cue for small turns:
  it shrinks by ``cos(yaw)``, 0.4 % at 5°, far below the differences between bodies, and has no
  sign; the nose's offset from the ears moves with the head, which turns on its own.

The vertical position is not checked: it is the camera's tilt, and a body cut off at the top or
bottom shows as missing joints.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gwr.body25 import INDEX, JOINTS
from gwr.params import MIN_CONFIDENCE

CENTRE_TOLERANCE = 0.1  # fraction of the width: only to say where a cut-off body is
CENTRE_TOLERANCE_M = 0.075
ROTATION_TOLERANCE_DEG = 8.0
NOMINAL_HEIGHT_M = 1.60  # highest to lowest keypoint of a standing 1.70 m adult (eyes to soles)
FOOT_FRACTION = 0.14  # heel to big toe over that height (simulated avatars: 0.137-0.143)
MIN_HEIGHT = 0.5
MAX_HEIGHT = 0.9
# A pose with at least this many confident joints locates a person (person_lost uses it).
MIN_USABLE_JOINTS = 13

_HEAD = {INDEX[n] for n in ("Nose", "REye", "LEye", "REar", "LEar", "Neck")}
_FEET = {INDEX[n] for n in ("RAnkle", "LAnkle", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")}
_AXIS = ((INDEX["RHip"], INDEX["LHip"]), (INDEX["RAnkle"], INDEX["LAnkle"]))
_HEEL_TOE = ((INDEX["RHeel"], INDEX["RBigToe"]), (INDEX["LHeel"], INDEX["LBigToe"]))


def confident(keypoints: np.ndarray) -> np.ndarray:
    """Joints (25,) bool with confidence ≥ ``MIN_CONFIDENCE``."""
    return np.asarray(keypoints)[:, 2] >= MIN_CONFIDENCE


def usable(keypoints: np.ndarray) -> bool:
    """Enough confident joints to say a person is in view."""
    return np.count_nonzero(confident(keypoints)) >= MIN_USABLE_JOINTS


def usable_mask(poses: np.ndarray) -> np.ndarray:
    """:func:`usable` for each pose of (n, 25, 3): shape (n,)."""
    return (np.asarray(poses)[..., 2] >= MIN_CONFIDENCE).sum(axis=-1) >= MIN_USABLE_JOINTS


def metres_per_px(keypoints: np.ndarray) -> float | None:
    """Scale of a standing body (25, 3): ``NOMINAL_HEIGHT_M`` over its height in pixels; None if unknown."""
    ys = np.asarray(keypoints, dtype=np.float64)[confident(keypoints), 1]
    height = float(ys.max() - ys.min()) if ys.size >= 2 else 0.0
    return NOMINAL_HEIGHT_M / height if height > 0 else None


def body_axis_x(keypoints: np.ndarray) -> float | None:
    """x of the body's vertical axis: mean of the hips' and the ankles' centres (a turn about the
    feet leaves it in place); the bounding box's midpoint when a pair is missing; None: nobody."""
    kp = np.asarray(keypoints, dtype=np.float64)
    ok = confident(kp)
    if all(ok[a] and ok[b] for a, b in _AXIS):
        return float(np.mean([0.5 * (kp[a, 0] + kp[b, 0]) for a, b in _AXIS]))
    xs = kp[ok, 0]
    return float(0.5 * (xs.min() + xs.max())) if xs.size >= 2 else None


def estimate_yaw(keypoints: np.ndarray) -> float | None:
    """Turn about the vertical axis in degrees from the feet (module docstring), positive when the
    person turned to their own right; None when a heel or big toe is missing."""
    kp = np.asarray(keypoints, dtype=np.float64)
    ok = confident(kp)
    if not all(ok[h] and ok[t] for h, t in _HEEL_TOE):
        return None
    scale = metres_per_px(kp)
    if scale is None:
        return None
    extent = np.mean([kp[t, 0] - kp[h, 0] for h, t in _HEEL_TOE])  # toes to the image's left: turned right
    foot_px = FOOT_FRACTION * NOMINAL_HEIGHT_M / scale
    return float(np.degrees(np.arcsin(np.clip(-extent / foot_px, -1.0, 1.0))))


@dataclass
class Positioning:
    """The verdict on one pose; ``to_dict`` is the ``positioning`` event's fields."""

    ok: bool
    missing: list[str] = field(default_factory=list)
    missing_move: str | None = None
    centre_offset: float | None = None  # body centre minus frame centre, fraction of the width
    centre_offset_m: float | None = None  # the same in metres (body-relative scale)
    centre_move: str | None = None
    yaw_deg: float | None = None  # turn about the vertical axis, positive: to the person's right
    turn_move: str | None = None
    height: float | None = None  # body height, fraction of the frame height
    size_move: str | None = None

    @property
    def moves(self) -> list[str]:
        """The directions to move, most important first, without repeats."""
        out: list[str] = []
        for m in (self.missing_move, self.size_move, self.centre_move, self.turn_move):
            if m is not None and m not in out:
                out.append(m)
        return out

    def to_dict(self) -> dict[str, Any]:
        def rnd(v: float | None) -> float | None:
            return None if v is None else round(float(v), 4)
        return {
            "ok": self.ok, "move": self.moves,
            "joints": {"ok": not self.missing, "missing": self.missing, "move": self.missing_move},
            "centre": {"ok": self.centre_move is None and self.centre_offset is not None,
                       "offset": rnd(self.centre_offset), "offset_m": rnd(self.centre_offset_m),
                       "move": self.centre_move},
            "rotation": {"ok": self.turn_move is None and self.yaw_deg is not None,
                         "yaw_deg": None if self.yaw_deg is None else round(self.yaw_deg, 2),
                         "move": self.turn_move},
            "size": {"ok": self.size_move is None and self.height is not None,
                     "height": rnd(self.height), "move": self.size_move},
        }


def _missing_direction(missing: set[int], xs: np.ndarray, width: int) -> str | None:
    """Where the cut-off joints lie: feet missing → the person is too close (or too low)."""
    if missing and missing <= _FEET | _HEAD:
        return "back"  # head or feet cut off: the body does not fit vertically
    if xs.size:
        centre = 0.5 * (xs.min() + xs.max()) / width
        if centre < 0.5 - CENTRE_TOLERANCE:
            return "left"
        if centre > 0.5 + CENTRE_TOLERANCE:
            return "right"
    return None  # occluded in the middle of the frame: no direction helps


def check_positioning(keypoints: np.ndarray, width: int, height: int, *,
                      centre_tolerance_m: float = CENTRE_TOLERANCE_M,
                      rotation_tolerance_deg: float = ROTATION_TOLERANCE_DEG) -> Positioning:
    """Check one standing pose (25, 3) in a ``width`` × ``height`` frame (module docstring)."""
    kp = np.asarray(keypoints, dtype=np.float64)
    ok_joints = confident(kp)
    missing_idx = set(np.flatnonzero(~ok_joints).tolist())
    xs, ys = kp[ok_joints, 0], kp[ok_joints, 1]
    result = Positioning(ok=False, missing=[JOINTS[j] for j in sorted(missing_idx)])
    if missing_idx:
        result.missing_move = _missing_direction(missing_idx, xs, width)
    if xs.size >= 2:
        offset_px = body_axis_x(kp) - 0.5 * width
        result.centre_offset = float(offset_px / width)
        scale = metres_per_px(kp)
        if scale is not None:
            result.centre_offset_m = float(offset_px * scale)
            if result.centre_offset_m < -centre_tolerance_m:
                result.centre_move = "left"  # on the image's left = the person's right: step to their left
            elif result.centre_offset_m > centre_tolerance_m:
                result.centre_move = "right"
        result.yaw_deg = estimate_yaw(kp)
        if result.yaw_deg is not None and abs(result.yaw_deg) > rotation_tolerance_deg:
            result.turn_move = "turn left" if result.yaw_deg > 0 else "turn right"
        result.height = float((ys.max() - ys.min()) / height)
        if not missing_idx:  # a cut-off body's height says nothing about its distance
            if result.height < MIN_HEIGHT:
                result.size_move = "closer"
            elif result.height > MAX_HEIGHT:
                result.size_move = "back"
    result.ok = (not missing_idx and result.centre_move is None and result.size_move is None
                 and result.turn_move is None and result.height is not None
                 and result.centre_offset_m is not None)
    return result
