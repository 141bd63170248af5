"""Sequences seen through a pose estimator: rendered frames, MediaPipe over them, OpenPose JSON on disk.

As the paper ran OpenPose over Blender renders of its avatars, every sequence here is drawn frame by
frame as a camera picture (:class:`sim.render.BodyRenderer`), given a camera's sensor noise (a
seeded gaussian per pixel, so that two recordings of the same performance are two noise draws) and
run through MediaPipe BlazePose in tracking mode, one fresh estimator per sequence. The keypoints go
to the sequence's folder as OpenPose JSON beside its ground truth (the exact simulated one) and a
``sequence.json`` with the content key.

Caching: the content key is a digest of everything that decides the keypoints: the world joints of
every frame (so the avatar, the execution, the view, the frame count and any motion change), the
camera, the avatar's appearance, the sensor noise and its seed, the renderer's output on probe
frames (so a change to the renderer shows without a version number to bump), and the estimator
(name, package version, settings, BODY_25 mapping). A folder whose ``sequence.json`` holds the same
key is not redone. Each sequence is written into a temporary folder and renamed into place when
complete, so an interrupted run leaves whole sequences only, and the next run resumes after them.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from importlib import metadata
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from adapters.openpose import write_sequence
from adapters.pose_estimator import (
    BODY25_FROM_BLAZEPOSE,
    MIN_VISIBILITY,
    MODEL_COMPLEXITY,
    MediaPipePoseEstimator,
    mediapipe_available,
    EstimatorUnavailable,
    MEDIAPIPE_VERSION,
)
from gwr.store import atomic_write_bytes
from sim.avatars import Avatar, get_avatar
from sim.camera import PinholeCamera
from sim.render import BodyRenderer, appearance_for

logger = logging.getLogger(__name__)

SEQUENCE_FILE = "sequence.json"
PARTIAL_DIR = ".partial"
SENSOR_NOISE = 2.0
"""Standard deviation of the camera's sensor noise, in grey levels of 0..255."""
ESTIMATORS: tuple[str, ...] = ("mediapipe",)
PROBE_FRAMES = 2
# Quiet the native logging of MediaPipe's workers (glog, TF Lite) before it is imported there.
_QUIET_NATIVE = {"GLOG_minloglevel": "2", "TF_CPP_MIN_LOG_LEVEL": "3"}


@dataclass(frozen=True)
class RenderJob:
    """One sequence to render and estimate.

    ``joints`` (n, 25, 3) are world coordinates placed in the view (what :class:`BodyRenderer`
    draws); ``ground_truth`` is written beside the keypoints as ``ground_truth.json``; ``meta``
    goes into ``sequence.json`` (take, execution, view, frame rate...). ``faults`` (n, 25, 3), when
    given, are put on the estimator's keypoints: a pixel offset ``dx, dy`` and 1 (kept) or 0 (the
    joint reported missing), an estimator worse than MediaPipe on clean renders.
    """

    path: str
    avatar: str | Avatar
    joints: np.ndarray = field(repr=False)
    camera: PinholeCamera
    noise_seed: tuple[int, ...]
    ground_truth: dict[str, Any] = field(repr=False)
    noise_sd: float = SENSOR_NOISE
    meta: dict[str, Any] = field(default_factory=dict)
    faults: np.ndarray | None = field(default=None, repr=False)


def estimator_info(name: str = "mediapipe") -> dict[str, Any]:
    """What identifies the estimator's output: its package version, settings and BODY_25 mapping."""
    if name not in ESTIMATORS:
        raise ValueError(f"unknown estimator {name!r} (known: {', '.join(ESTIMATORS)})")
    if not mediapipe_available():
        raise EstimatorUnavailable(f"estimator 'mediapipe' needs mediapipe=={MEDIAPIPE_VERSION}, which is not "
                                   "installed: pip install 'pepper-coach[camera]'")
    mapping = hashlib.sha256(json.dumps(BODY25_FROM_BLAZEPOSE, sort_keys=True).encode()).hexdigest()[:16]
    return {"name": name, "package": f"mediapipe {metadata.version('mediapipe')}", "model_complexity": MODEL_COMPLEXITY,
            "mode": "tracking", "smooth_landmarks": True, "min_visibility": MIN_VISIBILITY, "body25_mapping": mapping}


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _probe(job: RenderJob) -> str:
    """Digest of the renderer's pictures of a few of the job's frames (first, middle...)."""
    renderer = BodyRenderer(job.avatar, job.camera)
    picks = np.linspace(0, len(job.joints) - 1, PROBE_FRAMES).round().astype(int)
    return _digest(b"".join(renderer.render(job.joints[t]).tobytes() for t in picks))


def content_key(job: RenderJob, estimator: dict[str, Any]) -> str:
    """The digest of every input that decides the job's keypoints (module docstring)."""
    joints = np.ascontiguousarray(job.joints, dtype=np.float64)
    avatar = get_avatar(job.avatar)
    doc = {"joints": _digest(joints.tobytes()), "shape": list(joints.shape), "camera": job.camera.to_dict(),
           "avatar": avatar.to_dict(), "appearance": asdict(appearance_for(avatar.id)),
           "noise": [job.noise_sd, list(job.noise_seed)], "render": _probe(job), "estimator": estimator}
    if job.faults is not None:
        doc["faults"] = _digest(np.ascontiguousarray(job.faults, dtype=np.float64).tobytes())
    return _digest(json.dumps(doc, sort_keys=True).encode())


def _with_sensor_noise(frame: np.ndarray, rng: np.random.Generator, sd: float) -> np.ndarray:
    if sd <= 0:
        return frame
    noisy = frame.astype(np.float32) + rng.normal(0.0, sd, frame.shape).astype(np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def estimate_job(job: RenderJob) -> tuple[np.ndarray, float]:
    """Render every frame, add sensor noise, run a fresh MediaPipe estimator, put on the job's faults:
    keypoints (n, 25, 3) and the seconds rendering and estimating took."""
    renderer = BodyRenderer(job.avatar, job.camera)
    rng = np.random.default_rng(list(job.noise_seed))
    started = time.perf_counter()
    with MediaPipePoseEstimator() as estimator:
        keypoints = np.stack([estimator.estimate(_with_sensor_noise(renderer.render(j), rng, job.noise_sd))
                              for j in job.joints])
    seconds = time.perf_counter() - started
    if job.faults is not None:
        seen = keypoints[..., 2] > 0
        keypoints[..., :2] += np.where(seen[..., None], job.faults[..., :2], 0.0)
        keypoints[job.faults[..., 2] == 0] = 0.0
        inside = ((keypoints[..., 0] >= 0) & (keypoints[..., 0] <= job.camera.width - 1)
                  & (keypoints[..., 1] >= 0) & (keypoints[..., 1] <= job.camera.height - 1))
        keypoints[~inside] = 0.0
    return keypoints, seconds


def _write_json(path: Path, doc: Any) -> None:
    atomic_write_bytes(path, json.dumps(doc, allow_nan=False).encode("utf-8"))


def _replace_folder(partial: Path, final: Path) -> None:
    """Move the finished ``partial`` folder to ``final``, replacing an outdated one."""
    final.parent.mkdir(parents=True, exist_ok=True)
    trash = None
    if final.exists():
        trash = partial.with_name(partial.name + ".old")
        os.replace(final, trash)
    os.replace(partial, final)
    fd = os.open(final.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)


def run_job(job: RenderJob, out: str, key: str, estimator: dict[str, Any]) -> dict[str, Any]:
    """Estimate one job and write its folder atomically; returns what ``sequence.json`` records."""
    keypoints, seconds = estimate_job(job)
    partial = Path(out) / PARTIAL_DIR / f"{_digest(job.path.encode())[:16]}-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    write_sequence(partial, keypoints)
    _write_json(partial / "ground_truth.json", job.ground_truth)
    missing = int((~(keypoints[..., 2] > 0).any(axis=1)).sum())
    record = {"key": key, "path": job.path, "frames": len(keypoints), "estimator": estimator,
              "sensor_noise": job.noise_sd, "seconds": round(seconds, 3), "frames_without_person": missing,
              **job.meta}
    _write_json(partial / SEQUENCE_FILE, record)
    _replace_folder(partial, Path(out) / job.path)
    return record


ESTIMATOR_LOG = "estimator.log"


def _quiet_worker(log: str) -> None:
    """A worker's native messages (MediaPipe's absl and TF Lite lines on fd 2) go to ``log``, not the terminal."""
    os.environ.update(_QUIET_NATIVE)
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 2)
    os.close(fd)


def cached_record(out: Path, job: RenderJob, key: str) -> dict[str, Any] | None:
    """The folder's ``sequence.json`` when it holds ``key`` (its ground truth refreshed), else None."""
    folder = out / job.path
    try:
        record = json.loads((folder / SEQUENCE_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("key") != key:
        return None
    truth = folder / "ground_truth.json"
    try:
        current = json.loads(truth.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        current = None
    if current != job.ground_truth:  # the truth is not an input of the keypoints: refreshed in place
        _write_json(truth, job.ground_truth)
    return record


def write_jobs(out: Path, jobs: Sequence[RenderJob], *, estimator: str = "mediapipe", workers: int = 1,
               progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Render and estimate every job not cached in ``out``; ``workers`` processes (1: in this one).

    Returns the run's figures: sequences estimated and cached, wall time, and the records by path.
    """
    if workers < 1:
        raise ValueError(f"workers={workers} must be at least 1")
    paths = [j.path for j in jobs]
    if len(set(paths)) != len(paths):
        raise ValueError("two jobs write the same folder")
    info = estimator_info(estimator)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(out / PARTIAL_DIR, ignore_errors=True)  # what an interrupted run left half-written
    started = time.perf_counter()
    records: dict[str, dict[str, Any]] = {}
    todo: list[tuple[RenderJob, str]] = []
    for job in jobs:
        key = content_key(job, info)
        record = cached_record(out, job, key)
        if record is None:
            todo.append((job, key))
        else:
            records[job.path] = record
    if progress and records:
        progress(len(records))
    logger.info("%s: %d sequences cached, %d to render and estimate with %d worker(s)", out, len(records),
                len(todo), workers)
    if workers == 1 or len(todo) <= 1:
        for job, key in todo:
            records[job.path] = run_job(job, str(out), key, info)
            if progress:
                progress(1)
    else:
        _run_pool(out, todo, info, workers, records, progress)
    shutil.rmtree(out / PARTIAL_DIR, ignore_errors=True)
    wall = time.perf_counter() - started
    estimated = [records[j.path] for j, _ in todo]
    return {"estimated": len(todo), "cached": len(jobs) - len(todo), "workers": workers,
            "wall_s": round(wall, 2), "estimator": info,
            "estimate_s_per_frame": round(sum(r["seconds"] for r in estimated)
                                          / max(1, sum(r["frames"] for r in estimated)), 5),
            "records": records}


def _run_pool(out: Path, todo: list[tuple[RenderJob, str]], info: dict[str, Any], workers: int,
              records: dict[str, dict[str, Any]], progress: Callable[[int], None] | None) -> None:
    """The jobs over a pool of ``workers`` fresh processes (spawned: MediaPipe's threads do not fork)."""
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_quiet_worker,
                             initargs=(str(out / ESTIMATOR_LOG),)) as pool:
        pending: set[Future[dict[str, Any]]] = {pool.submit(run_job, job, str(out), key, info) for job, key in todo}
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    try:
                        record = future.result()
                    except BrokenProcessPool:
                        raise OSError(f"{out}: a worker process died (its messages: {out / ESTIMATOR_LOG}); "
                                      "finished sequences are kept, run again to resume") from None
                    records[record["path"]] = record
                    if progress:
                        progress(1)
        except BaseException:
            for future in pending:
                future.cancel()
            raise
