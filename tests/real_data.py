"""The real recordings in ``tests/data/real/``: keypoints, hand annotations, videos (see its README).

Each clip folder holds ``annotations.json`` (frame rate, frame count, the reps by frame range, the
camera view), ``SOURCE.md`` (where it comes from, its licence, what was changed), ``keypoints/``
(OpenPose BODY_25 JSON written by ``coach pose`` from ``video.mp4``) and the video itself.

Use::

    clip = load("cdc_half_squat_home")
    clip.reps[0].start, clip.reps[0].end   # an inclusive frame range, standing to standing
    clip.rep_keypoints(2, lead_in=10)      # rep 2 with the 10 standing frames before it
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from adapters.openpose import read_sequence, write_sequence
from gwr.body25 import JOINTS

ROOT = Path(__file__).parent / "data" / "real"
MID_HIP = JOINTS.index("MidHip")


@dataclass(frozen=True)
class Rep:
    """One annotated repetition: frames ``start``..``end`` inclusive, standing to standing."""

    index: int
    start: int
    end: int
    bottom: tuple[int, int]
    label: str

    @property
    def n_frames(self) -> int:
        return self.end - self.start + 1


@dataclass(frozen=True)
class Clip:
    """One recording: its keypoints (n, 25, 3) in the coach's 480x320 frame and its annotations."""

    name: str
    directory: Path
    fps: float
    keypoints: np.ndarray
    missing: np.ndarray
    reps: tuple[Rep, ...]
    annotations: dict[str, Any]

    @property
    def video(self) -> Path:
        return self.directory / self.annotations["video"]

    @property
    def keypoint_dir(self) -> Path:
        return self.directory / self.annotations["keypoints"]

    def rep(self, index: int) -> Rep:
        """The rep numbered ``index`` (1-based, as in the annotations)."""
        for rep in self.reps:
            if rep.index == index:
                return rep
        raise KeyError(f"{self.name} has no rep {index} (reps: {[r.index for r in self.reps]})")

    def frames(self, start: int, end: int) -> np.ndarray:
        """Keypoints of frames ``start``..``end`` inclusive (a copy)."""
        if not 0 <= start <= end < len(self.keypoints):
            raise IndexError(f"{self.name}: frames {start}..{end} outside 0..{len(self.keypoints) - 1}")
        return self.keypoints[start:end + 1].copy()

    def rep_keypoints(self, index: int, *, lead_in: int = 0, tail: int = 0) -> np.ndarray:
        """Rep ``index`` with ``lead_in`` frames before it and ``tail`` after (the recording's own)."""
        rep = self.rep(index)
        return self.frames(rep.start - lead_in, rep.end + tail)

    def hip_height(self) -> np.ndarray:
        """Image y of the mid hip per frame in px (NaN where not detected); larger is lower."""
        hip = self.keypoints[:, MID_HIP]
        return np.where(hip[:, 2] > 0, hip[:, 1], np.nan)


def clip_names() -> list[str]:
    """The clips shipped, in name order."""
    return sorted(p.parent.name for p in ROOT.glob("*/annotations.json"))


@lru_cache(maxsize=None)
def load(name: str) -> Clip:
    """Read clip ``name``: its keypoints through :func:`adapters.openpose.read_sequence`."""
    directory = ROOT / name
    annotations = json.loads((directory / "annotations.json").read_text(encoding="utf-8"))
    sequence = read_sequence(directory / annotations["keypoints"])
    reps = tuple(Rep(r["index"], r["start"], r["end"], tuple(r["bottom"]), r["label"]) for r in annotations["reps"])
    sequence.keypoints.setflags(write=False)
    return Clip(name, directory, float(annotations["fps"]), sequence.keypoints, sequence.missing, reps, annotations)


def every_other_frame(keypoints: np.ndarray) -> np.ndarray:
    """A DERIVED faster performance: every second frame, as if done twice as fast at the same fps.

    No clip holds a real rep done faster by the same person; this stands in for one, and says so.
    """
    return np.asarray(keypoints)[::2].copy()


def write(directory: Path, keypoints: np.ndarray) -> Path:
    """Write ``keypoints`` as an OpenPose folder (for the ``coach`` commands) and return it."""
    write_sequence(directory, keypoints)
    return directory
