"""Each user's session history on disk: one JSON file per session, append-only.

``data_dir/history/<user>/<UTC stamp>-<random>.json``, one :class:`SessionEntry` each. A record is
written once, atomically (:func:`gwr.store.atomic_write_bytes`), under a name no other record has,
and never rewritten: appending a session cannot damage the earlier ones, and two sessions of the
same user ending at once both land. Files are ``0600`` in ``0700`` folders (health data: the
folder names are user ids too).

Reading: a record that cannot be used is moved aside (:func:`gwr.store.quarantine`:
``<name>.corrupt-<UTC time>``, its bytes kept), counted and logged, and the other records are
read; a record of a newer format is left where it is (a newer program can read it) and counted.
"""
from __future__ import annotations

import json
import logging
import math
import os
import secrets
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gwr.clock import file_stamp
from gwr.store import PRIVATE_FILE, atomic_write_bytes, private_dir, quarantine
from gwr.subnode import check_user_id

logger = logging.getLogger(__name__)

HISTORY_FORMAT = "pepper-coach/session-record"
HISTORY_VERSION = 1
HISTORY_DIR = "history"
RECORD_SUFFIX = ".json"


class RecordError(ValueError):
    """A history record that cannot be used; the message names the field and what is wrong."""


def _number(value: Any, name: str, *, optional: bool = False) -> float | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RecordError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def _count(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise RecordError(f"{name}: expected a count (integer >= 0), got {value!r}")
    return value


def _text(value: Any, name: str, *, optional: bool = False) -> str | None:
    if value is None and optional:
        return None
    if not isinstance(value, str) or not value:
        raise RecordError(f"{name}: expected a non-empty string, got {value!r}")
    return value


def _group_errors(value: Any, name: str) -> dict[str, float | None]:
    if not isinstance(value, Mapping):
        raise RecordError(f"{name}: expected a mapping of body-part group to px")
    return {str(g): _number(v, f"{name}.{g}", optional=True) for g, v in value.items()}


@dataclass
class SessionEntry:
    """One coaching session of one user, as kept in their history.

    ``flagged_reps``: reps in which the session found an issue (what Pepper corrected);
    ``dominant_issue``: the session's main issue (a body-part group or ``"tempo"``), None without
    one; ``group_error_px``: per body-part group, the mean joint error over the session's reps
    (None: never seen); ``tempo``: per rep, the expert's duration over this rep's (1: on tempo);
    ``per_rep``: each rep's ``rep``, ``flagged``, ``dominant_issue``, ``group_error_px``,
    ``duration_s``.
    """

    user: str
    date: str  # ISO 8601 UTC, when the session ended
    exercise: str
    reps: int
    flagged_reps: int
    dominant_issue: str | None
    group_error_px: dict[str, float | None]
    tempo: list[float]
    per_rep: list[dict[str, Any]] = field(default_factory=list)
    source: str = "run"  # run | simulate | demo
    extra: dict[str, Any] = field(default_factory=dict)  # further fields (a newer writer's) kept as read

    def to_dict(self) -> dict[str, Any]:
        return {**self.extra, "format": HISTORY_FORMAT, "version": HISTORY_VERSION, "user": self.user,
                "date": self.date, "exercise": self.exercise, "source": self.source, "reps": self.reps,
                "flagged_reps": self.flagged_reps, "dominant_issue": self.dominant_issue,
                "group_error_px": dict(self.group_error_px), "tempo": list(self.tempo),
                "per_rep": [dict(r) for r in self.per_rep]}

    @classmethod
    def from_dict(cls, data: Any) -> SessionEntry:
        """Validate a record; :class:`RecordError` names the first field that is wrong."""
        if not isinstance(data, dict):
            raise RecordError(f"record: expected an object, got {type(data).__name__}")
        if data.get("format") != HISTORY_FORMAT:
            raise RecordError(f"format: expected {HISTORY_FORMAT!r}, got {data.get('format')!r}")
        try:
            user = check_user_id(data.get("user"))
        except ValueError as exc:
            raise RecordError(f"user: {exc}") from None
        reps, flagged = _count(data.get("reps"), "reps"), _count(data.get("flagged_reps"), "flagged_reps")
        if flagged > reps:
            raise RecordError(f"flagged_reps: {flagged} is more than reps ({reps})")
        tempo = data.get("tempo")
        if not isinstance(tempo, list) or len(tempo) != reps:
            raise RecordError(f"tempo: expected a list of {reps} numbers (one per rep)")
        per_rep = data.get("per_rep", [])
        if not isinstance(per_rep, list) or not all(isinstance(r, dict) for r in per_rep):
            raise RecordError("per_rep: expected a list of objects")
        known = {"format", "version", "user", "date", "exercise", "source", "reps", "flagged_reps",
                 "dominant_issue", "group_error_px", "tempo", "per_rep"}
        return cls(user=user, date=_text(data.get("date"), "date"), exercise=_text(data.get("exercise"), "exercise"),
                   reps=reps, flagged_reps=flagged,
                   dominant_issue=_text(data.get("dominant_issue"), "dominant_issue", optional=True),
                   group_error_px=_group_errors(data.get("group_error_px"), "group_error_px"),
                   tempo=[_number(t, f"tempo[{i}]") for i, t in enumerate(tempo)], per_rep=list(per_rep),
                   source=_text(data.get("source", "run"), "source"),
                   extra={k: v for k, v in data.items() if k not in known})


@dataclass
class UserHistory:
    """What :meth:`History.sessions` read: the sessions in time order and what was set aside."""

    user: str
    sessions: list[SessionEntry]
    set_aside: int = 0  # records moved aside as corrupt (now or earlier)
    newer: int = 0  # records of a newer format, left in place


class History:
    """The session histories of every user under ``data_dir``."""

    def __init__(self, data_dir: str | os.PathLike[str]) -> None:
        self.data_dir = Path(data_dir)
        self.root = self.data_dir / HISTORY_DIR

    def folder(self, user: str) -> Path:
        return self.root / check_user_id(user)

    def append(self, entry: SessionEntry) -> Path:
        """Write ``entry`` as a new record of its user; returns its path."""
        data = SessionEntry.from_dict(entry.to_dict())  # what cannot be read back is never written
        private_dir(self.root)
        folder = private_dir(self.folder(data.user))
        while True:
            path = folder / f"{file_stamp()}-{secrets.token_hex(4)}{RECORD_SUFFIX}"
            if not path.exists():
                break
        text = json.dumps(data.to_dict(), indent=1, sort_keys=True, allow_nan=False) + "\n"
        atomic_write_bytes(path, text.encode("utf-8"), mode=PRIVATE_FILE)
        logger.info("session of %s recorded in %s", data.user, path)
        return path

    def users(self) -> list[str]:
        """Users with a history folder (folders that are not user ids are ignored)."""
        if not self.root.is_dir():
            return []
        out = []
        for child in sorted(self.root.iterdir()):
            try:
                if child.is_dir():
                    out.append(check_user_id(child.name))
            except ValueError:
                logger.warning("%s: not a user's history folder, ignored", child)
        return out

    def sessions(self, user: str) -> UserHistory:
        """The user's sessions, oldest first; unusable records moved aside and counted."""
        folder = self.folder(user)
        result = UserHistory(user, [])
        if not folder.is_dir():
            return result
        for path in sorted(folder.iterdir()):
            if ".corrupt-" in path.name:
                result.set_aside += 1
                continue
            if path.name.startswith(".") or path.suffix != RECORD_SUFFIX or not path.is_file():
                continue  # a temp file of a write under way, or not a record
            try:
                entry = _read(path, user)
            except _Newer as exc:
                result.newer += 1
                logger.warning("%s skipped: %s", path, exc)
                continue
            except (RecordError, OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                quarantine(path, exc)
                result.set_aside += 1
                continue
            result.sessions.append(entry)
        return result

    def forget(self, user: str) -> list[Path]:
        """Delete the user's whole history (records, and those set aside); returns what was removed."""
        folder = self.folder(user)
        if not folder.exists():
            return []
        removed = sorted(folder.rglob("*")) + [folder]
        shutil.rmtree(folder)
        logger.info("history of %s deleted (%d files)", user, len(removed) - 1)
        return removed


class _Newer(ValueError):
    pass


def _read(path: Path, user: str) -> SessionEntry:
    data = json.loads(path.read_bytes().decode("utf-8"))
    if isinstance(data, dict) and data.get("format") == HISTORY_FORMAT:
        version = data.get("version")
        if isinstance(version, int) and not isinstance(version, bool) and version > HISTORY_VERSION:
            raise _Newer(f"format version {version} is newer than this program's ({HISTORY_VERSION})")
        if not isinstance(version, int) or isinstance(version, bool):
            raise RecordError(f"version: expected an integer, got {version!r}")
    entry = SessionEntry.from_dict(data)
    if entry.user != user:
        raise RecordError(f"user: holds a session of {entry.user!r}, in the history of {user!r}")
    return entry


__all__ = ["HISTORY_FORMAT", "HISTORY_VERSION", "History", "RecordError", "SessionEntry", "UserHistory"]
