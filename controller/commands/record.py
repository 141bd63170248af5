"""``coach record``: the expert's demonstration becomes an exercise of a model.

``--from VIDEO_OR_DIR`` reads a video file or an image folder through the pose estimator
(MediaPipe, the ``[camera]`` extra; each frame fitted into the coach's 480×320 frame), or an
OpenPose ``--write_json`` folder as it is. ``--robot URL`` records live on a Pepper
(:mod:`controller.recording`). Either way :func:`gwr.demonstration.analyse` finds the reps (from
the person's standing pose, or aligned to the exercise's trajectory when the model already has
it and ``--replace`` records it again), checks that they agree and picks the rep to learn, which
is learnt as exercise NAME: a new model when MODEL.npz does not exist, else a further exercise
(earlier exercises' nodes frozen and pinned, their users untouched). The model is written
atomically, and only when everything succeeded; any problem is one line and exit status 2 with
the file as it was.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from adapters.openpose import FILE_SUFFIX, read_sequence
from adapters.pose_estimator import make_estimator
from adapters.video import FRAME_SIZE, estimate_all, open_frames
from controller.cli import UsageError
from controller.models import coaching_model
from controller.recording import add_live_arguments, record_live
from gwr.demonstration import KEEPS, Demonstration, DemonstrationParams, analyse
from gwr.params import GWRParams
from gwr.store import load_model, save_model
from gwr.subnode import SubnodeGWR, check_exercise
from gwr.verdict import too_fast

logger = logging.getLogger(__name__)

DEFAULT_FPS = 30.0
DEFAULT_KEEP = "best"  # measured against "consensus" in bench/bench_record.py (docs/recording.md)
LIVE_REPS = 3


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record the expert's demonstration as an exercise of a model",
                       description="Find the reps of a demonstration (a video, an image folder or an OpenPose "
                                   "folder, or live on a Pepper), check that they agree, and learn the best as "
                                   "exercise NAME in MODEL.npz (created when missing; other exercises and users "
                                   "untouched).")
    p.add_argument("--exercise", required=True, metavar="NAME", help="the exercise's name (a plain identifier)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--from", dest="source", type=Path, metavar="VIDEO_OR_DIR",
                     help="a video file, an image folder or an OpenPose --write_json folder")
    src.add_argument("--robot", metavar="URL", help="record live on a Pepper: NAOqi URL, e.g. tcp://192.168.1.10:9559")
    p.add_argument("--model", required=True, type=Path, metavar="MODEL.npz", help="the model to learn it into")
    p.add_argument("--reps", type=int, metavar="N",
                   help=f"reps the demonstration holds (fewer found is an error); live: how many Pepper asks for "
                        f"(default {LIVE_REPS})")
    p.add_argument("--fps", type=float, help=f"frame rate of an image or OpenPose folder (default {DEFAULT_FPS:g}); "
                                             "a video's own rate otherwise")
    p.add_argument("--keep", choices=KEEPS, default=DEFAULT_KEEP,
                   help=f"learn the best rep or the consensus of all reps (default {DEFAULT_KEEP})")
    p.add_argument("--replace", action="store_true",
                   help="record an exercise the model already has again (its enrolled users must enrol again)")
    p.add_argument("--json", action="store_true", help="print the result as JSON instead of a table")
    add_live_arguments(p)
    p.set_defaults(func=run)


@dataclass
class Recorded:
    """What one ``coach record`` did, for the table and ``--json``."""

    exercise: str
    model: Path
    source: str
    demo: Demonstration
    keep: str
    created: bool
    params: DemonstrationParams
    gwr: GWRParams
    expected_reps: int | None = None
    dropped_users: list[str] = field(default_factory=list)
    exercises: list[str] = field(default_factory=list)  # the model's, after this one

    def warnings(self) -> list[str]:
        """Why the demonstration may be worth doing again, one line each."""
        demo, p, out = self.demo, self.params, []
        if demo.consistency_px is not None and demo.consistency_px > p.warn_px:
            joints = ", ".join(demo.worst_joints(p.warn_px))
            out.append(f"the reps disagree: {joints} differ by up to {demo.consistency_px:.1f} px between reps "
                       f"(more than {p.warn_px:g} px); consider recording the demonstration again")
        ref = demo.rep
        for r in demo.reps:
            if r is ref:
                continue
            tempo = _duration(demo, ref) / max(_duration(demo, r), 1e-6)
            if too_fast(tempo, self.gwr) or too_fast(1.0 / max(tempo, 1e-6), self.gwr):
                out.append(f"rep {r.index} took {_duration(demo, r):.1f} s, rep {ref.index} (learnt) "
                           f"{_duration(demo, ref):.1f} s: the tempo differs")
        for a, b in demo.shallow:
            out.append(f"frames {a}-{b}: a movement less than {p.min_depth_share:.0%} as deep as the deepest rep, "
                       "not counted as a rep")
        if self.expected_reps is not None and len(demo.reps) > self.expected_reps:
            out.append(f"{len(demo.reps)} reps found, {self.expected_reps} expected")
        if self.dropped_users:
            out.append(f"exercise recorded again: {', '.join(self.dropped_users)} must enrol in it again")
        return out

    def to_json(self) -> dict[str, Any]:
        demo, r = self.demo, self.demo.rep
        consistency = demo.consistency_px
        return {
            "exercise": self.exercise, "reps_found": len(demo.reps),
            "rep_used": {"index": r.index, "start_frame": r.start_frame, "end_frame": r.end_frame},
            "consistency_px": None if consistency is None else round(consistency, 2),
            "model": str(self.model),
            "source": self.source, "keep": self.keep, "created": self.created, "fps": demo.fps,
            "frames": int(len(demo.raw)), "reps_by": "tracker" if demo.by_tracker else "standing pose",
            "reps": [{"index": x.index, "start_frame": x.start_frame, "end_frame": x.end_frame,
                      "duration_s": round(_duration(demo, x), 3),
                      "spread_px": _round(float(np.nanmax(demo.spread_px[k]))) if len(demo.reps) > 1 else None}
                     for k, x in enumerate(demo.reps)],
            "consistency_warn_px": self.params.warn_px, "consistency_max_px": self.params.max_px,
            "warnings": self.warnings(), "users_dropped": self.dropped_users, "exercises": self.exercises,
        }

    def table(self) -> str:
        demo, r = self.demo, self.demo.rep
        how = "aligned to the exercise's trajectory" if demo.by_tracker else "from the standing pose"
        spans = ", ".join(f"{x.start_frame}-{x.end_frame}" for x in demo.reps)
        why = ("the rep the tracker follows best" if demo.by_tracker else "the rep closest to the others")
        if len(demo.reps) == 1:
            why = "the only rep"
        kept = f"rep {r.index} (frames {r.start_frame}-{r.end_frame}, {_duration(demo, r):.1f} s), {why}"
        if self.keep == "consensus" and len(demo.reps) > 1:
            kept = f"the consensus of the reps at the steps of {kept}"
        if demo.consistency_px is None:
            agree = "one rep only: record two or more to check that they agree"
        else:
            agree = (f"every joint within {demo.consistency_px:.1f} px of the learnt rep "
                     f"(warned above {self.params.warn_px:g} px, refused above {self.params.max_px:g} px)")
        lines = [f"{'created' if self.created else 'updated'} {self.model}: exercise {self.exercise!r} from "
                 f"{self.source} ({len(demo.raw)} frames, {demo.fps:g} fps); its exercises: "
                 f"{', '.join(self.exercises)}",
                 f"reps found: {len(demo.reps)} ({how}; frames {spans})",
                 f"learnt: {kept}",
                 f"consistency: {agree}"]
        lines += [f"WARNING: {w}" for w in self.warnings()]
        return "\n".join(lines)


def _round(value: float) -> float | None:
    return round(value, 2) if math.isfinite(value) else None


def _duration(demo: Demonstration, rep: Any) -> float:
    t = demo.prepared.times
    return float(t[rep.end_frame] - t[rep.start_frame])


def check_args(args: argparse.Namespace) -> None:
    """The arguments that need no file: one-line errors."""
    try:
        check_exercise(args.exercise)
    except ValueError as exc:
        raise UsageError(f"--exercise: {exc}") from None
    if args.reps is not None and args.reps < 1:
        raise UsageError(f"--reps {args.reps}: must be at least 1")
    if args.fps is not None and not (math.isfinite(args.fps) and 0 < args.fps <= 1000):
        raise UsageError(f"--fps {args.fps:g}: must be a frame rate in (0, 1000]")
    if args.model.suffix != ".npz":
        raise UsageError(f"--model {args.model}: the model file must end in .npz")


def open_model(path: Path, exercise: str, replace: bool) -> SubnodeGWR | None:
    """The model to learn into (None: to be created); read only, never moved or rewritten here."""
    if not path.exists():
        if path.parent.exists() and not path.parent.is_dir():
            raise UsageError(f"--model {path}: {path.parent} is not a folder")
        return None
    model = load_model(path)  # StoreError (a ValueError): corrupt or newer, one line
    if not isinstance(model, SubnodeGWR):
        raise UsageError(f"--model {path}: holds a {type(model).__name__}, not a Subnode-GWR")
    if exercise in model.trajectories_ and not replace:
        users = sorted(model.subnodes_.get(exercise, {}))
        raise UsageError(f"--model {path} already has exercise {exercise!r}"
                         f"{f' ({len(users)} users enrolled)' if users else ''}; give --replace to record it again")
    return model


def read_demonstration(source: Path, fps: float | None) -> tuple[np.ndarray, float]:
    """Keypoints (n, 25, 3) of a video, an image folder or an OpenPose folder, and their frame rate."""
    if source.is_dir() and any(source.glob(f"*{FILE_SUFFIX}")):
        return read_sequence(source).keypoints, fps or DEFAULT_FPS
    recording = open_frames(source)
    with make_estimator("mediapipe") as estimator:
        keypoints = estimate_all(estimator, recording.frames, size=FRAME_SIZE, total=recording.count,
                                 name=str(source))
    return keypoints, fps or recording.fps or DEFAULT_FPS


def learn(model: SubnodeGWR | None, exercise: str, demo: Demonstration, keep: str,
          params: GWRParams) -> tuple[SubnodeGWR, list[str]]:
    """The demonstration's rep learnt as ``exercise``: into a new model, or as a further exercise
    (replacing it when the model has it; its users are returned, their subnodes dropped)."""
    X = demo.training(keep)
    if model is None:
        return coaching_model(params).fit(X, exercise, fps=demo.fps), []
    dropped = model.remove_exercise(exercise) if exercise in model.trajectories_ else []
    return model.add_exercise(X, exercise, fps=demo.fps), dropped


def record(args: argparse.Namespace, model: SubnodeGWR | None, keypoints: np.ndarray, fps: float,
           source: str, stamps: np.ndarray | None = None) -> Recorded:
    """Analyse a demonstration, refuse it (ValueError) or learn it and write the model."""
    params, gwr = DemonstrationParams(), (model.params_ if model is not None else GWRParams())
    existing = model is not None and args.exercise in model.trajectories_
    demo = analyse(keypoints, fps=fps, stamps=stamps, name=source,
                   trajectory=model.reference_poses(args.exercise) if existing else None,
                   trajectory_fps=model.exercise_fps(args.exercise) if existing else DEFAULT_FPS,
                   params=params, gwr=gwr)
    if args.reps is not None and len(demo.reps) < args.reps:
        raise ValueError(f"{source}: {len(demo.reps)} complete rep(s) found, {args.reps} expected (--reps); "
                         "each rep must go from standing through the exercise and back while in view")
    if demo.consistency_px is not None and demo.consistency_px > params.max_px:
        worst = int(np.nanargmax(np.nanmax(demo.spread_px, axis=1)))
        joints = ", ".join(demo.worst_joints(params.max_px))
        raise ValueError(f"{source}: the reps disagree: rep {demo.reps[worst].index} departs from rep "
                         f"{demo.rep.index} by up to {demo.consistency_px:.1f} px ({joints}), more than "
                         f"{params.max_px:g} px; record the demonstration again")
    learnt, dropped = learn(model, args.exercise, demo, args.keep, gwr)
    save_model(learnt, args.model)
    return Recorded(args.exercise, args.model, source, demo, args.keep, model is None, params, gwr,
                    args.reps, dropped, learnt.exercises_)


def report(result: Recorded, as_json: bool) -> None:
    sys.stdout.write((json.dumps(result.to_json(), indent=1) if as_json else result.table()) + "\n")


def run(args: argparse.Namespace) -> int:
    check_args(args)
    model = open_model(args.model, args.exercise, args.replace)
    if args.robot is not None:
        return record_live(args, model)
    keypoints, fps = read_demonstration(args.source, args.fps)
    report(record(args, model, keypoints, fps, str(args.source)), args.json)
    return 0
