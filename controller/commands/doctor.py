"""``coach doctor --robot URL``: the check a person runs before the first session on a robot.

Connects (NAOqi 2.5 or 2.9), lists the services the coach needs, measures the camera's frame rate
at each resolution, checks that the tablet loads the coach's page, that the behaviour's languages
are installed and the battery is charged (see :mod:`controller.doctor`). Prints a table of OK /
WARN / FAIL with what to do, or JSON with ``--json``. Exit status 1 on any FAIL, 0 otherwise; 2 for
bad input: a malformed robot URL, a robot that cannot be reached or refuses the login (one line,
credentials redacted), a ``--tablet-host`` that is not an address of this machine.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import time
from pathlib import Path

from adapters.naoqi import NaoqiRobot, redact_url
from behaviours.loader import load_behaviour
from controller.doctor import FAIL, Check, DoctorOptions, run_checks
from controller.robot_args import add_robot_arguments, check_robot_args

logger = logging.getLogger(__name__)

CONNECT_ATTEMPTS = 2
CONNECT_TIMEOUT_S = 10.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("doctor", help="check that a robot is ready for coaching sessions",
                       description="Connects to the robot and checks its services, camera frame rates, tablet "
                                   "(the page must load), languages and battery: a table of OK / WARN / FAIL "
                                   "with what to do. Exit status 1 on any FAIL.")
    add_robot_arguments(p)
    p.add_argument("--behaviour", type=Path,
                   help="behaviour YAML whose languages are checked (default: the shipped one)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--camera-seconds", type=float, default=2.0, help="how long each resolution is measured (s)")
    p.add_argument("--tablet-timeout", type=float, default=10.0, help="how long the tablet may take to load the page")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    for name in ("camera_seconds", "tablet_timeout"):
        value = getattr(args, name)
        if not 0 < value <= 60:
            raise ValueError(f"--{name.replace('_', '-')} {value:g}: must lie in (0, 60] seconds")
    _, host = check_robot_args(args)
    options = DoctorOptions(host, load_behaviour(args.behaviour), args.camera_seconds, args.tablet_timeout)
    started = time.monotonic()
    checks = asyncio.run(_doctor(args.robot, options))
    seconds = time.monotonic() - started
    failed = any(c.status == FAIL for c in checks)
    if args.json:
        print(json.dumps({"robot": redact_url(args.robot), "ok": not failed, "seconds": round(seconds, 2),
                          "checks": [c.to_json() for c in checks]}, indent=2))
    else:
        print(table(checks))
        print(f"{'FAIL' if failed else 'ready'}: {sum(c.status == FAIL for c in checks)} FAIL, "
              f"{sum(c.status == 'WARN' for c in checks)} WARN, {len(checks)} checks in {seconds:.1f} s")
    return 1 if failed else 0


async def _doctor(url: str, options: DoctorOptions) -> list[Check]:
    robot = NaoqiRobot(url, attempts=CONNECT_ATTEMPTS, connect_timeout=CONNECT_TIMEOUT_S, camera_resolution=None)
    try:
        try:
            await robot.connect()
        except Exception as exc:  # noqa: BLE001 - a robot that cannot be reached is one line for the user
            raise OSError(f"--robot {redact_url(url)}: {exc}") from None
        return await run_checks(robot, options)
    finally:
        await robot.close()


def table(checks: list[Check]) -> str:
    """The checks as an aligned text table, each fix on the line below its check."""
    width = max([len(c.check) for c in checks] + [5])
    lines = [f"{'CHECK':<{width}}  STATUS  RESULT"]
    for c in checks:
        lines.append(f"{c.check:<{width}}  {c.status:<6}  {c.detail}")
        if c.fix:
            lines.append(f"{'':<{width}}          -> {c.fix}")
    return "\n".join(lines)

