"""``coach dataset``: write the Virtual-Squat dataset as OpenPose JSON folders (simulated or MediaPipe)."""
from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from sim.avatars import AVATAR_IDS
from sim.camera import VIEWS
from sim.dataset import MANIFEST_FILE, N_FRAMES
from sim.dataset_folder import n_sequences, write_dataset, write_rendered_dataset
from sim.estimated import ESTIMATORS, SENSOR_NOISE
from sim.motions import EXECUTIONS, MIN_FRAMES
from sim.lifelike import VARIANTS

logger = logging.getLogger(__name__)

NO_ESTIMATOR = "none"


def _names(kind: str, known: tuple[str, ...]) -> Callable[[str], list[str]]:
    """An argparse type: a comma-separated subset of ``known``, order kept, duplicates dropped."""
    def parse(text: str) -> list[str]:
        names = list(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
        unknown = [n for n in names if n not in known]
        if not names or unknown:
            what = f"unknown {kind} {', '.join(map(repr, unknown))}" if unknown else f"no {kind} given"
            raise argparse.ArgumentTypeError(f"{what} (known: {','.join(known)})")
        return names
    return parse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="write the Virtual-Squat dataset (OpenPose JSON), simulated or MediaPipe's",
                       description="Write avatars x executions x views as OpenPose --write_json folders "
                                   "DIR/<avatar>/<execution>/<view>/ with a ground_truth.json each, the "
                                   "expert's training take in DIR/training/ and each avatar's enrolment take "
                                   f"in DIR/enrolment/, and DIR/{MANIFEST_FILE} last. With --estimator mediapipe "
                                   "every frame is rendered and MediaPipe reports the keypoints; finished "
                                   "sequences are kept and not redone, so an interrupted run resumes.")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    p.add_argument("--estimator", choices=(NO_ESTIMATOR, *ESTIMATORS), default=NO_ESTIMATOR,
                   help="'none': the simulated keypoints (default); 'mediapipe': render the frames and run "
                        "MediaPipe BlazePose over them (needs the [camera] extra)")
    p.add_argument("--avatars", type=_names("avatar", AVATAR_IDS), default=list(AVATAR_IDS),
                   help="comma-separated avatar ids (default: all, 01..10)")
    p.add_argument("--executions", type=_names("execution", EXECUTIONS), default=list(EXECUTIONS),
                   help=f"comma-separated executions (default: all, {','.join(EXECUTIONS)})")
    p.add_argument("--views", type=_names("view", VIEWS), default=list(VIEWS),
                   help=f"comma-separated views (default: all, {','.join(VIEWS)})")
    p.add_argument("--lifelike", action="store_true",
                   help="also the lifelike performances (sim.lifelike: lead-in, tempo, pauses, reps, frame rates, "
                        "scale, wobble) of every avatar and execution, centred, in DIR/lifelike/")
    p.add_argument("--variants", type=_names("variant", tuple(VARIANTS)), default=list(VARIANTS),
                   help=f"with --lifelike: comma-separated variants (default: all, {','.join(VARIANTS)})")
    p.add_argument("--lifelike-avatars", type=_names("avatar", AVATAR_IDS), default=None,
                   help="with --lifelike: comma-separated avatars performing them, among --avatars (default: all "
                        "of --avatars)")
    p.add_argument("--frames", type=int, default=N_FRAMES, help=f"frames per sequence (default {N_FRAMES})")
    p.add_argument("--jitter", type=float, default=0.0, metavar="PX",
                   help="simulated keypoints: gaussian jitter in pixels, like OpenPose's (default 0)")
    p.add_argument("--iid-jitter", action="store_true",
                   help="simulated keypoints: jitter drawn in every frame, held poses included (default: "
                        "frozen over bit-identical held frames, as OpenPose on a rendered video)")
    p.add_argument("--sensor-noise", type=float, default=SENSOR_NOISE, metavar="GREY",
                   help=f"--estimator: the camera's pixel noise, sd in grey levels (default {SENSOR_NOISE})")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="--estimator: processes rendering and estimating at once (default: up to 2 cores)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the jitter or sensor noise; take t uses seed + its offset (default 0)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.frames < MIN_FRAMES:
        raise ValueError(f"--frames {args.frames}: must be at least {MIN_FRAMES}")
    if not args.jitter >= 0:
        raise ValueError(f"--jitter {args.jitter}: must be a number >= 0")
    if not args.sensor_noise >= 0:
        raise ValueError(f"--sensor-noise {args.sensor_noise}: must be a number >= 0")
    if args.workers < 1:
        raise ValueError(f"--workers {args.workers}: must be at least 1")
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out}: exists and is not a folder")
    variants = args.variants if args.lifelike else []
    total = n_sequences(args.avatars, args.executions, args.views, variants, args.lifelike_avatars)
    with tqdm(total=total, unit="seq", file=sys.stderr, disable=None) as bar:
        if args.estimator == NO_ESTIMATOR:
            manifest = write_dataset(args.out, avatars=args.avatars, executions=args.executions, views=args.views,
                                     variants=variants, lifelike_avatars=args.lifelike_avatars,
                                     n_frames=args.frames, jitter_px=args.jitter, seed=args.seed,
                                     freeze_holds=not args.iid_jitter, progress=lambda _name: bar.update())
            detail = ""
        else:
            manifest, figures = write_rendered_dataset(
                args.out, avatars=args.avatars, executions=args.executions, views=args.views, variants=variants,
                lifelike_avatars=args.lifelike_avatars, n_frames=args.frames, seed=args.seed,
                noise_sd=args.sensor_noise, estimator=args.estimator, workers=args.workers, progress=bar.update)
            detail = (f" ({figures['estimated']} rendered and estimated by {args.estimator} in "
                      f"{figures['wall_s']:.1f} s with {figures['workers']} worker(s), {figures['cached']} cached)")
    logger.info("dataset: %d sequences, manifest %s", total, manifest)
    lengths = f"{args.frames} frames each" + (", lifelike ones as long as they last" if variants else "")
    print(f"wrote {total} sequences ({lengths}) to {args.out}{detail} ({manifest.name})")
    return 0
