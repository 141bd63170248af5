"""The robot options ``coach run`` and ``coach doctor`` share, and their checks before anything starts."""
from __future__ import annotations

import argparse

from adapters.naoqi_link import split_url, url_host
from adapters.netaddr import tablet_host
from controller.errors import UsageError


def add_robot_arguments(p: argparse.ArgumentParser) -> None:
    """``--robot`` and ``--tablet-host``."""
    p.add_argument("--robot", required=True,
                   help="NAOqi URL: tcp://HOST:9559 (NAOqi 2.5), tcps://nao:PASSWORD@HOST:9503 (NAOqi 2.9); "
                        "the login may come from NAOQI_USER/NAOQI_TOKEN instead")
    p.add_argument("--tablet-host", default=None,
                   help="address of this machine the tablet loads the page from (default: the one facing the robot)")


def check_robot_args(args: argparse.Namespace) -> tuple[str, str]:
    """(robot URL without credentials, tablet host); a :class:`UsageError` names what is wrong."""
    try:
        clean, _, _ = split_url(args.robot)
    except ValueError as exc:
        raise UsageError(f"--robot: {exc}") from None
    try:
        return clean, tablet_host(url_host(clean), args.tablet_host)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
