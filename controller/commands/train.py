"""``coach train``: learn the expert's performance into a Subnode-GWR model file."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from adapters.coach_frame import read_keypoints
from controller.models import coaching_model
from controller.recorded import reference_rep
from gwr.params import GWRParams
from gwr.store import save_model
from gwr.subnode import DEFAULT_FPS, SubnodeGWR, check_exercise, check_fps
from sim.dataset import generate

logger = logging.getLogger(__name__)

DEFAULT_AVATAR = "01"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the Subnode-GWR on a reference performance",
                       description="Learn the correct performance of the exercise (Algorithm 1) and save "
                                   "the model (.npz + JSON metadata) for `coach serve`. Without --reference "
                                   f"the simulated avatar {DEFAULT_AVATAR}'s correct squat is used.")
    p.add_argument("--reference", type=Path, metavar="DIR",
                   help="OpenPose JSON folder of the correct performance (default: simulated avatar 01)")
    p.add_argument("--out", required=True, type=Path, metavar="MODEL.npz", help="model file to write")
    p.add_argument("--exercise", default="squat", help="name of the exercise, a plain identifier (default squat)")
    p.add_argument("--fps", type=float, default=DEFAULT_FPS,
                   help=f"frame rate the reference was recorded at (default {DEFAULT_FPS:g})")
    p.add_argument("--width", type=int, default=GWRParams.width, help="frame width in pixels (default 480)")
    p.add_argument("--height", type=int, default=GWRParams.height, help="frame height in pixels (default 320)")
    p.add_argument("--epochs", type=int, default=GWRParams.n_epochs, help="training epochs (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the network's initial nodes (default 0)")
    p.set_defaults(func=run)


def reference_performance(directory: Path | None, params: GWRParams | None = None) -> np.ndarray:
    """The expert's keypoints (n, 25, 3): an OpenPose folder (in the coach's frame), or the simulated avatar 01."""
    if directory is not None:
        p = params or GWRParams()
        return read_keypoints(directory, min_frames=2, width=p.width, height=p.height)
    return generate(DEFAULT_AVATAR, "correct")


def train_model(reference: np.ndarray, params: GWRParams, exercise: str = "squat",
                seed: int | None = 0, fps: float = DEFAULT_FPS) -> SubnodeGWR:
    """A Subnode-GWR with the service's choices (user selection, any-joint trigger) fitted on ``reference``."""
    return coaching_model(params, seed).fit(reference, exercise, fps=fps)


def run(args: argparse.Namespace) -> int:
    if args.out.suffix != ".npz":
        raise ValueError(f"--out {args.out}: the model file must end in .npz")
    for option, check, value in (("--exercise", check_exercise, args.exercise), ("--fps", check_fps, args.fps)):
        try:
            check(value)
        except ValueError as exc:
            raise ValueError(f"{option}: {exc}") from None
    params = GWRParams(width=args.width, height=args.height, n_epochs=args.epochs).validate()
    reference, found = reference_performance(args.reference, params), None
    if args.reference is not None:  # an expert's whole set: the one rep coach record would learn
        reference, found = reference_rep(reference, args.fps, params)
    model = train_model(reference, params, args.exercise, args.seed, args.fps)
    save_model(model, args.out)
    n_steps = len(model.trajectories_[args.exercise])
    learnt = "" if found is None or found["learnt"] == "as recorded" else (
        f" ({found['learnt']} of its {found['reps']} reps, as coach record learns them)")
    print(f"trained {args.exercise!r} on {len(reference)} frames{learnt}: {model.n_nodes_} nodes, "
          f"trajectory of {n_steps} steps; wrote {args.out}")
    return 0
