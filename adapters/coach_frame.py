"""Keypoints written at a video's own resolution, fitted into the coach's frame.

The feedback thresholds are pixels of the coach's 480x320 frame (:mod:`gwr.params`): ``coach pose``
fits every video into it before it estimates. OpenPose run on a 1080p video writes its keypoints
in that video's pixels, a person three times as tall: every threshold would be three times as
strict, and a person's own next rep red in most joints. A keypoint sequence with a joint beyond
the coach's frame was made in a larger one; the frame it was made in is taken as the smallest
common video size holding every keypoint (:data:`VIDEO_SIZES`; landscape, as cameras and robots
record, unless only a portrait one (a phone held upright) holds them at half the area), and the
sequence is scaled into the coach's frame as that video would be fitted (keeping the aspect,
centred). Two recordings of one camera get the same factor; keypoints inside the coach's frame
are left as they are.
"""
from __future__ import annotations

import logging
import os

import numpy as np

from adapters.openpose import read_sequence
from gwr.params import FRAME_HEIGHT, FRAME_WIDTH

logger = logging.getLogger(__name__)

# common video sizes (width, height), landscape; portrait ones are these turned
VIDEO_SIZES: tuple[tuple[int, int], ...] = (
    (640, 360), (640, 480), (720, 480), (720, 576), (800, 600), (854, 480), (960, 540), (1024, 576),
    (1024, 768), (1280, 720), (1280, 960), (1440, 1080), (1920, 1080), (2048, 1080), (2560, 1440),
    (3840, 2160), (4096, 2160))
_LANDSCAPE = sorted(VIDEO_SIZES, key=lambda s: (s[0] * s[1], s))
_PORTRAIT = [(h, w) for w, h in _LANDSCAPE]
PORTRAIT_AREA = 2.0  # a portrait size is taken when the smallest landscape one is this many times larger


def source_size(keypoints: np.ndarray, width: int = FRAME_WIDTH, height: int = FRAME_HEIGHT) -> tuple[int, int]:
    """The frame (width, height) keypoints (n, 25, 3) were made in: the coach's when every seen
    joint lies inside it, else the smallest common video size that holds them all (landscape
    unless a portrait one holds them at under 1 / ``PORTRAIT_AREA`` of its area; beyond the
    largest, the keypoints' own extent from the origin)."""
    seen = keypoints[..., 2] > 0
    if not seen.any():
        return width, height
    xs, ys = keypoints[..., 0][seen], keypoints[..., 1][seen]
    far_x, far_y = float(xs.max()), float(ys.max())
    if far_x <= width and far_y <= height:
        return width, height
    landscape = next(((w, h) for w, h in _LANDSCAPE if far_x <= w and far_y <= h), None)
    portrait = next(((w, h) for w, h in _PORTRAIT if far_x <= w and far_y <= h), None)
    if portrait is not None and (landscape is None or landscape[0] * landscape[1] > PORTRAIT_AREA * portrait[0] * portrait[1]):
        return portrait
    if landscape is not None:
        return landscape
    return int(np.ceil(far_x)), int(np.ceil(far_y))


def fit_keypoints(keypoints: np.ndarray, name: str = "keypoints", width: int = FRAME_WIDTH,
                  height: int = FRAME_HEIGHT) -> tuple[np.ndarray, float]:
    """``keypoints`` (n, 25, 3) in the coach's ``width`` x ``height`` frame (module docstring) and the
    factor applied (1.0: they were in it already). Unseen joints stay 0, 0, 0."""
    w, h = source_size(keypoints, width, height)
    if (w, h) == (width, height):
        return keypoints, 1.0
    factor = min(width / w, height / h)
    left, top = (width - w * factor) / 2.0, (height - h * factor) / 2.0
    out = keypoints.copy()
    seen = out[..., 2] > 0
    out[..., 0] = np.where(seen, out[..., 0] * factor + left, 0.0)
    out[..., 1] = np.where(seen, out[..., 1] * factor + top, 0.0)
    logger.info("%s: keypoints beyond the %dx%d frame, taken as a %dx%d video's: fitted into it (x%.3f)",
                name, width, height, w, h, factor)
    return out, factor


def read_keypoints(directory: str | os.PathLike[str], *, min_frames: int = 1, width: int = FRAME_WIDTH,
                   height: int = FRAME_HEIGHT) -> np.ndarray:
    """An OpenPose folder's keypoints (n, 25, 3) (:func:`adapters.openpose.read_sequence`), in the
    coach's frame."""
    keypoints = read_sequence(directory, min_frames=min_frames).keypoints
    return fit_keypoints(keypoints, str(directory), width, height)[0]


__all__ = ["VIDEO_SIZES", "fit_keypoints", "read_keypoints", "source_size"]
