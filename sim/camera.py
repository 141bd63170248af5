"""Pepper's head camera as a pinhole, and the four views of the Virtual-Squat dataset.

The camera sits at Pepper's head height (1.2 m), 3 m in front of the avatar, pitched down a
little so a 1.95 m avatar with raised arms fits the 480×320 frame with margins on every side
(Pepper's top camera has a 44.3° vertical field of view; pixels are square). The views place
the avatar as the paper recorded it: ``centered``; ``rotated`` 5° clockwise about its vertical
axis seen from above (its right shoulder turns away from the camera); ``translated`` 5 cm
to the left of the image; ``rotated_translated`` both. Keypoints come out in OpenPose's pixel
convention (x right, y down) with a confidence column: 0 for a point behind the camera or
outside the frame.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from gwr.params import FRAME_HEIGHT, FRAME_WIDTH

logger = logging.getLogger(__name__)

VIEWS: tuple[str, ...] = ("centered", "rotated", "translated", "rotated_translated")
ROTATION_DEG = 5.0
TRANSLATION_M = 0.05


@dataclass(frozen=True)
class View:
    """Where the avatar stands: yaw clockwise seen from above, shift to the image's left."""

    name: str
    yaw_cw_deg: float = 0.0
    shift_left_m: float = 0.0


VIEW_PLACEMENTS: dict[str, View] = {
    "centered": View("centered"),
    "rotated": View("rotated", yaw_cw_deg=ROTATION_DEG),
    "translated": View("translated", shift_left_m=TRANSLATION_M),
    "rotated_translated": View("rotated_translated", yaw_cw_deg=ROTATION_DEG, shift_left_m=TRANSLATION_M),
}


def get_view(view: str | View) -> View:
    """The named view (or the given placement itself)."""
    if isinstance(view, View):
        return view
    try:
        return VIEW_PLACEMENTS[view]
    except KeyError:
        raise ValueError(f"unknown view {view!r} (known: {', '.join(VIEWS)})") from None


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole at ``(0, height_m, distance_m)`` looking at the avatar, pitched down."""

    width: int = FRAME_WIDTH
    height: int = FRAME_HEIGHT
    vfov_deg: float = 44.3
    height_m: float = 1.2
    distance_m: float = 3.0
    pitch_down_deg: float = 5.5
    near_m: float = 0.1

    @property
    def focal_px(self) -> float:
        return (self.height / 2) / math.tan(math.radians(self.vfov_deg) / 2)

    def to_dict(self) -> dict[str, float]:
        return {"width": self.width, "height": self.height, "vfov_deg": self.vfov_deg,
                "height_m": self.height_m, "distance_m": self.distance_m,
                "pitch_down_deg": self.pitch_down_deg, "focal_px": round(self.focal_px, 3)}

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel keypoints of world points.

        Parameters
        ----------
        points : ndarray of shape (..., 3)
            world coordinates (:mod:`sim.kinematics`), metres.

        Returns
        -------
        ndarray of shape (..., 3)
            ``x, y`` pixels and confidence 1, or ``0, 0, 0`` where the point is behind the camera
            or outside the frame.
        """
        pitch = math.radians(self.pitch_down_deg)
        rel = points - np.array([0.0, self.height_m, self.distance_m])
        forward = rel[..., 1] * -math.sin(pitch) - rel[..., 2] * math.cos(pitch)
        up = rel[..., 1] * math.cos(pitch) - rel[..., 2] * math.sin(pitch)
        f = self.focal_px
        safe = np.where(forward > self.near_m, forward, 1.0)
        x = self.width / 2 + f * rel[..., 0] / safe
        y = self.height / 2 - f * up / safe
        ok = (forward > self.near_m) & (x >= 0) & (x <= self.width - 1) & (y >= 0) & (y <= self.height - 1)
        out = np.stack([x, y, np.ones_like(x)], axis=-1)
        out[~ok] = 0.0
        return out


def place(points: np.ndarray, view: str | View) -> np.ndarray:
    """World points of an avatar standing in ``view`` (rotation about its feet, then shift)."""
    v = get_view(view)
    # Clockwise seen from above (looking down -y) is a negative turn about +y.
    a = -math.radians(v.yaw_cw_deg)
    c, s = math.cos(a), math.sin(a)
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return points @ rot.T - np.array([v.shift_left_m, 0.0, 0.0])
