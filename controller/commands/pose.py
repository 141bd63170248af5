"""``coach pose``: BODY_25 keypoints of a video or an image folder, written as OpenPose JSON.

Any recording becomes a reference or an attempt for ``coach train`` / ``coach feedback``: each
frame is fitted into the coach's 480×320 frame (the GWR thresholds are in its pixels; keeping
the aspect, on black bars) unless ``--native``, run through MediaPipe BlazePose (offline, the
``[camera]`` extra) and written with :func:`adapters.openpose.write_sequence`.
"""
from __future__ import annotations

import argparse
import logging
import re
from pathlib import Path

from adapters.openpose import write_sequence
from adapters.pose_estimator import make_estimator
from adapters.video import FRAME_SIZE, estimate_all, open_frames
from controller.errors import UsageError

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pose", help="keypoints of a video or image folder as OpenPose JSON (MediaPipe)",
                       description="Run the pose estimator (MediaPipe BlazePose mapped to BODY_25, offline; "
                                   "needs the [camera] extra) over a video file or a folder of images and "
                                   "write one OpenPose *_keypoints.json per frame into --out, for coach "
                                   "train / coach feedback.")
    p.add_argument("source", type=Path, metavar="VIDEO_OR_IMAGE_FOLDER")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder (OpenPose JSON)")
    p.add_argument("--native", action="store_true",
                   help=f"keypoints in the input's own pixels (default: fitted into {FRAME_SIZE[0]}x{FRAME_SIZE[1]}, "
                        "the coach's frame, keeping the aspect)")
    p.add_argument("--static", action="store_true",
                   help="detect the person afresh in every frame (unrelated photographs) instead of tracking")
    p.add_argument("--every", type=int, default=1, metavar="N", help="keep every N-th frame (default 1)")
    p.add_argument("--prefix", default=None, help="file-name prefix (default: the source's name)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.every < 1:
        raise UsageError(f"--every {args.every}: must be at least 1")
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out}: exists and is not a folder")
    prefix = args.prefix or re.sub(r"[^A-Za-z0-9_.-]+", "_", args.source.stem or "frame")
    recording = open_frames(args.source)
    with make_estimator("mediapipe", static_image_mode=args.static) as estimator:
        keypoints = estimate_all(estimator, recording.frames, size=None if args.native else FRAME_SIZE,
                                 total=recording.count, every=args.every, name=str(args.source))
    paths = write_sequence(args.out, keypoints, prefix=prefix)
    found = int((keypoints[..., 2] > 0).any(axis=1).sum())
    logger.info("pose: %d frames, a person in %d", len(paths), found)
    print(f"wrote {len(paths)} frames to {args.out} (a person found in {found})")
    return 0
