"""The real recordings in ``tests/data/real/``: keypoints, hand annotations, videos (see its README).

Each clip folder holds ``annotations.json`` (frame rate, frame count, the reps by frame range, the
camera view), ``SOURCE.md`` (where it comes from, its licence, what was changed), ``keypoints/``
(OpenPose BODY_25 JSON written by ``coach pose`` from ``video.mp4``) and the video itself.

Use::

    clip = load("cdc_half_squat_home")
    clip.reps[0].start, clip.reps[0].end   # an inclusive frame range, standing to standing
    clip.rep_keypoints(2, lead_in=10)      # rep 2 with the 10 standing frames before it

DERIVED performances stand in for what no clip shows: :func:`every_other_frame` (a faster
rep), :func:`forward_lean` (a rep with a forward lean), :func:`turned_back` (a shallower rep) and
others below; whatever uses them says so.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from adapters.openpose import read_sequence, write_sequence
from gwr.body25 import JOINTS, MIRROR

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


# ------------------------------------------------------------------ a DERIVED forward lean
UPPER_BODY = tuple(JOINTS.index(j) for j in ("Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow",
                                              "LWrist", "REye", "LEye", "REar", "LEar"))
NECK = JOINTS.index("Neck")
MAX_OWN_LEAN_DEG = 70.0  # the trunk's own lean read from its foreshortening is capped here (estimator noise)


@dataclass(frozen=True)
class View:
    """How a camera sees the person's forward direction: ``azimuth_deg`` of the camera from straight
    in front of (or behind) the person, and ``forward`` the image x sign (+1 right) of their forward."""

    azimuth_deg: float
    forward: float


def squat_depth(keypoints: np.ndarray, standing: np.ndarray) -> np.ndarray:
    """Per frame (n,), 0 standing .. 1 at the sequence's deepest: the mid hip's drop below ``standing``."""
    hip = np.asarray(keypoints)[:, MID_HIP]
    drop = np.where(hip[:, 2] > 0, hip[:, 1] - standing[MID_HIP, 1], 0.0)
    deepest = drop.max()
    return np.clip(drop / deepest, 0.0, 1.0) if deepest > 0 else np.zeros(len(drop))


def own_lean(keypoints: np.ndarray, standing: np.ndarray) -> np.ndarray:
    """The trunk's own forward lean per frame (n,) radians: cos = neck-over-hip height / standing's."""
    kp = np.asarray(keypoints)
    up = standing[MID_HIP, 1] - standing[NECK, 1]
    now = kp[:, MID_HIP, 1] - kp[:, NECK, 1]
    return np.arccos(np.clip(now / up, math.cos(math.radians(MAX_OWN_LEAN_DEG)), 1.0))


def measured_view(keypoints: np.ndarray, standing: np.ndarray) -> View:
    """The view of a rep (n, 25, 3), measured on it: the trunk leans forward in every squat, so the
    neck's sideways travel from the hip over the forward travel the trunk's foreshortening implies
    is sin(azimuth), and its sign is the image direction of forward (the knees travel that way too)."""
    kp = np.asarray(keypoints)
    bottom = int(np.argmax(squat_depth(kp, standing)))
    phi = own_lean(kp[bottom:bottom + 1], standing)[0]
    up = standing[MID_HIP, 1] - standing[NECK, 1]
    side = (kp[bottom, NECK, 0] - kp[bottom, MID_HIP, 0]) - (standing[NECK, 0] - standing[MID_HIP, 0])
    forward_travel = up * math.tan(phi)  # the neck's forward offset, from its height and the lean
    sin_az = min(abs(side) / forward_travel, 1.0) if forward_travel > 0 else 0.0
    return View(math.degrees(math.asin(sin_az)), 1.0 if side >= 0 else -1.0)


def forward_lean(keypoints: np.ndarray, bottom_deg: float, view: View, *, standing: np.ndarray | None = None,
                 flat: bool = False) -> np.ndarray:
    """A DERIVED forward lean: the person's own rep (n, 25, 3) with the upper body pitched forward.

    No clip shows a squat with a visible forward lean; this stands in for one, and says so.
    The upper body (neck, shoulders, arms, head) rotates rigidly about the mid hip, about the
    person's left-right axis, by ``bottom_deg`` times the squat's depth (0 standing, 1 at the
    rep's deepest frame): a person who folds forward as they go down. The hips, legs and feet
    are the recording's own; so are confidences and missing joints.

    Projection model (orthographic, a level camera; ``standing`` defaults to the median of the
    first 10 frames): a joint's image offset from the mid hip is (u, v), v its height. Its forward
    offset z is not in a 2D pose: the joint is taken to lie in the trunk's lean plane, z = v tan φ,
    with φ the trunk's own lean read from how much the neck's height over the hip shrank from
    standing (cos φ). Pitching by θ more gives a height v cos(φ+θ)/cos φ (frontally and with
    φ = 0: v cos θ, the upper body drops) and a forward travel v (sin(φ+θ) - sin φ)/cos φ, of which
    the camera sees ``sin(azimuth)`` sideways, towards ``view.forward``. ``flat`` takes φ = 0 (every
    joint in the image plane, z = 0): heights shrink by cos θ only, the least visible lean of the
    two (cos θ is flat near 0; a trunk already leaning 40° loses height ~4 times as fast).

    Checked against the simulated camera (``tests/test_real_recordings.py``): on an avatar whose
    trunk leans 10-30° more, the neck at the bottom moves within 2-8 % of what the pinhole camera
    shows, the flat model's a sixth to a tenth of it.

    Limits: perspective is ignored (an upper body coming 0.2-0.3 m closer to a camera 2-3 m
    away would look up to ~10 % larger); arms held forward (the CDC clip) are not in the trunk's
    plane, so their true drop would be larger; a trunk that already leans forward at standing,
    or a hip the estimator places badly, bends φ; the lean is rigid (no rounding of the back, the
    head does not look up to compensate).
    """
    kp = np.array(keypoints, dtype=np.float64)
    standing = np.median(kp[:10], axis=0) if standing is None else np.asarray(standing, dtype=np.float64)
    theta = math.radians(bottom_deg) * squat_depth(kp, standing)[:, None]  # (n, 1)
    phi = np.zeros_like(theta) if flat else own_lean(kp, standing)[:, None]
    hip = kp[:, MID_HIP:MID_HIP + 1, :2]
    up = hip[..., 1] - kp[:, UPPER_BODY, 1]  # (n, U) height over the hip, px (image y grows down)
    height = up * np.cos(phi + theta) / np.cos(phi)
    travel = up * (np.sin(phi + theta) - np.sin(phi)) / np.cos(phi)
    seen = (kp[:, UPPER_BODY, 2] > 0) & (kp[:, MID_HIP:MID_HIP + 1, 2] > 0)
    x = kp[:, UPPER_BODY, 0] + view.forward * math.sin(math.radians(view.azimuth_deg)) * travel
    y = hip[..., 1] - height
    kp[:, UPPER_BODY, 0] = np.where(seen, x, kp[:, UPPER_BODY, 0])
    kp[:, UPPER_BODY, 1] = np.where(seen, y, kp[:, UPPER_BODY, 1])
    return kp


def faster(keypoints: np.ndarray, factor: float) -> np.ndarray:
    """A DERIVED faster performance: resampled in time, as if done ``factor`` times as fast at the
    same fps (linear between the recorded frames; a joint missing in either stays missing).

    Like :func:`every_other_frame` (``factor`` 2), it stands in for a real faster rep, and says so.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    at = np.arange(0.0, len(kp) - 1 + 1e-9, factor)
    lo = np.floor(at).astype(np.intp)
    hi = np.minimum(lo + 1, len(kp) - 1)
    w = (at - lo)[:, None, None]
    out = (1.0 - w) * kp[lo] + w * kp[hi]
    out[(kp[lo, :, 2] <= 0) | ((w[..., 0] > 0) & (kp[hi, :, 2] <= 0))] = 0.0
    return out


def turned_back(keypoints: np.ndarray, share: float, lead_in: int) -> np.ndarray:
    """A DERIVED shallower squat: a rep (n, 25, 3) after ``lead_in`` standing frames, followed down
    only until the mid hip has dropped ``share`` of the rep's deepest, then back up through the
    same poses in reverse, and the standing frames again. Every pose is the person's own; only
    the turning point is made up (a real shallow squat is not always the way down reversed)."""
    kp = np.asarray(keypoints, dtype=np.float64)
    standing = np.median(kp[:lead_in], axis=0)
    depth = squat_depth(kp, standing)
    bottom = int(np.argmax(depth))
    turn = lead_in + int(np.flatnonzero(depth[lead_in:bottom + 1] >= share)[0])
    return np.concatenate([kp[:turn + 1], kp[lead_in:turn][::-1], kp[:lead_in]])


# ------------------------------------------------------------------ DERIVED spurious joints
SPURIOUS_PX = 40.0  # how far a spurious joint lands from the person's own, at most, in x and in y
SPURIOUS_CONFIDENCE = (0.05, 0.25)  # OpenPose's flickering limbs and background parts
CONFIDENT_SPURIOUS = (0.35, 0.6)  # the same reported above min_confidence (gwr.spikes)


def spurious_joints(keypoints: np.ndarray, share: float, n_joints: int, seed: int = 0,
                    confidence: tuple[float, float] = SPURIOUS_CONFIDENCE) -> np.ndarray:
    """A DERIVED recording as OpenPose gives it of a busier scene: in ``share`` of the frames,
    ``n_joints`` joints (drawn per frame) displaced uniformly up to ``SPURIOUS_PX`` in x and y, at a
    confidence drawn from ``confidence`` (by default low: a flickering limb, a background part hung
    on the body; :data:`CONFIDENT_SPURIOUS` for the ones reported confidently). The clips' own
    estimator output has none: this stands in for it, and says so."""
    rng = np.random.default_rng(seed)
    kp = np.array(keypoints, dtype=np.float64)
    frames = rng.choice(len(kp), int(round(share * len(kp))), replace=False)
    for f in frames:
        joints = rng.choice(kp.shape[1], n_joints, replace=False)
        kp[f, joints, :2] += rng.uniform(-SPURIOUS_PX, SPURIOUS_PX, (n_joints, 2))
        kp[f, joints, 2] = rng.uniform(*confidence, n_joints)
    return kp


def swapped_sides(keypoints: np.ndarray, share: float, groups: tuple[str, ...],
                  seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A DERIVED recording as a pose estimator now and then gives it: the left and right joints of
    ``groups`` (of :data:`gwr.swaps.SWAP_GROUPS`) exchanged in bursts of 1-3 frames covering
    ``share`` of the frames; and which frames (n,). The clips' own estimator output has none."""
    from gwr.swaps import SWAP_GROUPS
    rng = np.random.default_rng(seed)
    hit = np.zeros(len(keypoints), bool)
    while hit.mean() < share:
        start = int(rng.integers(0, len(keypoints)))
        hit[start:start + int(rng.integers(1, 4))] = True
    out = np.array(keypoints, dtype=np.float64)
    for name in (n for g in groups for n in SWAP_GROUPS[g]):
        left, right = JOINTS.index("L" + name), JOINTS.index("R" + name)
        out[hit, left], out[hit, right] = keypoints[hit, right], keypoints[hit, left]
    return out, hit


# ------------------------------------------------------------------ DERIVED side lean and mirror
def side_lean(keypoints: np.ndarray, bottom_deg: float, *, standing: np.ndarray | None = None) -> np.ndarray:
    """A DERIVED lean to one side: the upper body (as :func:`forward_lean` moves it) rolled rigidly
    in the image plane about the mid hip by ``bottom_deg`` times the squat's depth, positive towards
    image x (the person's own left in a frontal view). No clip shows one; this stands in for it."""
    kp = np.array(keypoints, dtype=np.float64)
    standing = np.median(kp[:10], axis=0) if standing is None else np.asarray(standing, dtype=np.float64)
    theta = math.radians(bottom_deg) * squat_depth(kp, standing)[:, None]  # (n, 1)
    hip = kp[:, MID_HIP:MID_HIP + 1, :2]
    dx, dy = kp[:, UPPER_BODY, 0] - hip[..., 0], kp[:, UPPER_BODY, 1] - hip[..., 1]
    seen = (kp[:, UPPER_BODY, 2] > 0) & (kp[:, MID_HIP:MID_HIP + 1, 2] > 0)
    # image y grows down: a positive roll takes a point above the hip towards +x
    x = hip[..., 0] + dx * np.cos(theta) - dy * np.sin(theta)
    y = hip[..., 1] + dx * np.sin(theta) + dy * np.cos(theta)
    kp[:, UPPER_BODY, 0] = np.where(seen, x, kp[:, UPPER_BODY, 0])
    kp[:, UPPER_BODY, 1] = np.where(seen, y, kp[:, UPPER_BODY, 1])
    return kp


def mirrored_video(keypoints: np.ndarray, width: float = 480.0) -> np.ndarray:
    """A DERIVED mirrored recording (a phone's front camera): x -> ``width`` - x, and left and right
    joints swap labels, as an estimator names the joints of the person it sees in the mirror image."""
    out = np.asarray(keypoints, dtype=np.float64)[:, MIRROR].copy()
    seen = out[..., 2] > 0
    out[..., 0] = np.where(seen, width - out[..., 0], 0.0)
    return out


def arm_lower(keypoints: np.ndarray, px: float, side: str = "L", *, standing: np.ndarray | None = None) -> np.ndarray:
    """A DERIVED one-sided error: the ``side`` ("L" or "R") wrist ``px`` lower at the bottom of the
    squat and its elbow half that (times the squat's depth), the rest the recording's own."""
    kp = np.array(keypoints, dtype=np.float64)
    standing = np.median(kp[:10], axis=0) if standing is None else np.asarray(standing, dtype=np.float64)
    depth = squat_depth(kp, standing)
    for name, share in ((f"{side}Wrist", 1.0), (f"{side}Elbow", 0.5)):
        j = JOINTS.index(name)
        kp[:, j, 1] += np.where(kp[:, j, 2] > 0, share * px * depth, 0.0)
    return kp
