"""Live pose estimation: a camera frame in, 25 BODY_25 keypoints (pixels, confidence) out.

The paper ran OpenPose on a separate GPU computer; a Pepper session here gets its keypoints from
one of two backends behind the :class:`PoseEstimator` interface:

- :class:`MediaPipePoseEstimator`: MediaPipe BlazePose on the CPU (the ``[camera]`` extra,
  ``mediapipe==0.10.14``). Only ``model_complexity=1`` is used: its ``pose_landmark_full.tflite``
  and ``pose_detection.tflite`` ship in the wheel, whereas complexities 0 and 2 download their
  models at run time. BlazePose's 33 landmarks are mapped to BODY_25 by
  :func:`body25_from_blazepose` (pure numpy, usable without mediapipe).
- :class:`OpenPoseFolderWatcher`: for sites that run OpenPose with ``--write_json DIR`` on a GPU
  machine; it follows the newest ``*_keypoints.json`` file in that folder.

:func:`make_estimator` builds either by name and says clearly what is missing when the
``[camera]`` extra is not installed.
"""
from __future__ import annotations

import abc
import importlib.util
import logging
import os
import time
import warnings
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from adapters.openpose import (
    FILE_SUFFIX,
    OpenPoseError,
    follow_person,
    frame_number,
    read_frame,
)
from gwr.body25 import INDEX, N_JOINTS

if TYPE_CHECKING:
    from typing import Self

logger = logging.getLogger(__name__)

N_BLAZEPOSE = 33
BLAZEPOSE_LANDMARKS: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel", "right_heel",
    "left_foot_index", "right_foot_index",
)
_BP = {name: i for i, name in enumerate(BLAZEPOSE_LANDMARKS)}

# Each BODY_25 joint is the mean of these BlazePose landmarks (its confidence: their least
# visibility). BlazePose has one toe landmark per foot, so big and small toe share it.
BODY25_FROM_BLAZEPOSE: dict[str, tuple[str, ...]] = {
    "Nose": ("nose",), "Neck": ("left_shoulder", "right_shoulder"),
    "RShoulder": ("right_shoulder",), "RElbow": ("right_elbow",), "RWrist": ("right_wrist",),
    "LShoulder": ("left_shoulder",), "LElbow": ("left_elbow",), "LWrist": ("left_wrist",),
    "MidHip": ("left_hip", "right_hip"), "RHip": ("right_hip",), "RKnee": ("right_knee",),
    "RAnkle": ("right_ankle",), "LHip": ("left_hip",), "LKnee": ("left_knee",), "LAnkle": ("left_ankle",),
    "REye": ("right_eye",), "LEye": ("left_eye",), "REar": ("right_ear",), "LEar": ("left_ear",),
    "LBigToe": ("left_foot_index",), "LSmallToe": ("left_foot_index",), "LHeel": ("left_heel",),
    "RBigToe": ("right_foot_index",), "RSmallToe": ("right_foot_index",), "RHeel": ("right_heel",),
}
# (25, 33) averaging matrix and, per joint, the landmarks whose visibility bounds its confidence.
_MEAN = np.zeros((N_JOINTS, N_BLAZEPOSE))
for _joint, _sources in BODY25_FROM_BLAZEPOSE.items():
    _MEAN[INDEX[_joint], [_BP[s] for s in _sources]] = 1.0 / len(_sources)
_SOURCES = _MEAN > 0

MIN_VISIBILITY = 0.1
"""Landmarks BlazePose sees less than this are reported missing (``c == 0``), as OpenPose does."""

MEDIAPIPE_VERSION = "0.10.14"
MODEL_COMPLEXITY = 1
_SHIPPED_MODELS = ("modules/pose_landmark/pose_landmark_full.tflite", "modules/pose_detection/pose_detection.tflite")
KINDS: tuple[str, ...] = ("mediapipe", "openpose")


class EstimatorUnavailable(OSError):
    """The estimator cannot run in this environment (a package or model is missing)."""


def missing_pose(n: int | None = None) -> np.ndarray:
    """All-missing BODY_25 keypoints: shape (25, 3), or (n, 25, 3)."""
    return np.zeros((N_JOINTS, 3) if n is None else (n, N_JOINTS, 3))


def body25_from_blazepose(landmarks: np.ndarray, width: int, height: int, *,
                          min_visibility: float = MIN_VISIBILITY) -> np.ndarray:
    """BODY_25 keypoints of one person from BlazePose's 33 landmarks.

    Parameters
    ----------
    landmarks : ndarray of shape (33, 4) or (33, 3)
        ``x, y`` normalised to the image (0..1), ``z`` (ignored), ``visibility`` 0..1 (the last
        column; with 3 columns there is no ``z``).
    width, height : int
        the image's size in pixels.
    min_visibility : float, default=0.1

    Returns
    -------
    ndarray of shape (25, 3)
        ``x, y`` pixels and confidence (the least visibility of the landmarks a joint is made
        of: ``Neck`` from both shoulders, ``MidHip`` from both hips); ``0, 0, 0`` where that is
        below ``min_visibility`` or the point lies outside the image.
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[0] != N_BLAZEPOSE or lm.shape[1] not in (3, 4):
        raise ValueError(f"landmarks have shape {lm.shape}, expected ({N_BLAZEPOSE}, 4) or ({N_BLAZEPOSE}, 3)")
    if width <= 0 or height <= 0:
        raise ValueError(f"image size {width}x{height} must be positive")
    if not np.isfinite(lm).all():
        raise ValueError("landmarks hold NaN or infinite values")
    xy = (_MEAN @ lm[:, :2]) * np.array([width, height], dtype=np.float64)
    conf = np.where(_SOURCES, np.clip(lm[:, -1], 0.0, 1.0)[None, :], np.inf).min(axis=1)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] <= width - 1) & (xy[:, 1] >= 0) & (xy[:, 1] <= height - 1)
    out = np.concatenate([xy, conf[:, None]], axis=1)
    out[~(inside & (conf >= min_visibility))] = 0.0
    return out


def check_frame(frame: np.ndarray) -> np.ndarray:
    """``frame`` itself if it is an (H, W, 3) uint8 BGR image; a one-line ``ValueError`` if not."""
    arr = np.asarray(frame)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"frame is {arr.shape} {arr.dtype}, expected (height, width, 3) uint8 BGR")
    return arr


class PoseEstimator(abc.ABC):
    """One person's BODY_25 keypoints per camera frame; close it (or use ``with``) when done."""

    @abc.abstractmethod
    def estimate(self, frame: np.ndarray) -> np.ndarray:
        """Keypoints of the person in ``frame`` ((H, W, 3) uint8 BGR).

        Returns an ndarray of shape (25, 3): ``x, y`` in the frame's pixels and confidence;
        ``0, 0, 0`` for a joint not found (all zero when nobody is seen).
        """

    def close(self) -> None:
        """Release the backend's resources; estimating afterwards is an error."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


# ------------------------------------------------------------------------------ MediaPipe BlazePose


def mediapipe_available() -> bool:
    """Whether the ``[camera]`` extra (mediapipe) is importable here."""
    return importlib.util.find_spec("mediapipe") is not None


def _import_mediapipe() -> Any:
    if not mediapipe_available():
        raise EstimatorUnavailable(
            f"pose estimator 'mediapipe' needs mediapipe=={MEDIAPIPE_VERSION}, which is not installed: "
            "pip install 'pepper-coach[camera]'")
    import mediapipe  # optional dependency (the [camera] extra), imported on demand

    root = Path(mediapipe.__file__).parent
    missing = [m for m in _SHIPPED_MODELS if not (root / m).is_file()]
    if missing:
        # Without them mediapipe would try to download the models: never at run time.
        raise EstimatorUnavailable(f"mediapipe {mediapipe.__version__} at {root} lacks {', '.join(missing)} "
                                   f"(expected in the mediapipe=={MEDIAPIPE_VERSION} wheel)")
    return mediapipe


class MediaPipePoseEstimator(PoseEstimator):
    """MediaPipe BlazePose (full model, CPU), mapped to BODY_25.

    ``static_image_mode`` runs the person detector on every frame (unrelated photographs);
    otherwise BlazePose tracks the person from frame to frame, which is faster and steadier on
    video. ``min_detection_confidence`` and ``min_tracking_confidence`` are BlazePose's own.
    """

    def __init__(self, *, static_image_mode: bool = False, min_detection_confidence: float = 0.5,
                 min_tracking_confidence: float = 0.5, min_visibility: float = MIN_VISIBILITY) -> None:
        for name, value in (("min_detection_confidence", min_detection_confidence),
                            ("min_tracking_confidence", min_tracking_confidence), ("min_visibility", min_visibility)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name}={value} must lie in [0, 1]")
        mp = _import_mediapipe()
        self.min_visibility = min_visibility
        self._pose = mp.solutions.pose.Pose(
            static_image_mode=static_image_mode, model_complexity=MODEL_COMPLEXITY, smooth_landmarks=False,
            min_detection_confidence=min_detection_confidence, min_tracking_confidence=min_tracking_confidence)
        logger.info("MediaPipe BlazePose %s ready (complexity %d, static=%s)", mp.__version__, MODEL_COMPLEXITY,
                    static_image_mode)

    def landmarks(self, frame: np.ndarray) -> np.ndarray | None:
        """BlazePose's raw (33, 4) landmarks (normalised x, y, z, visibility), or None if nobody."""
        if self._pose is None:
            raise RuntimeError("MediaPipePoseEstimator is closed")
        rgb = cv2.cvtColor(check_frame(frame), cv2.COLOR_BGR2RGB)
        with warnings.catch_warnings():
            # protobuf 4 deprecates an API mediapipe 0.10.14 calls on every frame.
            warnings.filterwarnings("ignore", message="SymbolDatabase.GetPrototype", category=UserWarning)
            result = self._pose.process(rgb)
        if result.pose_landmarks is None:
            return None
        return np.array([[p.x, p.y, p.z, p.visibility] for p in result.pose_landmarks.landmark], dtype=np.float64)

    def estimate(self, frame: np.ndarray) -> np.ndarray:
        lm = self.landmarks(frame)
        if lm is None:
            return missing_pose()
        height, width = frame.shape[:2]
        return body25_from_blazepose(lm, width, height, min_visibility=self.min_visibility)

    def close(self) -> None:
        if self._pose is not None:
            self._pose.close()
            self._pose = None


# ------------------------------------------------------------------------------- OpenPose watcher


class OpenPoseFolderWatcher(PoseEstimator):
    """The newest pose OpenPose wrote into its ``--write_json`` folder (on a GPU machine).

    OpenPose sees its own camera stream, so :meth:`estimate` does not look at the frame: it
    returns the pose of the newest complete ``*_keypoints.json`` file, scaled from OpenPose's
    ``source_size`` (default: the same size as the frame) to the frame, following one person
    across frames (:func:`adapters.openpose.follow_person`). A file that does not parse yet is
    taken to be half-written and retried for ``settle_s`` seconds, then skipped with a warning.
    :meth:`poll` gives every new frame in order, for consumers that must not drop frames.
    ``max_age_s``: a pose older than this (by the clock of the watcher) is reported missing.
    """

    def __init__(self, folder: str | os.PathLike[str], *, source_size: tuple[int, int] | None = None,
                 settle_s: float = 1.0, max_age_s: float | None = 1.0) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ValueError(f"{self.folder}: not a folder (expected OpenPose's --write_json folder)")
        if source_size is not None and (source_size[0] <= 0 or source_size[1] <= 0):
            raise ValueError(f"source_size={source_size} must be a positive (width, height)")
        self.source_size = source_size
        self.settle_s = settle_s
        self.max_age_s = max_age_s
        self._last_frame = -1
        self._failing: dict[Path, float] = {}
        self._followed: np.ndarray | None = None
        self._latest = missing_pose()
        self._latest_at = -np.inf

    def _new_files(self) -> list[tuple[int, Path]]:
        try:
            entries = list(os.scandir(self.folder))
        except OSError as exc:
            raise OSError(f"{self.folder}: cannot list: {exc.strerror or exc}") from None
        found = []
        for entry in entries:
            if entry.name.endswith(FILE_SUFFIX):
                try:
                    number = frame_number(entry.name)
                except OpenPoseError:
                    continue
                if number > self._last_frame:
                    found.append((number, Path(entry.path)))
        return sorted(found)

    def poll(self) -> list[tuple[int, np.ndarray]]:
        """``(frame number, (25, 3) keypoints in OpenPose's pixels)`` of each new complete frame."""
        out: list[tuple[int, np.ndarray]] = []
        for number, path in self._new_files():
            try:
                people = [p for p in read_frame(path) if (p[:, 2] > 0).any()]
            except OpenPoseError as exc:
                first = self._failing.setdefault(path, time.monotonic())
                if time.monotonic() - first < self.settle_s:
                    break  # probably still being written: keep the order, retry next poll
                logger.warning("skipping %s", exc)
                people = None
            self._failing.pop(path, None)
            self._last_frame = number
            if people is None:
                continue
            if people:
                self._followed = people[follow_person(people, self._followed)]
                pose = self._followed.copy()
            else:
                pose = missing_pose()
            out.append((number, pose))
        if out:
            self._latest, self._latest_at = out[-1][1], time.monotonic()
        return out

    def estimate(self, frame: np.ndarray) -> np.ndarray:
        height, width = check_frame(frame).shape[:2]
        self.poll()
        if self.max_age_s is not None and time.monotonic() - self._latest_at > self.max_age_s:
            return missing_pose()
        pose = self._latest.copy()
        if self.source_size is not None:
            scale = np.array([width / self.source_size[0], height / self.source_size[1]])
            pose[:, :2] *= scale
        return pose


# ---------------------------------------------------------------------------------------- factory


def make_estimator(kind: str, **options: Any) -> PoseEstimator:
    """The pose estimator named ``kind``: ``"mediapipe"`` (alias ``"camera"``) or ``"openpose"``.

    ``options`` go to the estimator's constructor (``folder=`` is required for ``"openpose"``).
    Raises :class:`EstimatorUnavailable` when mediapipe is not installed, ``ValueError`` for an
    unknown kind or bad options.
    """
    if kind in ("mediapipe", "camera"):
        return MediaPipePoseEstimator(**options)
    if kind == "openpose":
        if "folder" not in options:
            raise ValueError("pose estimator 'openpose' needs folder= (OpenPose's --write_json folder)")
        return OpenPoseFolderWatcher(**options)
    raise ValueError(f"unknown pose estimator {kind!r} (known: {', '.join(KINDS)}, camera)")
