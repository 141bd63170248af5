"""Drawing the BODY_25 skeleton and the coach's feedback on a camera frame.

The person sees this frame on Pepper's tablet: each joint and bone green when it is within
``d_t,pose`` of the expected pose and red when not (the feedback service's ``joint_red``), the
expected pose as a thin second skeleton to move towards, the rep count and the current
instruction. Colours are pure BGR primaries so a test (or a person) can tell them apart even
after JPEG compression.
"""
from __future__ import annotations

import logging
from collections.abc import Sequence

import cv2
import numpy as np

from gwr.body25 import BONES, N_JOINTS
from gwr.params import FRAME_HEIGHT

logger = logging.getLogger(__name__)

GREEN: tuple[int, int, int] = (0, 255, 0)
RED: tuple[int, int, int] = (0, 0, 255)
# Joints before any feedback has arrived: neither right nor wrong.
NEUTRAL: tuple[int, int, int] = (200, 200, 200)
# The expected pose: thin, light blue, behind the person's skeleton.
EXPECTED: tuple[int, int, int] = (255, 200, 0)
TEXT: tuple[int, int, int] = (255, 255, 255)
TEXT_BACKGROUND: tuple[int, int, int] = (32, 32, 32)

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _scale(frame: np.ndarray) -> float:
    """Sizes relative to the paper's 480x320 frame, so a 1280-wide frame gets thicker lines."""
    return max(1.0, min(frame.shape[0], frame.shape[1]) / float(FRAME_HEIGHT))


def _check_inputs(
    frame: np.ndarray,
    keypoints: np.ndarray,
    joint_red: Sequence[bool] | None,
    expected: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Validate shapes once, with messages that name the argument."""
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        shape = getattr(frame, "shape", None)
        dtype = getattr(frame, "dtype", type(frame).__name__)
        raise ValueError(f"frame: expected a (H, W, 3) uint8 BGR array, got shape {shape} dtype {dtype}")
    kp = np.asarray(keypoints, dtype=float)
    if kp.shape != (N_JOINTS, 3):
        raise ValueError(f"keypoints: expected shape ({N_JOINTS}, 3) [x, y, c] in pixels, got {kp.shape}")
    if joint_red is not None and len(joint_red) != N_JOINTS:
        raise ValueError(f"joint_red: expected {N_JOINTS} booleans, got {len(joint_red)}")
    exp = None
    if expected is not None:
        exp = np.asarray(expected, dtype=float)
        if exp.shape != (N_JOINTS, 2):
            raise ValueError(f"expected: expected shape ({N_JOINTS}, 2) [x, y] in pixels, got {exp.shape}")
    return kp, exp


def _points(xy: np.ndarray, present: np.ndarray) -> list[tuple[int, int] | None]:
    """Integer pixel centres for cv2, None where the joint is missing."""
    return [
        (round(x), round(y)) if ok else None
        for (x, y), ok in zip(xy, present)
    ]


def _draw_skeleton(
    canvas: np.ndarray,
    points: list[tuple[int, int] | None],
    colours: Sequence[tuple[int, int, int]],
    red: Sequence[bool] | None,
    thickness: int,
    radius: int,
) -> None:
    """Bones first, then joints on top, so a joint's centre always shows its own colour.

    With ``red`` given, a bone is red if either end is red, else it takes its first joint's colour.
    """
    for a, b in BONES:
        pa, pb = points[a], points[b]
        if pa is not None and pb is not None:
            colour = RED if red is not None and (red[a] or red[b]) else colours[a]
            cv2.line(canvas, pa, pb, colour, thickness, cv2.LINE_AA)
    for p, colour in zip(points, colours):
        if p is not None:
            cv2.circle(canvas, p, radius, colour, -1, cv2.LINE_AA)


def _draw_label(canvas: np.ndarray, text: str, origin: tuple[int, int], scale: float, *, bottom: bool) -> None:
    """Text on a dark box so it reads on any background. Hershey fonts are ASCII only."""
    thickness = max(1, round(scale * 1.5))
    safe = text.encode("ascii", "replace").decode("ascii")
    (w, h), base = cv2.getTextSize(safe, _FONT, scale, thickness)
    pad = round(6 * scale)
    x, y = origin
    if bottom:
        y = canvas.shape[0] - pad - base
    top_left = (x - pad, y - h - pad)
    bottom_right = (x + w + pad, y + base + pad // 2)
    cv2.rectangle(canvas, top_left, bottom_right, TEXT_BACKGROUND, -1)
    cv2.putText(canvas, safe, (x, y), _FONT, scale, TEXT, thickness, cv2.LINE_AA)


def draw_overlay(
    frame: np.ndarray,
    keypoints: np.ndarray,
    joint_red: Sequence[bool] | None = None,
    expected: np.ndarray | None = None,
    rep: int | None = None,
    instruction: str | None = None,
) -> np.ndarray:
    """Return a copy of ``frame`` with the skeleton, the expected pose and the text drawn on it.

    Parameters
    ----------
    frame : ndarray of shape (H, W, 3), uint8, BGR
        The camera frame; never modified.
    keypoints : ndarray of shape (25, 3)
        BODY_25 ``[x, y, c]`` in pixels; a joint with ``c <= 0`` (or a non-finite coordinate)
        is missing and neither it nor its bones are drawn.
    joint_red : sequence of 25 bool, default=None
        The latest feedback's ``joint_red``; a bone is red if either end is red.
        None (no feedback yet) draws the skeleton in a neutral grey.
    expected : ndarray of shape (25, 2), default=None
        The expected pose in pixels, drawn as a thin skeleton; non-finite rows are skipped.
    rep : int, default=None
        Rep count shown top left.
    instruction : str, default=None
        Instruction shown along the bottom (ASCII; other characters show as ``?``).
    """
    kp, exp = _check_inputs(frame, keypoints, joint_red, expected)
    canvas = frame.copy()
    s = _scale(canvas)

    if exp is not None:
        present = np.isfinite(exp).all(axis=1)
        points = _points(np.where(present[:, None], exp, 0.0), present)
        _draw_skeleton(
            canvas, points, [EXPECTED] * N_JOINTS, None,
            thickness=1, radius=max(2, round(2 * s)),
        )

    present = (kp[:, 2] > 0) & np.isfinite(kp).all(axis=1)
    points = _points(np.where(present[:, None], kp[:, :2], 0.0), present)
    red = None if joint_red is None else [bool(r) for r in joint_red]
    colours = [NEUTRAL] * N_JOINTS if red is None else [RED if r else GREEN for r in red]
    _draw_skeleton(
        canvas, points, colours, red,
        thickness=max(2, round(2 * s)), radius=max(4, round(4 * s)),
    )

    text_scale = 0.6 * s
    margin = round(10 * s)
    if rep is not None:
        _draw_label(canvas, f"Rep {int(rep)}", (margin, margin + round(20 * s)), text_scale, bottom=False)
    if instruction:
        _draw_label(canvas, instruction, (margin, 0), text_scale, bottom=True)
    return canvas
