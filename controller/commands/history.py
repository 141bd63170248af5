"""``coach history [USER] --data-dir DIR``: the users' session histories, a user's progress, forgetting a user.

- without USER: every user (a history or a profile) with their number of sessions;
- with USER: their sessions; ``--out FILE.html`` also writes the progress page (plots; ``0600``);
- ``USER --forget``: deletes everything stored about the user under DIR (:func:`gwr.privacy.forget`,
  and the session reports that name them), says what it removed, then checks that no file under
  DIR still names or holds them (exit status 1 if one does, naming it).
"""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from controller.errors import UsageError
from controller.progress import progress_page
from controller.report import reports_of
from gwr.history import History, UserHistory
from gwr.privacy import forget, mentions
from gwr.profiles import PROFILES_DIR, profile_path
from gwr.store import PRIVATE_FILE, atomic_write_bytes
from gwr.subnode import check_user_id

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("history", help="users' session histories, a user's progress page, forgetting a user",
                       description="Without USER: every user under DIR with their number of sessions. With USER: "
                                   "their sessions (--out: an HTML page with plots of their progress). "
                                   "USER --forget: delete everything stored about USER under DIR.")
    p.add_argument("user", nargs="?", metavar="USER", help="a user id")
    p.add_argument("--data-dir", required=True, type=Path, metavar="DIR",
                   help="the data directory of coach run/simulate/demo/serve")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--out", type=Path, metavar="FILE.html", help="write USER's progress page (plots) here")
    p.add_argument("--forget", action="store_true",
                   help="delete USER's profile, history, subnodes in models and session reports under DIR")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.data_dir.is_dir():
        raise UsageError(f"--data-dir {args.data_dir}: no such directory")
    if args.user is not None:
        try:
            check_user_id(args.user)
        except ValueError as exc:
            raise UsageError(f"USER: {exc}") from None
    elif args.out is not None or args.forget:
        raise UsageError(f"{'--out' if args.out is not None else '--forget'} needs a USER")
    if args.forget and args.out is not None:
        raise UsageError("--forget and --out: give one or the other")
    if args.forget:
        return _forget(args)
    if args.user is None:
        return _users(args)
    return _sessions(args)


def _known(data_dir: Path) -> list[str]:
    """Users with a history or a profile under ``data_dir``."""
    users = set(History(data_dir).users())
    profiles = data_dir / PROFILES_DIR
    if profiles.is_dir():
        for path in profiles.glob("*.npz"):
            try:
                users.add(check_user_id(path.stem))
            except ValueError:
                continue
    return sorted(users)


def _users(args: argparse.Namespace) -> int:
    history = History(args.data_dir)
    rows: list[dict[str, Any]] = []
    for user in _known(args.data_dir):
        mine = history.sessions(user)
        dates = [s.date for s in mine.sessions]
        rows.append({"user": user, "sessions": len(mine.sessions), "first": min(dates, default=None),
                     "last": max(dates, default=None),
                     "exercises": sorted({s.exercise for s in mine.sessions}),
                     "profile": profile_path(args.data_dir, user).is_file(), "set_aside": mine.set_aside})
    if args.json:
        print(json.dumps({"data_dir": str(args.data_dir), "users": rows}, indent=1))
        return 0
    if not rows:
        print(f"no users under {args.data_dir}")
        return 0
    print(f"{'user':<20} {'sessions':>8}  {'last session (UTC)':<20}  {'profile':<7}  exercises")
    for r in rows:
        print(f"{r['user']:<20} {r['sessions']:>8}  {r['last'] or '-':<20}  {'yes' if r['profile'] else 'no':<7}  "
              f"{', '.join(r['exercises']) or '-'}")
    return 0


def _sessions(args: argparse.Namespace) -> int:
    mine: UserHistory = History(args.data_dir).sessions(args.user)
    has_profile = profile_path(args.data_dir, args.user).is_file()
    if not mine.sessions and not has_profile and not mine.set_aside and not mine.newer:
        known = _known(args.data_dir)
        raise UsageError(f"{args.data_dir}: nothing stored about {args.user!r} "
                         f"(users: {', '.join(known) or 'none'})")
    if args.out is not None:
        if args.out.suffix.lower() not in (".html", ".htm"):
            raise UsageError(f"--out {args.out}: the page's name must end in .html")
        atomic_write_bytes(args.out, progress_page(mine).encode("utf-8"), mode=PRIVATE_FILE)  # health data
        logger.info("progress page of %s written to %s", args.user, args.out)
    if args.json:
        print(json.dumps({"user": args.user, "profile": has_profile, "set_aside": mine.set_aside,
                          "newer": mine.newer, "sessions": [s.to_dict() for s in mine.sessions]}, indent=1))
        return 0
    print(f"{args.user}: {len(mine.sessions)} session(s); profile {'stored' if has_profile else 'none'}")
    for s in mine.sessions:
        tempo = f"{sum(s.tempo) / len(s.tempo):.2f}" if s.tempo else "-"
        print(f"  {s.date}  {s.exercise:<12} {s.reps:>3} reps, {s.flagged_reps} flagged, "
              f"main issue {s.dominant_issue or 'none'}, mean tempo {tempo}")
    if mine.set_aside or mine.newer:
        print(f"  ({mine.set_aside} unreadable record(s) set aside, {mine.newer} of a newer format skipped)")
    if args.out is not None:
        print(f"progress page: {args.out}")
    return 0


def _forget(args: argparse.Namespace) -> int:
    data_dir, user = args.data_dir, args.user
    done = forget(data_dir, user)
    for path in reports_of(data_dir, user):
        path.unlink()
        done.removed.append(path)
    left = mentions(data_dir, user)
    if args.json:
        print(json.dumps({"user": user, "removed": [str(p) for p in done.removed],
                          "models": [str(p) for p in done.models], "unreadable": [str(p) for p in done.unreadable],
                          "still_mentioned": [str(p) for p in left]}, indent=1))
    else:
        if not done.anything:
            print(f"nothing stored about {user} under {data_dir}")
        for path in done.removed:
            print(f"removed {path}")
        for path in done.models:
            print(f"removed {user}'s subnodes and history entries from the model {path}")
        for path in done.unreadable:
            print(f"could not check {path} (not a readable model or profile)")
        for path in left:
            print(f"still names or holds {user}: {path}")
    return 1 if left else 0
