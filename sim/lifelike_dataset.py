"""The lifelike performances (:mod:`sim.lifelike`) in a dataset folder: as keypoints, or rendered and estimated.

Each performance of ``avatar`` doing ``execution`` under ``variant`` (centred view, the test take's
seed) goes to ``DIR/lifelike/<variant>/<avatar>/<execution>/centered/`` as OpenPose JSON, with a
``ground_truth.json`` holding the lifelike ground truth (``red``: the joints an error gets wrong,
``too_fast``, the reps, their tempos, the frames' time stamps and the frame rate).

Rendered (``--estimator mediapipe``): the performance's world joints are drawn through its own camera
(a scale variant moves the camera), MediaPipe reports the keypoints, and the variant's estimator
faults (the correlated wobble and the joints missing for a few frames, which :func:`sim.lifelike.perform`
puts on exact keypoints) are put on MediaPipe's keypoints as well, so a wobble variant is MediaPipe's
own noise plus that much more.
"""
from __future__ import annotations

import logging
from dataclasses import asdict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from adapters.openpose import write_sequence
from gwr.body25 import JOINTS, N_JOINTS
from sim.dataset import DATASET_VERSION, GROUND_TRUTH_FILE, TAKE_SEEDS, check_names, write_json_atomic
from sim.estimated import SENSOR_NOISE, RenderJob
from sim.lifelike import VARIANTS, Performance, get_variant, perform

logger = logging.getLogger(__name__)

LIFELIKE_DIR = "lifelike"
LIFELIKE_VIEW = "centered"
ALL_VARIANTS: tuple[str, ...] = tuple(VARIANTS)


def lifelike_path(variant: str, avatar: str, execution: str, view: str = LIFELIKE_VIEW) -> str:
    return f"{LIFELIKE_DIR}/{variant}/{avatar}/{execution}/{view}"


def lifelike_recordings(avatars: Iterable[str], executions: Iterable[str],
                        variants: Iterable[str]) -> list[dict[str, str]]:
    """Every lifelike performance a dataset holds: ``{variant, avatar, execution, view, path}``, avatar by
    avatar (so an interrupted run has whole avatars done)."""
    avatars, executions, variants = list(avatars), list(executions), list(variants)
    check_names(avatars, executions, [LIFELIKE_VIEW])
    for v in variants:
        get_variant(v)
    return [{"variant": v, "avatar": a, "execution": e, "view": LIFELIKE_VIEW, "path": lifelike_path(v, a, e)}
            for a in avatars for v in variants for e in executions]


def performance_of(rec: dict[str, str], seed: int) -> Performance:
    """The performance of one recording, with the test take's seed."""
    return perform(rec["avatar"], rec["execution"], rec["variant"], rec["view"], seed=seed + TAKE_SEEDS["test"])


def lifelike_truth_json(perf: Performance) -> dict[str, Any]:
    """The lifelike ground truth of one performance, as ``ground_truth.json`` holds it."""
    return {
        "version": DATASET_VERSION, "avatar": perf.avatar, "execution": perf.execution,
        "variant": perf.variant.name, "view": perf.view, "n_frames": int(len(perf.stamps)),
        "fps": float(perf.fps), "red": [bool(r) for r in perf.truth_red], "joints": list(JOINTS),
        "red_joints": [JOINTS[j] for j in range(N_JOINTS) if perf.truth_red[j]], "too_fast": bool(perf.too_fast),
        "reps": [list(r) for r in perf.reps], "tempos": [round(float(t), 4) for t in perf.tempos],
        "stamps": [round(float(s), 6) for s in perf.stamps],
    }


def estimator_faults(perf: Performance) -> np.ndarray | None:
    """The variant's estimator faults as (n, 25, 3): pixel offset ``dx, dy`` and 1 (kept) or 0 (missing);
    None when the performance has none."""
    exact = perf.camera.project(perf.joints)
    visible = exact[..., 2] > 0
    offset = np.where(visible[..., None], perf.keypoints[..., :2] - exact[..., :2], 0.0)
    lost = visible & ~(perf.keypoints[..., 2] > 0)
    if not lost.any() and not np.any(np.abs(offset) > 1e-9):
        return None
    return np.concatenate([offset, (~lost)[..., None].astype(np.float64)], axis=-1)


def lifelike_jobs(avatars: Iterable[str], executions: Iterable[str], variants: Iterable[str], *, seed: int = 0,
                  noise_sd: float = SENSOR_NOISE) -> list[RenderJob]:
    """One render-and-estimate job per lifelike recording."""
    jobs = []
    for rec in lifelike_recordings(avatars, executions, variants):
        perf = performance_of(rec, seed)
        jobs.append(RenderJob(
            path=rec["path"], avatar=rec["avatar"], joints=perf.joints, camera=perf.camera,
            noise_seed=(seed + TAKE_SEEDS["test"], *rec["path"].encode()), noise_sd=noise_sd,
            ground_truth=lifelike_truth_json(perf), faults=estimator_faults(perf),
            meta={"take": "lifelike", **{k: rec[k] for k in ("variant", "avatar", "execution", "view")},
                  "fps": float(perf.fps)}))
    return jobs


def write_lifelike_keypoints(out: Path, avatars: Iterable[str], executions: Iterable[str], variants: Iterable[str],
                             *, seed: int = 0, progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Write the lifelike performances' own keypoints (no estimator); returns the manifest entries."""
    entries = []
    for rec in lifelike_recordings(avatars, executions, variants):
        perf = performance_of(rec, seed)
        folder = Path(out) / rec["path"]
        folder.mkdir(parents=True, exist_ok=True)
        for stale in folder.glob("*_keypoints.json"):  # a variant whose length changed
            stale.unlink()
        write_sequence(folder, perf.keypoints)
        write_json_atomic(folder / GROUND_TRUTH_FILE, lifelike_truth_json(perf), indent=None)
        entries.append({**rec, "n_frames": int(len(perf.stamps)), "fps": float(perf.fps)})
        if progress is not None:
            progress(rec["path"])
    return entries


def lifelike_manifest(entries: list[dict[str, Any]], variants: Iterable[str]) -> dict[str, Any]:
    """The manifest's ``lifelike`` section: the variants' parameters and the recordings."""
    return {"view": LIFELIKE_VIEW, "variants": {v: asdict(get_variant(v)) for v in variants},
            "sequences": entries}

