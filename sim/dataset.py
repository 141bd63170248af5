"""The Virtual-Squat dataset: 10 avatars × 6 executions × 4 views, in memory or as OpenPose JSON.

The paper's dataset was never published (docs/design.md, ambiguity 9); this is its stand-in,
rendered as the keypoints OpenPose would report: :mod:`sim.avatars` bodies, posed by
:mod:`sim.motions`, placed by a :mod:`sim.camera` view and projected to 480×320 pixels, with
optional OpenPose-like jitter.

Ground truth ("which joints should be drawn red"), per sequence ``(avatar, execution, view)``:

- ``deviation_px`` (n_frames, 25): 2D distance, in pixels, between the joint in this execution
  and the same joint in the *correct* execution of the *same avatar* in the *same view* at the
  same frame, both without jitter.
- ``red_frames`` (n_frames, 25) bool: ``deviation_px > threshold_px`` (``d_t,pose`` = 5 px).
  This is what a perfect coach, holding the correct trajectory of this very body, would draw red.
- ``red`` (25,) bool, the joint-level label "this joint is wrong in this execution": red in at
  least one frame. All false for ``correct``; the feet are never red (the feet never move).

Because every error changes one posture parameter only (:mod:`sim.motions`), a joint that is
not red has a deviation of exactly 0, never a value just under the threshold; ``speed`` shifts
the timing, so all joints that move in the squat deviate, and are red where they move > 5 px.

Every performance the experiments use is recorded in three *takes*, each its own noise draw
(:data:`TAKE_SEEDS`): the expert's training take, each avatar's enrolment take (the correct
execution, centred) and the test takes. On disk (``coach dataset``, :mod:`sim.dataset_folder`)::

    DIR/manifest.json                      avatars and measurements, executions, views, frames, seeds,
                                           the estimator if any; written last
    DIR/<avatar>/<execution>/<view>/       test take: one OpenPose JSON per frame (adapters.openpose)
    DIR/<avatar>/<execution>/<view>/ground_truth.json
    DIR/training/<expert>/correct/centered/, DIR/enrolment/<avatar>/correct/centered/
    DIR/lifelike/<variant>/<avatar>/<execution>/centered/   with --lifelike (sim.lifelike_dataset)
"""
from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from gwr.body25 import JOINTS, N_JOINTS
from gwr.params import GWRParams
from gwr.store import atomic_write_bytes
from sim.avatars import AVATAR_IDS, Avatar, get_avatar
from sim.camera import VIEWS, PinholeCamera, View, get_view, place
from sim.kinematics import skeleton
from sim.motions import EXECUTIONS, check_execution, posture

logger = logging.getLogger(__name__)

__all__ = [
    "AVATAR_IDS",
    "TAKE_SEEDS",
    "CAMERA",
    "EXECUTIONS",
    "GROUND_TRUTH_FILE",
    "MANIFEST_FILE",
    "N_FRAMES",
    "VIEWS",
    "generate",
    "ground_truth",
    "observed_keypoints",
    "recordings",
]

CAMERA = PinholeCamera()
N_FRAMES = 100
DATASET_VERSION = 2
EXPERT = "01"
# Three recordings of every performance the experiments use, each its own noise draw: the expert's
# training sequence, each avatar's enrolment baseline (correct, centred) and the test sequences.
TAKE_SEEDS: dict[str, int] = {"training": 0, "enrolment": 1, "test": 2}
GROUND_TRUTH_FILE = "ground_truth.json"
MANIFEST_FILE = "manifest.json"
# OpenPose reports confidences well below 1; a noiseless keypoint gets this one.
CONFIDENCE = 0.9
_THRESHOLD_PX = GWRParams().d_pose_px


def _sequence_seed(seed: int, avatar: Avatar, execution: str, view: View) -> list[int]:
    """A seed sequence per (seed, sequence), stable across runs and platforms."""
    text = f"{avatar.id}/{execution}/{view.name}".encode()
    return [int(seed), *text]


def generate(avatar_id: str | Avatar, execution: str, view: str | View = "centered", *,
             n_frames: int = N_FRAMES, jitter_px: float = 0.0, seed: int = 0,
             camera: PinholeCamera = CAMERA) -> np.ndarray:
    """Keypoints of one sequence as OpenPose would report them.

    Parameters
    ----------
    avatar_id : str or Avatar
        ``"01"`` .. ``"10"`` or any body (``sim.avatars.random_bodies``).
    execution : one of :data:`EXECUTIONS`
    view : one of :data:`VIEWS`, default="centered"
    n_frames : int, default=100
    jitter_px : float, default=0.0
        standard deviation of a seeded gaussian added to x and y (OpenPose's frame-to-frame
        noise is about 1 px); with jitter the confidences vary a little too.
    seed : int, default=0

    Returns
    -------
    ndarray of shape (n_frames, 25, 3)
        ``x, y`` pixels of the ``camera`` frame and confidence; ``0, 0, 0`` for a point outside.
    """
    check_execution(execution)
    if jitter_px < 0 or not np.isfinite(jitter_px):
        raise ValueError(f"jitter_px={jitter_px} must be a finite number >= 0")
    avatar, placement = get_avatar(avatar_id), get_view(view)
    keypoints = camera.project(place(skeleton(avatar, posture(execution, n_frames)), placement))
    visible = keypoints[..., 2] > 0
    keypoints[..., 2] = np.where(visible, CONFIDENCE, 0.0)
    if jitter_px > 0:
        rng = np.random.default_rng(_sequence_seed(seed, avatar, execution, placement))
        noise = rng.normal(0.0, jitter_px, size=keypoints.shape[:-1] + (2,))
        conf = np.clip(rng.normal(CONFIDENCE - 0.05, 0.05, size=keypoints.shape[:-1]), 0.05, 1.0)
        keypoints[..., :2] += np.where(visible[..., None], noise, 0.0)
        keypoints[..., 2] = np.where(visible, conf, 0.0)
        inside = ((keypoints[..., 0] >= 0) & (keypoints[..., 0] <= camera.width - 1)
                  & (keypoints[..., 1] >= 0) & (keypoints[..., 1] <= camera.height - 1))
        keypoints[~inside] = 0.0
    return keypoints


def ground_truth(avatar_id: str | Avatar, execution: str, view: str | View = "centered", *,
                 n_frames: int = N_FRAMES, threshold_px: float = _THRESHOLD_PX,
                 camera: PinholeCamera = CAMERA) -> dict[str, Any]:
    """Which joints should be drawn red in this sequence (definition in the module docstring).

    Returns
    -------
    dict with ``red`` (list of 25 bool), ``red_frames`` (ndarray (n_frames, 25) bool),
    ``deviation_px`` (ndarray (n_frames, 25) float), ``threshold_px`` and the sequence's names.
    """
    check_execution(execution)
    avatar, placement = get_avatar(avatar_id), get_view(view)
    this = generate(avatar, execution, placement, n_frames=n_frames, camera=camera)
    reference = generate(avatar, "correct", placement, n_frames=n_frames, camera=camera)
    deviation = np.linalg.norm(this[..., :2] - reference[..., :2], axis=-1)
    red_frames = deviation > threshold_px
    return {
        "avatar": avatar.id, "execution": execution, "view": placement.name,
        "n_frames": n_frames, "threshold_px": float(threshold_px),
        "red": [bool(r) for r in red_frames.any(axis=0)],
        "red_frames": red_frames, "deviation_px": deviation,
    }


def ground_truth_json(truth: dict[str, Any]) -> dict[str, Any]:
    """The JSON form of :func:`ground_truth` (arrays as nested lists, joint names alongside)."""
    return {
        "version": DATASET_VERSION,
        **{k: truth[k] for k in ("avatar", "execution", "view", "n_frames", "threshold_px", "red")},
        "joints": list(JOINTS),
        "red_joints": [JOINTS[j] for j in range(N_JOINTS) if truth["red"][j]],
        "max_deviation_px": [round(float(v), 3) for v in truth["deviation_px"].max(axis=0)],
        "red_frames": truth["red_frames"].astype(int).tolist(),
    }


def write_json_atomic(path: Path, data: Any, *, indent: int | None = 1) -> None:
    """Write JSON to ``path`` atomically (temp file, fsync, rename)."""
    atomic_write_bytes(path, json.dumps(data, indent=indent, allow_nan=False).encode("utf-8"))


def observed_keypoints(avatar_id: str | Avatar, execution: str, view: str | View = "centered", *,
                       n_frames: int = N_FRAMES, jitter_px: float = 0.0, seed: int = 0,
                       freeze_holds: bool = True) -> np.ndarray:
    """:func:`generate` with jitter, frozen over bit-identical held frames when ``freeze_holds``.

    OpenPose on a rendered video gives identical keypoints for identical frames (Cycles' noise seed
    is fixed per frame by default), so a held pose is observed as a held pose.
    """
    X = generate(avatar_id, execution, view, n_frames=n_frames, jitter_px=jitter_px, seed=seed)
    if freeze_holds and jitter_px > 0:
        clean = generate(avatar_id, execution, view, n_frames=n_frames)
        held = np.all(clean[1:] == clean[:-1], axis=(1, 2))
        for t in np.flatnonzero(held) + 1:  # in order, so a long hold copies its first frame
            X[t] = X[t - 1]
    return X


def take_path(take: str, avatar: str, execution: str, view: str) -> str:
    """The folder of one recording inside a dataset: tests at the top, the other takes beside them."""
    if take not in TAKE_SEEDS:
        raise ValueError(f"unknown take {take!r} (known: {', '.join(TAKE_SEEDS)})")
    return f"{avatar}/{execution}/{view}" if take == "test" else f"{take}/{avatar}/{execution}/{view}"


def recordings(avatars: Iterable[str], executions: Iterable[str], views: Iterable[str],
               expert: str = EXPERT) -> list[dict[str, str]]:
    """Every recording a dataset holds: the expert's training take, one enrolment take per avatar
    (correct, centred) and every test take; each ``{take, avatar, execution, view, path}``."""
    avatars, executions, views = list(avatars), list(executions), list(views)
    out = [("training", expert, "correct", "centered")] if expert in avatars else []
    out += [("enrolment", a, "correct", "centered") for a in avatars]
    out += [("test", a, e, v) for a in avatars for e in executions for v in views]
    return [{"take": t, "avatar": a, "execution": e, "view": v, "path": take_path(t, a, e, v)} for t, a, e, v in out]


def check_names(avatars: Iterable[str], executions: Iterable[str], views: Iterable[str]) -> None:
    """A ``ValueError`` naming the first unknown avatar, execution or view."""
    for a in avatars:
        get_avatar(a)
    for e in executions:
        check_execution(e)
    for v in views:
        get_view(v)


def manifest(*, name: str, avatars: list[str], executions: list[str], views: list[str], n_frames: int,
             seed: int, sequences: list[dict[str, Any]], **extra: Any) -> dict[str, Any]:
    """The manifest of a dataset folder (written last: its presence marks a complete dataset)."""
    return {
        "version": DATASET_VERSION, "name": name,
        "seed": seed, "n_frames": n_frames, "expert": EXPERT,
        "takes": {t: seed + s for t, s in TAKE_SEEDS.items()},
        "image": {"width": CAMERA.width, "height": CAMERA.height}, "camera": CAMERA.to_dict(),
        "joints": list(JOINTS),
        "avatars": {a: get_avatar(a).to_dict() for a in avatars},
        "executions": executions, "views": views,
        "ground_truth": {"file": GROUND_TRUTH_FILE, "threshold_px": _THRESHOLD_PX,
                         "definition": "red_frames[t][j]: joint j deviates from the correct execution "
                                       "of the same avatar in the same view at frame t by more than "
                                       "threshold_px (noiseless 2D pixels); red[j]: red in any frame"},
        **extra,
        "sequences": sequences,
    }
