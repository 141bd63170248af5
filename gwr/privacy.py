"""Everything stored about one user under a data directory: find it, and forget it.

A user's subnodes (their body's proportions) and session history are health data. What this
program stores about a user under ``data_dir``:

- their profile, ``profiles/<user>.npz`` (and earlier ones moved aside, ``<user>.npz.corrupt-*``);
- their history, ``history/<user>/`` (:mod:`gwr.history`);
- in any model file under ``data_dir``, their subnodes and the entries of the model's history
  that name them (the model is saved again without them, atomically).

:func:`forget` removes all of it; :func:`mentions` lists the files that still name or hold the
user afterwards (in their path, or their bytes as a whole word), which should be none.
"""
from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from gwr.history import HISTORY_DIR, History
from gwr.profiles import PROFILES_DIR
from gwr.store import StoreError, load_profile, read_model, save_model
from gwr.subnode import SubnodeGWR, check_user_id

logger = logging.getLogger(__name__)

_CHUNK = 1 << 20


@dataclass
class Forgotten:
    """What :func:`forget` did."""

    user: str
    removed: list[Path] = field(default_factory=list)  # files and folders deleted
    models: list[Path] = field(default_factory=list)  # model files saved again without the user
    unreadable: list[Path] = field(default_factory=list)  # .npz files that could not be checked

    @property
    def anything(self) -> bool:
        return bool(self.removed or self.models)


def forget(data_dir: str | os.PathLike[str], user: str) -> Forgotten:
    """Delete everything stored about ``user`` under ``data_dir`` (see the module docstring)."""
    check_user_id(user)
    data_dir = Path(data_dir)
    done = Forgotten(user)
    profiles = data_dir / PROFILES_DIR
    if profiles.is_dir():
        for path in sorted(profiles.iterdir()):
            if path.name == f"{user}.npz" or path.name.startswith(f"{user}.npz."):
                path.unlink()
                done.removed.append(path)
    done.removed += History(data_dir).forget(user)
    for path in sorted(data_dir.rglob("*.npz")):
        if path.is_relative_to(profiles) or path.is_relative_to(data_dir / HISTORY_DIR) or not path.is_file():
            continue
        _forget_in(path, user, done)
    for path in done.removed + done.models:
        logger.info("forgetting %s: %s", user, path)
    return done


def _forget_in(path: Path, user: str, done: Forgotten) -> None:
    """One .npz file: a model holding the user is saved again without them; a profile of theirs
    kept elsewhere is deleted."""
    try:
        model, _ = read_model(path)
    except StoreError as not_a_model:
        try:
            owner = load_profile(path)[0]
        except StoreError:
            logger.warning("%s: cannot be checked for %s (%s)", path, user, not_a_model)
            done.unreadable.append(path)
            return
        if owner == user:
            path.unlink()
            done.removed.append(path)
        return
    if isinstance(model, SubnodeGWR) and model.forget_user(user):
        save_model(model, path)
        done.models.append(path)


def mentions(data_dir: str | os.PathLike[str], user: str) -> list[Path]:
    """Files under ``data_dir`` whose path or bytes name ``user`` as a whole word: not preceded by
    a letter, digit or ``_ . -``, not followed by a letter, digit or ``_ -`` (``alex.npz`` names
    ``alex``, ``alexander`` does not)."""
    check_user_id(user)
    data_dir = Path(data_dir)
    word = re.compile(rb"(?<![A-Za-z0-9_.-])" + re.escape(user.encode()) + rb"(?![A-Za-z0-9_-])")
    found = []
    for path in sorted(data_dir.rglob("*")):
        relative = path.relative_to(data_dir).as_posix().encode()
        if word.search(relative) or (path.is_file() and _holds(path, word, len(user))):
            found.append(path)
    return found


def _holds(path: Path, word: re.Pattern[bytes], n: int) -> bool:
    with open(path, "rb") as fh:
        tail = b""
        while chunk := fh.read(_CHUNK):
            if word.search(tail + chunk):
                return True
            tail = chunk[-(n + 2):]
    return False


__all__ = ["Forgotten", "forget", "mentions"]
