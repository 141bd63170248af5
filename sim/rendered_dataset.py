"""The Virtual-Squat dataset seen through MediaPipe: every recording rendered and estimated, cached.

The same folder layout, takes and ground truth as the keypoint dataset (:mod:`sim.dataset`); only
the keypoints differ: they are what MediaPipe reports on the rendered frames (:mod:`sim.estimated`).
Take ``t`` of a recording gets the sensor-noise seed ``seed + TAKE_SEEDS[t]`` (with the recording's
path), so the training, enrolment and test takes are distinct recordings of the same performance.
"""
from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from sim.dataset import (
    AVATAR_IDS,
    CAMERA,
    EXECUTIONS,
    MANIFEST_FILE,
    N_FRAMES,
    TAKE_SEEDS,
    VIEWS,
    check_names,
    ground_truth,
    ground_truth_json,
    manifest,
    recordings,
    write_json_atomic,
)
from sim.estimated import SENSOR_NOISE, RenderJob, write_jobs
from sim.render import sequence_joints

logger = logging.getLogger(__name__)


def virtual_squat_jobs(avatars: Iterable[str], executions: Iterable[str], views: Iterable[str], *,
                       n_frames: int = N_FRAMES, seed: int = 0, noise_sd: float = SENSOR_NOISE) -> list[RenderJob]:
    """One job per recording of :func:`sim.dataset.recordings`."""
    jobs = []
    for rec in recordings(avatars, executions, views):
        a, e, v = rec["avatar"], rec["execution"], rec["view"]
        jobs.append(RenderJob(
            path=rec["path"], avatar=a, joints=sequence_joints(a, e, v, n_frames=n_frames), camera=CAMERA,
            noise_seed=(seed + TAKE_SEEDS[rec["take"]], *rec["path"].encode()), noise_sd=noise_sd,
            ground_truth=ground_truth_json(ground_truth(a, e, v, n_frames=n_frames)),
            meta={k: rec[k] for k in ("take", "avatar", "execution", "view")} | {"fps": 30.0}))
    return jobs


def write_rendered_dataset(out: Path, *, avatars: Iterable[str] = AVATAR_IDS,
                           executions: Iterable[str] = EXECUTIONS, views: Iterable[str] = VIEWS,
                           n_frames: int = N_FRAMES, seed: int = 0, noise_sd: float = SENSOR_NOISE,
                           estimator: str = "mediapipe", workers: int = 1,
                           progress: Callable[[int], None] | None = None) -> tuple[Path, dict[str, Any]]:
    """Render and estimate every recording not cached yet, then write the manifest (last).

    Returns the manifest's path and the run's figures (:func:`sim.estimated.write_jobs`).
    """
    avatars, executions, views = list(avatars), list(executions), list(views)
    check_names(avatars, executions, views)
    if not noise_sd >= 0:
        raise ValueError(f"sensor noise {noise_sd} must be a number >= 0")
    jobs = virtual_squat_jobs(avatars, executions, views, n_frames=n_frames, seed=seed, noise_sd=noise_sd)
    (Path(out) / MANIFEST_FILE).unlink(missing_ok=True)  # incomplete until written again, last
    run = write_jobs(Path(out), jobs, estimator=estimator, workers=workers, progress=progress)
    sequences = [{**{k: job.meta[k] for k in ("take", "avatar", "execution", "view")}, "path": job.path,
                  "n_frames": n_frames} for job in jobs]
    records = run["records"].values()
    doc = manifest(name=f"Virtual-Squat (rendered, seen by {estimator})", avatars=avatars, executions=executions,
                   views=views, n_frames=n_frames, seed=seed, sequences=sequences, jitter_px=None,
                   estimator=run["estimator"], sensor_noise=noise_sd,
                   estimation={"frames": sum(r["frames"] for r in records),
                               "cpu_s": round(sum(r["seconds"] for r in records), 1),
                               "frames_without_person": sum(r["frames_without_person"] for r in records),
                               "last_run": {k: run[k] for k in ("estimated", "cached", "workers", "wall_s",
                                                                "estimate_s_per_frame")}})
    path = Path(out) / MANIFEST_FILE
    write_json_atomic(path, doc)
    logger.info("%s: %d sequences (%d estimated, %d cached) in %.1f s", out, len(jobs), run["estimated"],
                run["cached"], run["wall_s"])
    return path, run
