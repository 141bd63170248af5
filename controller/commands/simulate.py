"""``coach simulate SCRIPT.yaml``: a scripted coaching session in a simulated world, end to end
(:mod:`controller.simulation`; the script's fields: ``sim/scenarios/default.yaml``).

SIGINT and SIGTERM ask the session to stop: Pepper says goodbye, the tablet is hidden, awareness and
autonomous life are restored, the service flushes the profile and the report is written; the exit
status is then 0 after SIGTERM and 130 after SIGINT (the shell's convention for an interrupted
command). A second signal, or a session that has not ended ``STOP_GRACE_S`` after the first, cancels
what is left (the cleanup still runs): :class:`controller.lifecycle.StopSignals`.
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from behaviours.loader import load_behaviour
from controller.host import report_and_exit
from controller.simulation import add_simulation_options, run_simulation
from controller.userdata import data_dir_of
from sim.scenario import load_scenario

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="run a scripted coaching session in the simulated world",
                       description="Simulated Pepper (qi on loopback), feedback service and controller over "
                                   "loopback Zenoh, a scripted user; writes DIR/report.json and DIR/report.html.")
    p.add_argument("script", type=Path, help="scenario YAML (see sim/scenarios/default.yaml)")
    add_simulation_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.script)
    return report_and_exit(run_simulation(scenario, load_behaviour(args.behaviour), args.out, model_path=args.model,
                                          data_dir=data_dir_of(args), exercise=args.exercise, source="simulate"))
