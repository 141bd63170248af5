"""Persistence of trained networks and user profiles: ``.npz`` arrays + JSON metadata, no pickle.

One file holds both: the arrays, and a ``__meta__`` member with the JSON metadata (format name,
format version, class, parameters, exercise and user names). Model format versions: 1, the first;
2 adds ``fps`` (per exercise, the frame rate it was recorded at) and times (``at``) on the
entries of the history; a version-1 model still loads (its exercises without a stored frame
rate). Files are written atomically (temp file in the same folder, fsync, rename, fsync of the
folder), so a crash leaves the old or the new file, never a torn one; a temp file left by a
killed writer is never read (it does not end in ``.npz``) and is removed by a later save of the
same file. Loading never unpickles (``allow_pickle=False``). Profiles are personal data: written
``0600`` in a ``0700`` folder. A file that cannot be used is never overwritten: :func:`quarantine`
moves it aside (``<name>.corrupt-<UTC time>`` or ``<name>.newer-<UTC time>``) with a warning, and
:func:`save_profile` does so itself before replacing a profile it could not have read.
"""
from __future__ import annotations

import io
import json
import logging
import os
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from gwr.clock import file_stamp
from gwr.episodic import EpisodicGWR
from gwr.gamma import GammaGWR
from gwr.network import GrowingNetwork
from gwr.params import GWRParams
from gwr.subnode import SubnodeGWR, SubnodeSet, check_fps, check_user_id

MODEL_FORMAT = "pepper-coach/gwr-model"
PROFILE_FORMAT = "pepper-coach/user-profile"
MODEL_VERSION = 2
PROFILE_VERSION = 1
PRIVATE_FILE, PRIVATE_DIR = 0o600, 0o700
CLASSES: dict[str, type[GrowingNetwork]] = {c.__name__: c for c in (SubnodeGWR, GammaGWR, EpisodicGWR)}
_STATE = ("_nodes", "habituation_", "alive_", "edges_", "pinned_", "frozen_")
STALE_TMP_S = 60.0
"""A temp file of the same target older than this was left by a killed writer: the next save removes it."""

logger = logging.getLogger(__name__)


class StoreError(ValueError):
    """A model or profile file that cannot be used; the message names the file and the problem."""


class NewerFormatError(StoreError):
    """The file was written by a newer version of this program."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, mode: int | None = None) -> Path:
    """Write ``data`` to ``path`` so that readers see the old or the new content, never a mix.

    ``mode``: the file's permissions (default: the usual ``0666`` less the umask)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temps(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask() if mode is None else mode)  # mkstemp makes 0600
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path


def private_dir(folder: str | os.PathLike[str]) -> Path:
    """``folder`` created if missing and made ``0700`` (it holds personal data; its file names
    are user ids)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if folder.stat().st_mode & 0o777 != PRIVATE_DIR:
        os.chmod(folder, PRIVATE_DIR)
    return folder


def _remove_stale_temps(path: Path) -> None:
    """Temp files of ``path`` left by a writer killed between mkstemp and rename (old enough that
    no live writer can still own them)."""
    cutoff = time.time() - STALE_TMP_S
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            if tmp.stat().st_mtime < cutoff:
                tmp.unlink()
                logger.info("removed %s, left by an interrupted write", tmp)
        except OSError:  # another writer removed it first, or it is not ours to remove
            continue


def quarantine(path: str | os.PathLike[str], reason: str | Exception) -> Path:
    """Move a file that cannot be used out of the way, next to itself, and say so.

    The new name is ``<name>.newer-<UTC time>`` when ``reason`` is a :class:`NewerFormatError`
    (a newer program can still read it), else ``<name>.corrupt-<UTC time>``. Nothing is deleted;
    returns the new path.
    """
    path = Path(path)
    kind = "newer" if isinstance(reason, NewerFormatError) else "corrupt"
    stamp = file_stamp()
    target = path.with_name(f"{path.name}.{kind}-{stamp}")
    n = 1
    while target.exists():  # never replace an earlier quarantined file
        n += 1
        target = path.with_name(f"{path.name}.{kind}-{stamp}-{n}")
    os.rename(path, target)
    _fsync_dir(path.parent)
    logger.warning("%s moved aside to %s: %s", path, target.name, reason)
    return target


def _fsync_dir(folder: Path) -> None:
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def _pack(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    blob = np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), dtype=np.uint8)
    np.savez(buf, __meta__=blob, **arrays)
    return buf.getvalue()


def _unpack(path: Path, fmt: str, newest: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    try:
        loaded = np.load(path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):  # a bare .npy array
            raise StoreError(f"{path}: a single array, not a pepper-coach .npz file")
        with loaded as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise StoreError(f"{path}: no such file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        why = "neither a zip of arrays nor an array; pickled data is never loaded" if "pickle" in str(exc) else exc
        raise StoreError(f"{path}: not a readable .npz file ({why})") from None
    if "__meta__" not in arrays:
        raise StoreError(f"{path}: no metadata (not written by pepper-coach)")
    try:
        meta = json.loads(arrays.pop("__meta__").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StoreError(f"{path}: corrupt metadata ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise StoreError(f"{path}: not a {fmt} file (format {meta.get('format') if isinstance(meta, dict) else None!r})")
    version = meta.get("version")
    if not isinstance(version, int):
        raise StoreError(f"{path}: format version missing")
    if version > newest:
        raise NewerFormatError(f"{path}: format version {version} is newer than this program's ({newest})")
    return meta, arrays


def _need(path: Path, arrays: dict[str, np.ndarray], name: str) -> np.ndarray:
    if name not in arrays:
        raise StoreError(f"{path}: array {name!r} missing")
    return arrays[name]


# --------------------------------------------------------------------------- models
def save_model(model: GrowingNetwork, path: str | os.PathLike[str]) -> Path:
    """Save a fitted network (with its exercises and users' subnodes) to ``path``."""
    model._check_fitted()
    arrays = {name: getattr(model, name) for name in _STATE}
    meta: dict[str, Any] = {
        "format": MODEL_FORMAT, "version": MODEL_VERSION, "class": type(model).__name__,
        "params": model.params_.to_dict(), "random_state": model.random_state,
        "n_insertions": model.n_insertions_, "high": model._high,
    }
    if isinstance(model, EpisodicGWR):
        arrays["links_"] = model.links_
    if isinstance(model, SubnodeGWR):
        meta["options"] = {"selection": model.selection, "selection_window": model.selection_window,
                           "learning_trigger": model.learning_trigger}
        meta["exercises"] = list(model.trajectories_)
        meta["fps"] = dict(model.fps_)  # only the frame rates known: a format-1 model's stay unknown
        meta["history"] = model.history_
        for i, traj in enumerate(model.trajectories_.values()):
            arrays[f"trajectory_{i}"] = traj
        meta["subnodes"] = []
        for exercise, per_user in model.subnodes_.items():
            for user, subs in per_user.items():
                i = len(meta["subnodes"])
                meta["subnodes"].append({"user": user, "exercise": exercise})
                arrays[f"subnodes_{i}_w"] = subs.weights
                arrays[f"subnodes_{i}_c"] = subs.contexts
    return atomic_write_bytes(path, _pack(meta, arrays))


def _consistent(path: Path, build: Any, *args: Any) -> Any:
    """``build(*args)``; a file whose metadata has the right format and version but the wrong
    shapes or types inside is a StoreError naming the file, never a KeyError or TypeError."""
    try:
        return build(*args)
    except StoreError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        raise StoreError(f"{path}: inconsistent content ({type(exc).__name__}: {exc})") from None


def load_model(path: str | os.PathLike[str]) -> GrowingNetwork:
    """Load a network saved by :func:`save_model`."""
    return read_model(path)[0]


def read_model(path: str | os.PathLike[str]) -> tuple[GrowingNetwork, dict[str, Any]]:
    """A network saved by :func:`save_model` and the file's metadata (``format``, ``version``, ...)."""
    path = Path(path)
    meta, arrays = _unpack(path, MODEL_FORMAT, MODEL_VERSION)
    return _consistent(path, _build_model, path, meta, arrays), meta


def _build_model(path: Path, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> GrowingNetwork:
    cls = CLASSES.get(meta.get("class", ""))
    if cls is None:
        raise StoreError(f"{path}: unknown network class {meta.get('class')!r}")
    try:
        params = GWRParams.from_dict(meta["params"]).validate()
    except (KeyError, TypeError, ValueError) as exc:
        raise StoreError(f"{path}: bad parameters ({exc})") from None
    model = cls(params, random_state=meta.get("random_state"), **meta.get("options", {}))
    model.params_ = params
    for name in _STATE:
        setattr(model, name, _need(path, arrays, name).copy())
    cap = params.max_nodes
    if model._nodes.shape[0] != cap or model.edges_.shape != (cap, cap):
        raise StoreError(f"{path}: array shapes do not match max_nodes={cap}")
    model._high = int(meta.get("high", cap))
    model._derive()
    model.n_insertions_ = int(meta.get("n_insertions", 0))
    if isinstance(model, EpisodicGWR):
        model.links_ = _need(path, arrays, "links_").copy()
    if isinstance(model, SubnodeGWR):
        names = meta.get("exercises", [])
        if (not isinstance(names, list) or not all(isinstance(n, str) and n for n in names)
                or len(set(names)) != len(names)):
            raise StoreError(f"{path}: 'exercises' is not a list of distinct names")
        model.trajectories_ = {n: _need(path, arrays, f"trajectory_{i}").astype(np.int64)
                               for i, n in enumerate(names)}
        for n, traj in model.trajectories_.items():
            if traj.size and (traj.min() < 0 or traj.max() >= cap or not model.alive_[traj].all()):
                raise StoreError(f"{path}: trajectory {n!r} points at nodes that do not exist")
        model.fps_ = _fps(path, meta.get("fps", {}), names)
        model.subnodes_ = {n: {} for n in names}
        for i, entry in enumerate(meta.get("subnodes", [])):
            user, exercise = entry["user"], entry["exercise"]
            model.subnodes_.setdefault(exercise, {})[user] = SubnodeSet(
                user, exercise, _need(path, arrays, f"subnodes_{i}_w").copy(),
                _need(path, arrays, f"subnodes_{i}_c").copy())
        history = meta.get("history", [])
        if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
            raise StoreError(f"{path}: 'history' is not a list of records")
        model.history_ = list(history)
    return model


def _fps(path: Path, fps: Any, exercises: list[str]) -> dict[str, float]:
    """The stored frame rates, each of a stored exercise (a version-1 file may have none)."""
    if not isinstance(fps, dict):
        raise StoreError(f"{path}: 'fps' is not a mapping of exercise to frame rate")
    out = {}
    for name, value in fps.items():
        if name not in exercises:
            raise StoreError(f"{path}: 'fps' names {name!r}, which is not one of its exercises")
        try:
            out[name] = check_fps(value)
        except ValueError as exc:
            raise StoreError(f"{path}: frame rate of {name!r}: {exc}") from None
    return out


# ------------------------------------------------------------------------- profiles
def save_profile(path: str | os.PathLike[str], user: str, subnodes: list[SubnodeSet],
                 history: list[dict[str, Any]] | None = None) -> Path:
    """One user's subnodes (all exercises) and session history, in a file of its own."""
    check_user_id(user)
    meta: dict[str, Any] = {"format": PROFILE_FORMAT, "version": PROFILE_VERSION, "user": user,
                            "exercises": [s.exercise for s in subnodes], "history": history or []}
    arrays: dict[str, np.ndarray] = {}
    for i, s in enumerate(subnodes):
        arrays[f"w_{i}"] = s.weights
        arrays[f"c_{i}"] = s.contexts
    data = _pack(meta, arrays)
    path = Path(path)
    private_dir(path.parent)
    if path.exists():  # never replace a file this program could not read without a trace
        try:
            load_profile(path)
        except StoreError as exc:
            quarantine(path, exc)
    return atomic_write_bytes(path, data, mode=PRIVATE_FILE)


def load_profile(path: str | os.PathLike[str]) -> tuple[str, list[SubnodeSet], list[dict[str, Any]]]:
    """``(user, subnode sets, history)`` from a profile file."""
    path = Path(path)
    meta, arrays = _unpack(path, PROFILE_FORMAT, PROFILE_VERSION)
    return _consistent(path, _build_profile, path, meta, arrays)


def _build_profile(path: Path, meta: dict[str, Any], arrays: dict[str, np.ndarray]
                   ) -> tuple[str, list[SubnodeSet], list[dict[str, Any]]]:
    user = meta.get("user")
    try:
        check_user_id(user)
    except ValueError as exc:
        raise StoreError(f"{path}: {exc}") from None
    exercises, history = meta.get("exercises", []), meta.get("history", [])
    if not isinstance(exercises, list) or not all(isinstance(e, str) for e in exercises):
        raise StoreError(f"{path}: 'exercises' is not a list of names")
    if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
        raise StoreError(f"{path}: 'history' is not a list of records")
    sets = []
    for i, ex in enumerate(exercises):
        w, c = _need(path, arrays, f"w_{i}"), _need(path, arrays, f"c_{i}")
        if (w.ndim != 2 or c.ndim != 3 or c.shape[0] != w.shape[0] or c.shape[2] != w.shape[1]
                or not np.issubdtype(w.dtype, np.floating) or not np.issubdtype(c.dtype, np.floating)):
            raise StoreError(f"{path}: subnodes of {ex!r} have shapes {w.shape} and {c.shape}, "
                             "expected (T, F) weights and (T, K, F) contexts of floats")
        if not (np.isfinite(w).all() and np.isfinite(c).all()):
            raise StoreError(f"{path}: subnodes of {ex!r} hold NaN or infinite values")
        sets.append(SubnodeSet(user, ex, w.copy(), c.copy()))
    return user, sets, list(history)


def profile_subnodes(model: SubnodeGWR, user: str) -> list[SubnodeSet]:
    """Every subnode set ``model`` holds for ``user``."""
    return [per[user] for per in model.subnodes_.values() if user in per]


def install_profile(model: SubnodeGWR, subnodes: list[SubnodeSet]) -> None:
    """Put a loaded profile's subnodes into ``model`` (replacing that user's earlier ones).

    All or nothing: every set is checked against the model before any is installed.
    """
    for s in subnodes:
        if s.exercise not in model.trajectories_:
            raise StoreError(f"profile of {s.user!r}: exercise {s.exercise!r} is not in this model "
                             f"(exercises: {', '.join(model.trajectories_)})")
        n_steps, (_, k, f) = len(model._trajectory(s.exercise)), model.contexts_.shape
        if s.weights.shape != (n_steps, f) or s.contexts.shape != (n_steps, k, f):
            raise StoreError(f"profile of {s.user!r}: {s.exercise!r} subnodes do not fit this model's trajectory")
    for s in subnodes:
        model.subnodes_[s.exercise][s.user] = s
