"""Recordings as frames: a video file or a folder of images, read with OpenCV, and their keypoints.

``coach pose`` and ``coach record`` read recordings the same way: :func:`open_frames` gives the
BGR frames of a video (with its frame rate) or of an image folder (in natural order), and
:func:`estimate_all` runs a pose estimator over them, each frame first fitted into the coach's
480×320 frame (:func:`adapters.frames.fit_frame`, keeping the aspect, on black bars), since the GWR's thresholds
are in its pixels.
"""
from __future__ import annotations

import logging
import re
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from adapters.frames import fit_frame
from adapters.pose_estimator import PoseEstimator
from gwr.params import FRAME_HEIGHT, FRAME_WIDTH

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
FRAME_SIZE = (FRAME_WIDTH, FRAME_HEIGHT)


class RecordingError(ValueError):
    """A recording that cannot be read; the message names the file and the problem."""


def _natural_key(path: Path) -> list[object]:
    """``img2`` before ``img10``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def image_files(folder: Path) -> list[Path]:
    """The images of a folder in natural order; RecordingError if there is none."""
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()),
                   key=_natural_key)
    if not files:
        raise RecordingError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
    return files


@dataclass
class Frames:
    """The frames of a recording: an iterator of BGR images, how many (None if unknown), the
    frame rate the file states (None for images)."""

    frames: Iterator[np.ndarray]
    count: int | None
    fps: float | None


def open_frames(source: Path) -> Frames:
    """The BGR frames of a video file or an image folder (RecordingError naming what is wrong)."""
    if source.is_dir():
        files = image_files(source)

        def images() -> Iterator[np.ndarray]:
            for path in files:
                frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if frame is None:
                    raise RecordingError(f"{path}: not a readable image")
                yield frame
        return Frames(images(), len(files), None)
    if not source.is_file():
        raise RecordingError(f"{source}: no such video file or image folder")
    capture = cv2.VideoCapture(str(source))
    if not capture.isOpened():
        capture.release()
        raise RecordingError(f"{source}: not a video OpenCV can read (nor an image folder)")
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    fps = float(capture.get(cv2.CAP_PROP_FPS))

    def video() -> Iterator[np.ndarray]:
        try:
            while True:
                ok, frame = capture.read()
                if not ok:
                    return
                yield frame
        finally:
            capture.release()
    return Frames(video(), count if count > 0 else None, fps if np.isfinite(fps) and fps > 0 else None)


def estimate_all(estimator: PoseEstimator, frames: Iterator[np.ndarray], *, size: tuple[int, int] | None,
                 total: int | None = None, every: int = 1, name: str = "recording") -> np.ndarray:
    """(n, 25, 3) keypoints of every ``every``-th frame, in the ``size`` frame (or native pixels)."""
    poses = []
    with tqdm(total=total, unit="frame", disable=not sys.stderr.isatty()) as bar:
        for t, frame in enumerate(frames):
            bar.update()
            if t % every:
                continue
            image = frame if size is None else fit_frame(frame, *size)
            poses.append(estimator.estimate(image))
    if not poses:
        raise RecordingError(f"{name}: no frames could be read")
    return np.stack(poses)
