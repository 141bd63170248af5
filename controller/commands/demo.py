"""``coach demo``: the main job on the embedded default script (a new user, a baseline, five reps)."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from behaviours.loader import load_behaviour
from controller.host import report_and_exit
from controller.simulation import add_simulation_options, run_simulation
from controller.userdata import data_dir_of
from sim.scenario import DEFAULT_SCENARIO, load_scenario

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="a simulated coaching session on the embedded default script",
                       description="Starts the simulated Pepper on loopback, the feedback service and the "
                                   "controller over loopback Zenoh, runs the default script (a new user, a "
                                   "baseline, five reps of which two carry errors) and writes DIR/report.json "
                                   "and DIR/report.html.")
    add_simulation_options(p, out_default="out/demo")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(DEFAULT_SCENARIO)
    return report_and_exit(run_simulation(scenario, load_behaviour(args.behaviour), Path(args.out),
                                          model_path=args.model, data_dir=data_dir_of(args),
                                          exercise=args.exercise, source="demo"))
