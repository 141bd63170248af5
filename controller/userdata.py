"""What ``coach run``, ``simulate`` and ``demo`` share about the user's data and the exercise.

- ``--exercise`` (default: the behaviour file's ``coaching.exercise``) must be a plain identifier
  and one of the model's exercises;
- ``--data-dir`` (default: the ``--out`` folder) holds the users' profiles and histories;
- at the end, the session is appended to the user's history (:mod:`gwr.history`) from what the
  session judged of each rep (:class:`controller.session.RepRecord`, built from the service's
  ``rep_done`` events).
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from behaviours.schema import Behaviour
from controller.errors import UsageError
from controller.records import RepRecord, SessionRecord, main_issue
from gwr.body25 import GROUPS
from gwr.clock import utc_now
from gwr.history import History, SessionEntry
from gwr.subnode import SubnodeGWR, check_exercise

logger = logging.getLogger(__name__)


def add_user_data_options(p: argparse.ArgumentParser) -> None:
    """``--exercise`` and ``--data-dir``, on every command that runs a session."""
    p.add_argument("--exercise", metavar="NAME",
                   help="the model's exercise to coach (default: the behaviour file's coaching.exercise)")
    p.add_argument("--data-dir", type=Path, metavar="DIR",
                   help="users' profiles and session histories (default: the --out folder)")


def data_dir_of(args: argparse.Namespace) -> Path:
    return args.data_dir if args.data_dir is not None else args.out


def session_exercise(name: str | None, behaviour: Behaviour, model: SubnodeGWR) -> str:
    """``--exercise`` or the behaviour's, checked against the model; one-line errors."""
    exercise = name if name is not None else behaviour.coaching.exercise
    option = "--exercise" if name is not None else f"{behaviour.path}: coaching.exercise"
    try:
        check_exercise(exercise)
    except ValueError as exc:
        raise UsageError(f"{option}: {exc}") from None
    if exercise not in model.trajectories_:
        raise UsageError(f"{option}: the model has no exercise {exercise!r} "
                         f"(its exercises: {', '.join(model.trajectories_)})")
    return exercise


def _mean(values: list[float | None]) -> float | None:
    seen = [v for v in values if v is not None]
    return round(sum(seen) / len(seen), 3) if seen else None


def history_entry(record: SessionRecord, source: str) -> SessionEntry:
    """The history record of a finished session: its reps as the session judged them."""
    reps: list[RepRecord] = record.reps
    dominant, _ = main_issue(reps)
    return SessionEntry(
        user=record.user, date=utc_now(), exercise=record.exercise, source=source, reps=len(reps),
        flagged_reps=sum(1 for r in reps if r.issues), dominant_issue=dominant,
        group_error_px={g: _mean([r.group_error_px.get(g) for r in reps]) for g in GROUPS},
        tempo=[round(r.tempo, 4) for r in reps],
        per_rep=[{"rep": r.index, "flagged": bool(r.issues), "issues": list(r.issues),
                  "dominant_issue": r.dominant, "mean_error_px": r.mean_error_px,
                  "group_error_px": dict(r.group_error_px), "duration_s": r.duration_s} for r in reps])


def save_history(data_dir: Path, record: SessionRecord, source: str) -> Path | None:
    """Append the session to its user's history; a failure is one of the session's problems."""
    try:
        return History(data_dir).append(history_entry(record, source))
    except (OSError, ValueError) as exc:
        logger.error("history of %s not saved under %s: %s", record.user, data_dir, exc)
        record.errors.append(f"history not saved: {exc}")
        return None
