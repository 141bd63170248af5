"""``coach record``: the expert's demonstration becomes an exercise of a model.

``--from VIDEO_OR_DIR`` reads a video file or an image folder through the pose estimator
(MediaPipe, the ``[camera]`` extra; each frame fitted into the coach's 480×320 frame), or an
OpenPose ``--write_json`` folder as it is. ``--robot URL`` records live on a Pepper
(:mod:`controller.recording`). Either way :mod:`controller.recorded` finds the reps (from the
person's standing pose, or aligned to the exercise's trajectory when the model already has it
and ``--replace`` records it again), checks that they agree and picks the rep to learn, which is
learnt as exercise NAME: a new model when MODEL.npz does not exist, else a further exercise
(earlier exercises' nodes frozen and pinned, their users untouched). The model is written
atomically, and only when everything succeeded; any problem is one line and exit status 2 with
the file as it was.
"""
from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

import numpy as np

from adapters.coach_frame import read_keypoints
from adapters.openpose import FILE_SUFFIX
from adapters.pose_estimator import make_estimator
from adapters.video import FRAME_SIZE, estimate_all, open_frames
from controller.errors import UsageError
from controller.recorded import DEFAULT_FPS, DEFAULT_KEEP, open_model, record, report
from controller.recording import add_live_arguments, record_live
from gwr.demonstration import KEEPS
from gwr.subnode import check_exercise

logger = logging.getLogger(__name__)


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
                        "(default: the recording behaviour's coaching.reps, 3)")
    p.add_argument("--fps", type=float, help=f"frame rate of an image or OpenPose folder (default {DEFAULT_FPS:g}); "
                                             "a video's own rate otherwise")
    p.add_argument("--keep", choices=KEEPS, default=DEFAULT_KEEP,
                   help=f"learn the best rep or the consensus of all reps (default {DEFAULT_KEEP})")
    p.add_argument("--replace", action="store_true",
                   help="record an exercise the model already has again (its enrolled users must enrol again)")
    p.add_argument("--json", action="store_true", help="print the result as JSON instead of a table")
    add_live_arguments(p)
    p.set_defaults(func=run)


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


def read_demonstration(source: Path, fps: float | None) -> tuple[np.ndarray, float]:
    """Keypoints (n, 25, 3) of a video, an image folder or an OpenPose folder, and their frame rate."""
    if source.is_dir() and any(source.glob(f"*{FILE_SUFFIX}")):
        return read_keypoints(source), fps or DEFAULT_FPS
    recording = open_frames(source)
    with make_estimator("mediapipe") as estimator:
        keypoints = estimate_all(estimator, recording.frames, size=FRAME_SIZE, total=recording.count,
                                 name=str(source))
    return keypoints, fps or recording.fps or DEFAULT_FPS


def run(args: argparse.Namespace) -> int:
    check_args(args)
    model = open_model(args.model, args.exercise, args.replace)
    if args.robot is not None:
        return record_live(args, model)
    keypoints, fps = read_demonstration(args.source, args.fps)
    report(record(args, model, keypoints, fps, str(args.source)), args.json)
    return 0
