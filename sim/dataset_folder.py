"""``coach dataset``'s two writers: the simulated keypoints, or the frames rendered and seen by MediaPipe.

Both write the same layout, takes and ground truth (:mod:`sim.dataset`), optionally the lifelike
performances (:mod:`sim.lifelike_dataset`), and the manifest last (its presence marks a complete
dataset; it is removed when a run starts, so an interrupted run never leaves an outdated one).

- :func:`write_dataset`: the simulated keypoints; take ``t`` with jitter seed ``seed + TAKE_SEEDS[t]``,
  so ``seed=0`` gives the noise draws of the in-memory experiments.
- :func:`write_rendered_dataset`: every recording rendered and run through MediaPipe
  (:mod:`sim.estimated`: cached by content key, resumable, a process pool); take ``t`` gets the
  sensor-noise seed ``seed + TAKE_SEEDS[t]`` with the recording's path, so the training, enrolment
  and test takes are distinct recordings of the same performance.
"""
from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from adapters.openpose import write_sequence
from sim.dataset import (
    AVATAR_IDS,
    CAMERA,
    EXECUTIONS,
    GROUND_TRUTH_FILE,
    MANIFEST_FILE,
    N_FRAMES,
    TAKE_SEEDS,
    VIEWS,
    check_names,
    ground_truth,
    ground_truth_json,
    manifest,
    observed_keypoints,
    recordings,
    write_json_atomic,
)
from sim.estimated import SENSOR_NOISE, RenderJob, write_jobs
from sim.lifelike_dataset import lifelike_jobs, lifelike_manifest, lifelike_recordings, write_lifelike_keypoints
from sim.render import sequence_joints

logger = logging.getLogger(__name__)


def n_sequences(avatars: Iterable[str], executions: Iterable[str], views: Iterable[str],
                variants: Iterable[str] = (), lifelike_avatars: Iterable[str] | None = None) -> int:
    """How many sequences a dataset of these names holds (for a progress bar)."""
    avatars, executions = list(avatars), list(executions)
    lifelike = avatars if lifelike_avatars is None else list(lifelike_avatars)
    return len(recordings(avatars, executions, views)) + len(lifelike_recordings(lifelike, executions, variants))


def _start(out: Path, avatars: list[str], executions: list[str], views: list[str], variants: list[str],
           lifelike_avatars: Iterable[str] | None) -> list[str]:
    """Checks the names, removes the manifest; returns the avatars of the lifelike performances."""
    check_names(avatars, executions, views)
    lifelike = avatars if lifelike_avatars is None else list(lifelike_avatars)
    outside = [a for a in lifelike if a not in avatars]
    if outside:
        raise ValueError(f"lifelike avatars {', '.join(outside)} are not among the dataset's avatars "
                         f"{','.join(avatars)} (their enrolment take is needed)")
    lifelike_recordings(lifelike, executions, variants)  # checks the variants' names
    out.mkdir(parents=True, exist_ok=True)
    (out / MANIFEST_FILE).unlink(missing_ok=True)  # incomplete until written again, last
    return lifelike


def write_dataset(out: Path, *, avatars: Iterable[str] = AVATAR_IDS, executions: Iterable[str] = EXECUTIONS,
                  views: Iterable[str] = VIEWS, variants: Iterable[str] = (),
                  lifelike_avatars: Iterable[str] | None = None, n_frames: int = N_FRAMES,
                  jitter_px: float = 0.0, seed: int = 0, freeze_holds: bool = True,
                  progress: Callable[[str], None] | None = None) -> Path:
    """Write every recording as simulated OpenPose JSON plus its ground truth, then the manifest; its path."""
    avatars, executions, views, variants = list(avatars), list(executions), list(views), list(variants)
    out = Path(out)
    lifelike_of = _start(out, avatars, executions, views, variants, lifelike_avatars)
    sequences = []
    for rec in recordings(avatars, executions, views):
        a, e, v = rec["avatar"], rec["execution"], rec["view"]
        folder = out / rec["path"]
        keypoints = observed_keypoints(a, e, v, n_frames=n_frames, jitter_px=jitter_px,
                                       seed=seed + TAKE_SEEDS[rec["take"]], freeze_holds=freeze_holds)
        write_sequence(folder, keypoints)
        write_json_atomic(folder / GROUND_TRUTH_FILE, ground_truth_json(
            ground_truth(a, e, v, n_frames=n_frames)), indent=None)
        sequences.append({**rec, "n_frames": n_frames})
        if progress is not None:
            progress(rec["path"])
    lifelike = write_lifelike_keypoints(out, lifelike_of, executions, variants, seed=seed, progress=progress)
    doc = manifest(name="Virtual-Squat (simulated keypoints)", avatars=avatars, executions=executions,
                   views=views, n_frames=n_frames, seed=seed, sequences=sequences,
                   jitter_px=jitter_px, freeze_holds=freeze_holds, estimator=None,
                   lifelike=lifelike_manifest(lifelike, variants) if variants else None)
    path = out / MANIFEST_FILE
    write_json_atomic(path, doc)
    logger.info("wrote %d sequences to %s", len(sequences) + len(lifelike), out)
    return path


def virtual_squat_jobs(avatars: Iterable[str], executions: Iterable[str], views: Iterable[str], *,
                       n_frames: int = N_FRAMES, seed: int = 0, noise_sd: float = SENSOR_NOISE) -> list[RenderJob]:
    """One render-and-estimate job per recording of :func:`sim.dataset.recordings`."""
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
                           variants: Iterable[str] = (), lifelike_avatars: Iterable[str] | None = None,
                           n_frames: int = N_FRAMES, seed: int = 0,
                           noise_sd: float = SENSOR_NOISE, estimator: str = "mediapipe", workers: int = 1,
                           progress: Callable[[int], None] | None = None) -> tuple[Path, dict[str, Any]]:
    """Render and estimate every recording not cached yet, then write the manifest (last).

    Returns the manifest's path and the run's figures (:func:`sim.estimated.write_jobs`).
    """
    avatars, executions, views, variants = list(avatars), list(executions), list(views), list(variants)
    if not noise_sd >= 0:
        raise ValueError(f"sensor noise {noise_sd} must be a number >= 0")
    out = Path(out)
    lifelike_of = _start(out, avatars, executions, views, variants, lifelike_avatars)
    squat = virtual_squat_jobs(avatars, executions, views, n_frames=n_frames, seed=seed, noise_sd=noise_sd)
    lifelike = lifelike_jobs(lifelike_of, executions, variants, seed=seed, noise_sd=noise_sd)
    run = write_jobs(out, squat + lifelike, estimator=estimator, workers=workers, progress=progress)
    records = run["records"]
    sequences = [{**{k: job.meta[k] for k in ("take", "avatar", "execution", "view")}, "path": job.path,
                  "n_frames": n_frames} for job in squat]
    entries = [{**{k: job.meta[k] for k in ("variant", "avatar", "execution", "view", "fps")}, "path": job.path,
                "n_frames": len(job.joints)} for job in lifelike]
    frames = sum(r["frames"] for r in records.values())
    doc = manifest(name=f"Virtual-Squat (rendered, seen by {estimator})", avatars=avatars, executions=executions,
                   views=views, n_frames=n_frames, seed=seed, sequences=sequences, jitter_px=None,
                   estimator=run["estimator"], sensor_noise=noise_sd,
                   estimation={"frames": frames, "cpu_s": round(sum(r["seconds"] for r in records.values()), 1),
                               "frames_without_person": sum(r["frames_without_person"] for r in records.values()),
                               "last_run": {k: run[k] for k in ("estimated", "cached", "workers", "wall_s",
                                                                "estimate_s_per_frame")}},
                   lifelike=lifelike_manifest(entries, variants) if variants else None)
    path = out / MANIFEST_FILE
    write_json_atomic(path, doc)
    logger.info("%s: %d sequences (%d estimated, %d cached) in %.1f s", out, len(records), run["estimated"],
                run["cached"], run["wall_s"])
    return path, run
