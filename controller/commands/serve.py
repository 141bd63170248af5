"""``coach serve``: run the feedback service on Zenoh until SIGINT/SIGTERM.

``--robots ID,...`` serves those robots; ``--robots auto`` serves, as one replica of several
(:mod:`gwr.fleet`), every robot that publishes poses and that this replica owns. Replicas reach
each other through zenoh routers: ``--connect ROUTER`` makes the session a zenoh *client* of the
router (peers that meet only through a router do not see each other's liveliness tokens; clients
do). A router that cannot be reached at start is a one-line error and exit status 2; one that
goes away later is retried by zenoh, and the replica says so (and again when it is back).
"""
from __future__ import annotations

import argparse
import asyncio
import gc
import json
import logging
import os
import signal
import socket
import sys
from pathlib import Path
from typing import Any

import numpy as np

from adapters.zenoh_bus import ZenohBus
from adapters.zenoh_config import default_config, exposure, load_config
from controller.errors import UsageError
from controller.lifecycle import StopSignals, tick_forever
from gwr.fleet import Replica, model_identity
from gwr.service import FeedbackService, check_robot_id, check_robot_ids
from gwr.store import load_model
from gwr.subnode import SubnodeGWR

logger = logging.getLogger(__name__)

TICK_PERIOD_S = 0.05  # the service's clock: person_lost within 50 ms, positioning at 2.5 Hz
ROUTER_CHECK_S = 1.0  # how often a client checks that it still reaches a router
GC_YOUNG = 50_000  # the collector's first threshold while serving (see run)
ROUTER_RETRY_REPORT = 10  # while it does not, said every this many checks


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the feedback service on Zenoh for one or more robots",
                       description="Score coach/<robot>/pose for each robot, publish feedback and events, "
                                   "answer coach/<robot>/control and hold the coach/<robot>/service "
                                   "liveliness token, until SIGINT or SIGTERM.")
    p.add_argument("--model", required=True, type=Path, metavar="MODEL.npz", help="model from `coach train`")
    p.add_argument("--robots", required=True, metavar="ID[,ID...]|auto",
                   help="comma-separated robot ids to serve, or 'auto': every robot publishing poses, "
                        "shared with the other 'auto' replicas (each robot served by one)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to listen on (repeatable; default tcp/127.0.0.1 on a free port)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447; with "
                        "--robots auto, a router this replica is a client of")
    p.add_argument("--mode", choices=("peer", "client"),
                   help="zenoh session mode (default: client with --robots auto and --connect, else peer)")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="zenoh json5 config used as written (replaces --listen/--connect/--mode)")
    p.add_argument("--replica-id", metavar="ID", help="this replica's name (default HOST-PID)")
    p.add_argument("--data-dir", type=Path, metavar="DIR",
                   help="folder of user profiles (DIR/profiles/<user>.npz), shared by the replicas; "
                        "default: profiles not kept")
    p.add_argument("--prefix", default="coach", help="key expression prefix (default coach)")
    p.set_defaults(func=run)


def _config(args: argparse.Namespace, auto: bool) -> Any:
    if args.zenoh_config:
        if args.listen or args.connect or args.mode:
            raise ValueError("--zenoh-config replaces --listen/--connect/--mode: give one or the other")
        return load_config(args.zenoh_config)
    mode = args.mode or ("client" if auto and args.connect else "peer")
    if mode == "client":
        if not args.connect:
            raise ValueError("--mode client needs --connect ROUTER")
        if args.listen:
            raise ValueError("--listen: a zenoh client listens on nothing")
        config = default_config(listen=[], connect=args.connect)
        config.insert_json5("mode", json.dumps("client"))
        return config
    return default_config(listen=args.listen, connect=args.connect)


def _format_version(path: Path) -> int | None:
    """The model file's format version (its metadata), for the replicas' agreement."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            return int(json.loads(npz["__meta__"].tobytes().decode("utf-8")).get("version"))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def run(args: argparse.Namespace) -> int:
    auto = args.robots.strip() == "auto"
    robots = [] if auto else check_robot_ids(args.robots)
    replica_id = check_robot_id(args.replica_id or f"{socket.gethostname()}-{os.getpid()}".replace(".", "-"))
    config = _config(args, auto)
    model = load_model(args.model)
    if not isinstance(model, SubnodeGWR):
        raise UsageError(f"{args.model}: a {type(model).__name__}, not a Subnode-GWR model")
    for risk in exposure(config):
        logger.warning("zenoh configuration: %s", risk)

    early = _EarlyStop()  # a stop asked for while starting up is kept, not the process killed
    bus = ZenohBus(config)  # an unreachable router: OSError, one line, exit 2
    replica = None
    try:
        service = FeedbackService(bus, model, robots, prefix=args.prefix, data_dir=args.data_dir,
                                  own_intake=not auto).start()
        if auto:
            identity = model_identity(model, _format_version(args.model))
            try:
                replica = Replica(bus, service, replica_id, identity, prefix=args.prefix).start()
            except ValueError:
                service.close()
                raise
        try:
            where = ", ".join(bus.locators()) if not args.zenoh_config else "the configured endpoints"
        except RuntimeError:
            where = "the configured endpoints"
        if auto:
            print(f"replica {replica_id} serving robots (auto, model {identity['digest']}) on "
                  f"{where or ', '.join(args.connect or [])}", flush=True)
        else:
            print(f"serving {','.join(robots)} on {where}", flush=True)
        # What is alive now (the model, the modules) lives as long as the process: out of the
        # collector's sight, a full collection no longer walks it (it cost a fleet's decode of
        # each pose 3x its own time: 24 us against 7, at 300 robots x 30 fps)
        gc.freeze()
        # and the young generation collected every GC_YOUNG allocations, not 700: a burst of 1,000
        # decoded poses is 27,000 containers, walked again by each pass while they lived (on the
        # fleet's 300 robots x 30 fps the passes cost 32 us a pose, 12% of the service's CPU; 2 now)
        gc.set_threshold(GC_YOUNG)
        asyncio.run(_serve(service, bus if _is_client(config) else None, early))
        if replica is not None:
            replica.close()  # robots handed over first
        service.close()  # tokens withdrawn, queue drained, profiles flushed
    finally:
        bus.close()
        if not bus.transport_closed:
            _leave_now()
    print("stopped", file=sys.stderr, flush=True)
    return 0


def _leave_now() -> None:
    """Exit at once, status 1: a zenoh session that would not close holds the interpreter's exit
    (its receiving threads still call into Python) and the replica would never stop. The
    profiles are flushed and the robots handed over by now; only the transport is left."""
    logger.error("the zenoh session would not close: exiting without waiting for it")
    print("stopped (the zenoh session would not close)", file=sys.stderr, flush=True)
    sys.stdout.flush()
    logging.shutdown()
    os._exit(1)


def _is_client(config: Any) -> bool:
    try:
        return json.loads(config.get_json("mode")) == "client"
    except (ValueError, RuntimeError, Exception):  # noqa: BLE001 - zenoh.ZError for an unset mode
        return False


class _EarlyStop:
    """SIGINT/SIGTERM between the start and the serving loop's own handlers (:class:`StopSignals`):
    kept, so the replica still withdraws its tokens and flushes what it holds, instead of dying
    by the signal's default action with its robots claimed."""

    def __init__(self) -> None:
        self.received: str | None = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.received = self.received or signal.Signals(signum).name


async def _serve(service: FeedbackService, client_bus: ZenohBus | None, early: _EarlyStop | None = None) -> None:
    """Tick the service until SIGINT/SIGTERM (or at once, for one received while starting up); a
    client (``client_bus``) says when it loses and regains its router."""
    with StopSignals():
        if early is not None and early.received:
            logger.warning("%s while starting: stopping now", early.received)
            return
        clocks = [tick_forever(lambda: service, TICK_PERIOD_S)]
        if client_bus is not None:
            clocks.append(_watch_router(client_bus))
        try:
            await asyncio.gather(*clocks)
        except asyncio.CancelledError:  # the stop signal
            pass


async def _watch_router(bus: ZenohBus) -> None:
    lost_checks = 0
    while True:
        await asyncio.sleep(ROUTER_CHECK_S)
        if bus.routers() > 0:
            if lost_checks:
                print(f"router reachable again after {lost_checks * ROUTER_CHECK_S:.0f} s: serving",
                      file=sys.stderr, flush=True)
            lost_checks = 0
            continue
        if lost_checks % ROUTER_RETRY_REPORT == 0:  # at once, then every ROUTER_RETRY_REPORT checks
            print(f"router unreachable{f' for {lost_checks * ROUTER_CHECK_S:.0f} s' if lost_checks else ''}: "
                  "zenoh keeps retrying", file=sys.stderr, flush=True)
        lost_checks += 1
