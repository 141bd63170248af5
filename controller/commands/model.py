"""``coach model info MODEL.npz [--json]``: what a model file holds.

Its format version and network class; per exercise the trajectory's steps, the frame rate it was
recorded at, its duration, when it was learnt, and the users enrolled in it (their subnodes) with
when each was learnt (the model's history). A model written before frame rates were stored
(format version 1) says so: its frame rate is the default, ``fps_stored`` false; entries of its
history have no time. A corrupt model or one of a newer format is a one-line error, exit 2; the
file is only read.
"""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from gwr.store import read_model
from gwr.subnode import SubnodeGWR

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("model", help="inspect a model file (exercises, users, format)")
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    info = actions.add_parser("info", help="exercises (steps, fps, duration), users per exercise, history, format",
                              description="What MODEL.npz holds: exercises with their trajectory steps, frame "
                                          "rate and duration, the users enrolled in each, when each was learnt, "
                                          "and the file's format version.")
    info.add_argument("model", type=Path, metavar="MODEL.npz")
    info.add_argument("--json", action="store_true", help="print JSON instead of a table")
    info.set_defaults(func=run_info)


def _learnt_at(history: list[dict[str, Any]], exercise: str, user: str | None = None) -> str | None:
    """When ``exercise`` (or ``user``'s subnodes of it) was last learnt, per the model's history."""
    at = None
    for entry in history:
        if entry.get("exercise") != exercise:
            continue
        if user is None and entry.get("event") == "exercise":
            at = entry.get("at")
        elif user is not None and entry.get("user") == user and entry.get("triggered", True):
            at = entry.get("at")
    return at if isinstance(at, str) else None


def describe(model: Any, meta: dict[str, Any], path: Path) -> dict[str, Any]:
    """The ``--json`` document of a loaded model and its file's metadata."""
    out: dict[str, Any] = {"model": str(path), "format": meta.get("format"), "format_version": meta.get("version"),
                           "class": type(model).__name__, "nodes": model.n_nodes_, "exercises": []}
    if not isinstance(model, SubnodeGWR):
        return out
    for name, trajectory in model.trajectories_.items():
        fps = model.exercise_fps(name)
        users = sorted(model.subnodes_.get(name, {}))
        out["exercises"].append({
            "name": name, "steps": int(len(trajectory)), "fps": fps, "fps_stored": name in model.fps_,
            "duration_s": round(len(trajectory) / fps, 3), "learnt_at": _learnt_at(model.history_, name),
            "users": [{"user": u, "learnt_at": _learnt_at(model.history_, name, u)} for u in users]})
    out["users"] = model.users_
    return out


def run_info(args: argparse.Namespace) -> int:
    model, meta = read_model(args.model)  # StoreError (a ValueError): one line, exit 2
    info = describe(model, meta, args.model)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    print(f"{args.model}: {info['class']}, format version {info['format_version']}, {info['nodes']} nodes, "
          f"{len(info['exercises'])} exercise(s)")
    for ex in info["exercises"]:
        fps = f"{ex['fps']:g} fps" + ("" if ex["fps_stored"] else " (assumed, not stored)")
        users = ", ".join(f"{u['user']} ({u['learnt_at'] or 'time unknown'})" for u in ex["users"]) or "none"
        print(f"  {ex['name']}: {ex['steps']} steps, {fps}, {ex['duration_s']:.2f} s; "
              f"learnt {ex['learnt_at'] or 'at an unknown time'}; users: {users}")
    return 0
