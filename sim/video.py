"""Lifelike performances as video files: what a physiotherapist's phone would record.

:func:`demonstration_video` renders a :func:`sim.lifelike.perform` performance with
:class:`sim.render.BodyRenderer` and writes it with OpenCV's ``VideoWriter``, optionally followed
by the person walking off (:func:`walk_off`): they turn to their side and walk out of the frame
with swinging legs and arms, as someone does after recording themselves. The ground truth (the
reps' frames) is the performance's; the walk adds frames after it, none of them a rep.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from gwr.body25 import INDEX
from sim.lifelike import Performance, Variant, perform
from sim.render import BodyRenderer, background

logger = logging.getLogger(__name__)

WALK_SPEED_M_S = 1.2
STEP_HZ = 1.8  # steps a second (each leg swings at half of it)
LEG_SWING_DEG = 22.0
ARM_SWING_DEG = 16.0
TURN_S = 0.5  # turning to the side before walking off
OFF_FRAME_M = 2.5  # far enough to the side to be out of the 480x320 frame at 3 m
FOURCC = "mp4v"

_LEGS = {"R": ("RKnee", "RAnkle", "RHeel", "RBigToe", "RSmallToe"),
         "L": ("LKnee", "LAnkle", "LHeel", "LBigToe", "LSmallToe")}
_ARMS = {"R": ("RElbow", "RWrist"), "L": ("LElbow", "LWrist")}


def _rot_x(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])


def _rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])


def walk_off(standing: np.ndarray, fps: float, *, direction: int = 1) -> np.ndarray:
    """World joints (m, 25, 3) of a person turning from ``standing`` (25, 3) and walking out of frame.

    ``direction`` +1 walks to the image's right (world ``+x``), -1 to its left. Legs swing about
    the hips and arms about the shoulders in opposite phase; the body sinks by what a swinging
    leg would lift the foot, so the feet stay on the floor. Ends once the person is
    ``OFF_FRAME_M`` to the side.
    """
    standing = np.asarray(standing, dtype=np.float64)
    centre = standing[[INDEX["LAnkle"], INDEX["RAnkle"]]].mean(axis=0)
    leg_m = float(np.linalg.norm(standing[INDEX["RHip"]] - standing[INDEX["RAnkle"]]))
    walk_s = OFF_FRAME_M / WALK_SPEED_M_S
    frames = []
    for t in np.arange(1, int(math.ceil((TURN_S + walk_s) * fps)) + 1) / fps:
        turning = min(t / TURN_S, 1.0)
        swing = math.sin(math.pi * STEP_HZ * t) * min(t / TURN_S, 1.0)
        body = standing - centre
        for side, sign in (("R", 1.0), ("L", -1.0)):
            hip, shoulder = body[INDEX[f"{side}Hip"]], body[INDEX[f"{side}Shoulder"]]
            legs, arms = [INDEX[j] for j in _LEGS[side]], [INDEX[j] for j in _ARMS[side]]
            body[legs] = hip + (body[legs] - hip) @ _rot_x(sign * LEG_SWING_DEG * swing).T
            body[arms] = shoulder + (body[arms] - shoulder) @ _rot_x(-sign * ARM_SWING_DEG * swing).T
        body[:, 1] -= leg_m * (1.0 - math.cos(math.radians(LEG_SWING_DEG * swing)))
        # turn to face the way out (a quarter turn about the vertical), then walk
        body = body @ _rot_y(direction * 90.0 * (0.5 - 0.5 * math.cos(math.pi * turning))).T
        shift = direction * WALK_SPEED_M_S * max(t - TURN_S, 0.0)
        frames.append(body + centre + np.array([shift, 0.0, 0.0]))
    return np.stack(frames)


@dataclass
class DemonstrationVideo:
    """A written video and what is in it."""

    path: Path
    performance: Performance  # the reps and their frames (the walk comes after its last frame)
    n_frames: int
    fps: float
    walk_frames: int


def write_video(path: str | Path, frames: list[np.ndarray] | np.ndarray, fps: float) -> Path:
    """Write BGR frames (H, W, 3) uint8 as a video file (``mp4v``); OSError if OpenCV cannot."""
    path = Path(path)
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*FOURCC), float(fps), (width, height))
    if not writer.isOpened():
        raise OSError(f"{path}: OpenCV cannot write a {FOURCC} video here")
    try:
        for frame in frames:
            writer.write(frame)
    finally:
        writer.release()
    return path


def demonstration_video(path: str | Path, variant: Variant, *, avatar: str = "01", execution: str = "correct",
                        walk: bool = True, empty_s: float = 0.5, seed: int = 0) -> DemonstrationVideo:
    """Render ``avatar`` performing ``variant`` (and walking off when ``walk``), write it to ``path``.

    ``empty_s`` seconds of the empty room follow the walk (the phone still recording).
    """
    performance = perform(avatar, execution, variant, seed=seed)
    renderer = BodyRenderer(avatar, performance.camera)
    joints = list(performance.joints)
    walked = walk_off(joints[-1], variant.fps) if walk else np.zeros((0, 25, 3))
    frames = [renderer.render(j) for j in joints + list(walked)]
    frames += [background(performance.camera).copy() for _ in range(int(round(empty_s * variant.fps)) if walk else 0)]
    write_video(path, frames, variant.fps)
    logger.info("wrote %s: %d frames at %g fps (%d of walking off)", path, len(frames), variant.fps, len(walked))
    return DemonstrationVideo(Path(path), performance, len(frames), variant.fps, len(walked))
