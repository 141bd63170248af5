"""Where the experiments' keypoints come from: generated in memory, or read from a dataset folder.

Both sources answer the same questions (:class:`Source`): the expert's training sequence, each
avatar's enrolment baseline, every test sequence, the ground truth of a test sequence, and the
lifelike performances when there are any. :class:`Observations` generates OpenPose-like keypoints
in memory (:func:`sim.dataset.observed_keypoints`); :class:`DatasetObservations` reads a folder
written by ``coach dataset`` (simulated keypoints, or MediaPipe run over rendered frames), whose
ground truth is always the exact simulated one.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol as TypingProtocol

import numpy as np

from adapters.openpose import OpenPoseError, read_sequence
from sim.dataset import (
    AVATAR_IDS,
    EXECUTIONS,
    EXPERT,
    GROUND_TRUTH_FILE,
    MANIFEST_FILE,
    TAKE_SEEDS,
    VIEWS,
    ground_truth,
    observed_keypoints,
    take_path,
)
from sim.lifelike import get_variant
from sim.lifelike_dataset import ALL_VARIANTS, lifelike_recordings, performance_of

logger = logging.getLogger(__name__)

HORIZONS: tuple[int, ...] = (1, 5, 10, 25, 50, 100)


@dataclass(frozen=True)
class Protocol:
    """What data each experiment sees and how it is scored (:mod:`sim.experiments`)."""

    jitter_px: float = 1.0
    freeze_holds: bool = True
    train_seed: int = TAKE_SEEDS["training"]
    baseline_seed: int = TAKE_SEEDS["enrolment"]
    test_seed: int = TAKE_SEEDS["test"]
    flag_fraction: float = 0.1
    n_frames: int = 100
    expert: str = EXPERT
    avatars: tuple[str, ...] = AVATAR_IDS
    executions: tuple[str, ...] = EXECUTIONS
    views: tuple[str, ...] = VIEWS
    horizons: tuple[int, ...] = HORIZONS
    variants: tuple[str, ...] = ALL_VARIANTS  # the lifelike table's (in memory); () for none

    def check(self) -> "Protocol":
        if self.expert not in self.avatars:
            raise ValueError(f"avatars {','.join(self.avatars)} must include the expert {self.expert}")
        unknown = [a for a in self.avatars if a not in AVATAR_IDS]
        unknown += [e for e in self.executions if e not in EXECUTIONS]
        unknown += [v for v in self.views if v not in VIEWS]
        if unknown:
            raise ValueError(f"unknown avatar/execution/view {', '.join(unknown)}")
        if "centered" not in self.views:
            raise ValueError("views must include 'centered' (Table 3 and the forgetting check)")
        if "correct" not in self.executions:
            raise ValueError("executions must include 'correct' (the enrolment baseline)")
        if len({self.train_seed, self.baseline_seed, self.test_seed}) != 3:
            raise ValueError("train_seed, baseline_seed and test_seed must differ (distinct noise draws)")
        if not 0.0 < self.flag_fraction <= 1.0:
            raise ValueError(f"flag_fraction={self.flag_fraction} must lie in (0, 1]")
        if not self.horizons or min(self.horizons) < 1:
            raise ValueError(f"horizons {self.horizons} must be positive")
        for v in self.variants:
            get_variant(v)
        return self


@dataclass
class LifelikeCase:
    """One lifelike performance and what a perfect coach would say about it."""

    avatar: str
    execution: str
    variant: str
    keypoints: np.ndarray  # (n, 25, 3) px
    stamps: np.ndarray  # (n,) s
    fps: float
    truth_red: np.ndarray  # (25,) bool
    too_fast: bool
    reps: list[tuple[int, int]]
    tempos: list[float]


class Source(TypingProtocol):
    """What the experiments read (both sources below implement it)."""

    protocol: Protocol

    def describe(self) -> dict[str, Any]: ...
    def train(self) -> np.ndarray: ...
    def baseline(self, avatar: str) -> np.ndarray: ...
    def test(self, avatar: str, execution: str, view: str = "centered") -> np.ndarray: ...
    def truth(self, avatar: str, execution: str, view: str) -> np.ndarray: ...
    def lifelike(self) -> list[LifelikeCase]: ...


def flagged_truth(red_frames: np.ndarray, flag_fraction: float) -> np.ndarray:
    """Ground-truth joint status (25,) bool: red in >= ``flag_fraction`` of the frames."""
    return np.asarray(red_frames, dtype=bool).mean(axis=0) >= flag_fraction


class Observations:
    """Every observed sequence and ground truth an experiment needs, generated in memory once."""

    def __init__(self, protocol: Protocol) -> None:
        self.protocol = protocol
        self._cache: dict[tuple[str, str, str, int], np.ndarray] = {}
        self._truth: dict[tuple[str, str, str], np.ndarray] = {}
        self._lifelike: list[LifelikeCase] | None = None

    def describe(self) -> dict[str, Any]:
        p = self.protocol
        return {"kind": "simulated", "name": "Virtual-Squat (simulated keypoints, in memory)", "estimator": None,
                "jitter_px": p.jitter_px, "freeze_holds": p.freeze_holds, "lifelike_variants": list(p.variants)}

    def observe(self, avatar: str, execution: str, view: str, seed: int) -> np.ndarray:
        """Keypoints (n, 25, 3) as OpenPose would report them (jitter frozen over exact holds)."""
        key = (avatar, execution, view, seed)
        if key not in self._cache:
            p = self.protocol
            self._cache[key] = observed_keypoints(avatar, execution, view, n_frames=p.n_frames,
                                                  jitter_px=p.jitter_px, seed=seed, freeze_holds=p.freeze_holds)
        return self._cache[key]

    def train(self) -> np.ndarray:
        return self.observe(self.protocol.expert, "correct", "centered", self.protocol.train_seed)

    def baseline(self, avatar: str) -> np.ndarray:
        return self.observe(avatar, "correct", "centered", self.protocol.baseline_seed)

    def test(self, avatar: str, execution: str, view: str = "centered") -> np.ndarray:
        return self.observe(avatar, execution, view, self.protocol.test_seed)

    def truth(self, avatar: str, execution: str, view: str) -> np.ndarray:
        key = (avatar, execution, view)
        if key not in self._truth:
            red = ground_truth(avatar, execution, view, n_frames=self.protocol.n_frames)["red_frames"]
            self._truth[key] = flagged_truth(red, self.protocol.flag_fraction)
        return self._truth[key]

    def lifelike(self) -> list[LifelikeCase]:
        """The performances themselves (:func:`sim.lifelike.perform`), centred, the test take's seed."""
        if self._lifelike is None:
            p = self.protocol
            self._lifelike = []
            for rec in lifelike_recordings(p.avatars, p.executions, p.variants):
                perf = performance_of(rec, 0)
                self._lifelike.append(LifelikeCase(perf.avatar, perf.execution, rec["variant"], perf.keypoints,
                                                   perf.stamps, perf.fps, perf.truth_red, perf.too_fast, perf.reps,
                                                   perf.tempos))
        return self._lifelike


def read_manifest(folder: Path) -> dict[str, Any]:
    """A dataset's manifest; a one-line ``ValueError`` when it is missing or malformed."""
    path = Path(folder) / MANIFEST_FILE
    if not path.is_file():
        raise ValueError(f"{path}: missing (not a dataset written by 'coach dataset', or not finished)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not readable JSON ({exc})") from None
    for key, kind in (("avatars", dict), ("executions", list), ("views", list), ("n_frames", int),
                      ("sequences", list)):
        if not isinstance(doc.get(key), kind):
            raise ValueError(f"{path}: field {key!r} missing or not a {kind.__name__}")
    return doc


class DatasetObservations:
    """The same questions answered from a dataset folder written by ``coach dataset``.

    ``avatars`` and ``views`` pick a subset of the dataset's; the executions are all of its. A dataset
    without training or enrolment takes (one written before they existed) falls back to the test
    take, and says so in :meth:`describe`.
    """

    def __init__(self, folder: str | Path, *, avatars: tuple[str, ...] | None = None,
                 views: tuple[str, ...] | None = None, flag_fraction: float = 0.1) -> None:
        self.folder = Path(folder)
        self.manifest = read_manifest(self.folder)
        m = self.manifest
        for kind, chosen, known in (("avatar", avatars, list(m["avatars"])), ("view", views, m["views"])):
            missing = [x for x in (chosen or ()) if x not in known]
            if missing:
                raise ValueError(f"{self.folder / MANIFEST_FILE}: the dataset has no {kind} "
                                 f"{', '.join(missing)} (it has {','.join(known)})")
        self.protocol = Protocol(
            jitter_px=float(m.get("jitter_px") or 0.0), freeze_holds=bool(m.get("freeze_holds", True)),
            flag_fraction=flag_fraction, n_frames=int(m["n_frames"]), expert=str(m.get("expert", EXPERT)),
            avatars=tuple(avatars or m["avatars"]), executions=tuple(m["executions"]),
            views=tuple(views or m["views"]), variants=tuple((m.get("lifelike") or {}).get("variants", ()))).check()
        self._paths = {(s.get("take", "test"), s["avatar"], s["execution"], s["view"]): s["path"]
                       for s in m["sequences"] if "path" in s}
        self._cache: dict[str, np.ndarray] = {}
        self._truth: dict[tuple[str, str, str], np.ndarray] = {}
        self._lifelike: list[LifelikeCase] | None = None
        self.fallbacks: list[str] = []

    def describe(self) -> dict[str, Any]:
        m = self.manifest
        return {"kind": "dataset", "path": str(self.folder), "name": m.get("name"),
                "estimator": m.get("estimator"), "jitter_px": m.get("jitter_px"),
                "sensor_noise": m.get("sensor_noise"), "takes_missing": sorted(set(self.fallbacks))}

    def _read(self, take: str, avatar: str, execution: str, view: str) -> np.ndarray:
        rel = self._paths.get((take, avatar, execution, view))
        if rel is None and take != "test":
            self.fallbacks.append(take)
            logger.warning("%s: no %s take of %s/%s/%s; using the test take", self.folder, take, avatar,
                           execution, view)
            return self._read("test", avatar, execution, view)
        if rel is None:
            raise ValueError(f"{self.folder / MANIFEST_FILE}: no sequence {avatar}/{execution}/{view}")
        if rel not in self._cache:
            try:
                seq = read_sequence(self.folder / rel)
            except OpenPoseError as exc:
                raise ValueError(str(exc)) from None
            if len(seq) != self.protocol.n_frames:
                raise ValueError(f"{self.folder / rel}: {len(seq)} frames, the manifest says "
                                 f"{self.protocol.n_frames}")
            self._cache[rel] = seq.keypoints
        return self._cache[rel]

    def train(self) -> np.ndarray:
        return self._read("training", self.protocol.expert, "correct", "centered")

    def baseline(self, avatar: str) -> np.ndarray:
        return self._read("enrolment", avatar, "correct", "centered")

    def test(self, avatar: str, execution: str, view: str = "centered") -> np.ndarray:
        return self._read("test", avatar, execution, view)

    def truth(self, avatar: str, execution: str, view: str) -> np.ndarray:
        key = (avatar, execution, view)
        if key not in self._truth:
            path = self.folder / take_path("test", avatar, execution, view) / GROUND_TRUTH_FILE
            try:
                red = np.array(json.loads(path.read_text(encoding="utf-8"))["red_frames"], dtype=bool)
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"{path}: unreadable ground truth ({exc})") from None
            if red.shape != (self.protocol.n_frames, 25):
                raise ValueError(f"{path}: red_frames has shape {red.shape}, expected "
                                 f"({self.protocol.n_frames}, 25)")
            self._truth[key] = flagged_truth(red, self.protocol.flag_fraction)
        return self._truth[key]

    def lifelike(self) -> list[LifelikeCase]:
        """The dataset's lifelike performances (of the chosen avatars), with their ground truth."""
        if self._lifelike is not None:
            return self._lifelike
        section = self.manifest.get("lifelike") or {}
        out = []
        for entry in section.get("sequences", []):
            if entry.get("avatar") not in self.protocol.avatars:
                continue
            folder = self.folder / entry["path"]
            try:
                keypoints = read_sequence(folder).keypoints
                truth = json.loads((folder / GROUND_TRUTH_FILE).read_text(encoding="utf-8"))
                case = LifelikeCase(
                    entry["avatar"], entry["execution"], entry["variant"], keypoints,
                    np.asarray(truth["stamps"], dtype=np.float64), float(truth["fps"]),
                    np.asarray(truth["red"], dtype=bool), bool(truth["too_fast"]),
                    [tuple(r) for r in truth["reps"]], [float(t) for t in truth["tempos"]])
            except OpenPoseError as exc:
                raise ValueError(str(exc)) from None
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"{folder / GROUND_TRUTH_FILE}: unreadable lifelike ground truth ({exc})") from None
            if len(case.stamps) != len(keypoints) or case.truth_red.shape != (25,):
                raise ValueError(f"{folder}: {len(keypoints)} frames but {len(case.stamps)} stamps, or "
                                 f"'red' of shape {case.truth_red.shape}")
            out.append(case)
        self._lifelike = out
        return out
