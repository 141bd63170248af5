"""``coach eval``: run the paper's four experiments (and the DTW baseline) and write the report."""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from tqdm import tqdm

from controller.commands.dataset import _names
from sim.dataset import AVATAR_IDS, EXECUTIONS, VIEWS
from sim.experiments import IMPROVED, PAPER, n_work_units, run_experiments
from sim.lifelike import VARIANTS
from sim.report import write_report
from sim.sources import DatasetObservations, Observations, Protocol

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="run the paper's experiments (Tables 1-4) and write a report",
                       description="Train Gamma-, Episodic- and Subnode-GWR on the Virtual-Squat data (generated "
                                   "in memory, or a folder written by 'coach dataset', simulated or seen by "
                                   "MediaPipe), run the paper's four experiments beside a DTW baseline and "
                                   "write DIR/tables.json, DIR/report.md and PNG figures.")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    p.add_argument("--dataset", type=Path, metavar="DIR",
                   help="a dataset folder written by 'coach dataset' (default: simulated keypoints in memory)")
    p.add_argument("--avatars", type=_names("avatar", AVATAR_IDS), default=None,
                   help="comma-separated avatar ids, the expert 01 included (default: all)")
    p.add_argument("--views", type=_names("view", VIEWS), default=None,
                   help=f"comma-separated views, centered included (default: {','.join(VIEWS)})")
    p.add_argument("--variants", type=_names("variant", tuple(VARIANTS)), default=list(VARIANTS),
                   help="in memory: the lifelike variants of the lifelike table (default: all; a dataset "
                        "brings its own)")
    p.add_argument("--jitter", type=float, default=Protocol.jitter_px, metavar="PX",
                   help=f"in memory: OpenPose-like keypoint jitter in pixels (default {Protocol.jitter_px})")
    p.add_argument("--iid-jitter", action="store_true",
                   help="in memory: draw the jitter independently in every frame, held poses included "
                        "(default: frozen over bit-identical held frames, as OpenPose on a rendered video)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.jitter >= 0:
        raise ValueError(f"--jitter {args.jitter}: must be a number >= 0")
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out}: exists and is not a folder")
    avatars = tuple(args.avatars) if args.avatars else None
    views = tuple(args.views) if args.views else None
    if args.dataset is not None:
        if not args.dataset.is_dir():
            raise ValueError(f"--dataset {args.dataset}: not a folder")
        source = DatasetObservations(args.dataset, avatars=avatars, views=views)
    else:
        source = Observations(Protocol(jitter_px=args.jitter, freeze_holds=not args.iid_jitter,
                                       avatars=avatars or AVATAR_IDS, executions=EXECUTIONS,
                                       views=views or VIEWS, variants=tuple(args.variants)).check())
    started = time.perf_counter()
    with tqdm(total=n_work_units(source), unit="seq", file=sys.stderr, disable=None) as bar:
        results = run_experiments(source=source, progress=bar.update)
    paths = write_report(args.out, results)
    t = results.tables
    dtw = t["dtw"]["own"]
    print(f"Table 3 mean: {t['configs'][IMPROVED]['table3']['overall']:.3f} improved, "
          f"{t['configs'][PAPER]['table3']['overall']:.3f} paper-faithful, {dtw['table3']['overall']:.3f} DTW; "
          f"Table 4 mean over views: {t['configs'][IMPROVED]['table4_average']:.3f} improved, "
          f"{t['configs'][PAPER]['table4_average']:.3f} paper-faithful, {dtw['table4_average']:.3f} DTW")
    print(f"wrote {', '.join(p.name for p in paths.values())} to {args.out} "
          f"in {time.perf_counter() - started:.1f} s")
    return 0
