"""The users' profiles of one model on disk: their subnodes and session history.

``data_dir/profiles/<user>.npz`` (:func:`gwr.store.save_profile`, ``0600`` in a ``0700`` folder),
the user id validated before it names a file. Loaded the first time a user is seen; a profile that cannot be used is moved aside
and the user starts as new; history entries are kept in memory and saved with the next save.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from gwr.store import (
    StoreError,
    install_profile,
    load_profile,
    profile_subnodes,
    quarantine,
    save_profile,
)
from gwr.subnode import SubnodeGWR, check_user_id

logger = logging.getLogger(__name__)

PROFILES_DIR = "profiles"


def profile_path(data_dir: str | os.PathLike[str], user: str) -> Path:
    """Where ``user``'s profile lives under ``data_dir``."""
    return Path(data_dir) / PROFILES_DIR / f"{check_user_id(user)}.npz"


def enrolled_in(data_dir: str | os.PathLike[str] | None, user: str, exercise: str) -> bool:
    """Whether ``user``'s stored profile holds subnodes of ``exercise`` (users enrol per exercise).

    A profile that cannot be read counts as none: the service moves it aside when the user comes.
    """
    if data_dir is None:
        return False
    path = profile_path(data_dir, user)
    if not path.exists():
        return False
    try:
        _, sets, _ = load_profile(path)
    except StoreError as exc:
        logger.warning("%s", exc)
        return False
    return any(s.exercise == exercise for s in sets)


class Profiles:
    """Profiles of the users of ``model`` under ``data_dir`` (None: kept in memory only)."""

    def __init__(self, model: SubnodeGWR, data_dir: Path | None) -> None:
        self.model, self.data_dir = model, data_dir
        self._histories: dict[str, list[dict[str, Any]]] = {}
        self._dirty: set[str] = set()
        self._read: dict[str, tuple[int, int]] = {}  # user -> (mtime_ns, size) of the file as last read or written

    def path(self, user: str) -> Path | None:
        return None if self.data_dir is None else profile_path(self.data_dir, user)

    def record(self, user: str, entry: dict[str, Any]) -> None:
        """Add a history entry (saved with the next save or flush)."""
        self._histories.setdefault(user, []).append(entry)
        self._dirty.add(user)

    def save(self, user: str) -> bool:
        """Write the user's profile atomically; False when there is no folder or it failed."""
        path = self.path(user)
        if path is None:
            self._dirty.discard(user)
            return False
        try:
            save_profile(path, user, profile_subnodes(self.model, user), self._histories.get(user, []))
        except (OSError, ValueError) as exc:  # a full disk, or a bad file that could not be moved aside
            logger.error("profile of %s not saved to %s: %s", user, path, exc)
            self._dirty.add(user)
            return False
        self._dirty.discard(user)
        self._read[user] = _stamp(path)
        logger.info("profile of %s saved to %s", user, path)
        return True

    def ensure(self, user: str) -> None:
        """Load a known user's profile from disk the first time they are seen, and again when its
        file changed since this process last read or wrote it (another replica sharing the data
        directory enrolled them); history entries not yet saved here are kept.

        A profile that cannot be used (corrupt, of a newer format, another user's, or not fitting
        this model) is moved aside (:func:`gwr.store.quarantine`) and the user starts as new:
        their next save writes a fresh profile beside the kept bad one.
        """
        path = self.path(user)
        if path is None or not path.exists():
            return
        if user in self._histories and self._read.get(user) == _stamp(path):
            return  # as last read or written here; another replica sharing the folder may rewrite it
        unsaved = self._histories.get(user, []) if user in self._dirty else []
        try:
            name, sets, history = load_profile(path)
            if name != user:
                raise StoreError(f"{path}: holds the profile of {name!r}, not of {user!r}")
            install_profile(self.model, sets)
        except StoreError as exc:
            try:
                quarantine(path, exc)
            except OSError as move:  # cannot move it: refuse rather than overwrite it later
                raise ValueError(f"{exc}; and it cannot be moved aside: {move}") from None
            self._histories[user] = []
            return
        self._histories[name] = history + [e for e in unsaved if e not in history]
        self._read[user] = _stamp(path)
        logger.info("profile of %s loaded from %s (%d subnode set(s))", user, path, len(sets))

    def flush(self) -> None:
        """Save every profile with unsaved changes."""
        for user in sorted(self._dirty):
            self.save(user)


def _stamp(path: Path) -> tuple[int, int]:
    try:
        st = path.stat()
    except OSError:
        return (0, 0)
    return (st.st_mtime_ns, st.st_size)
