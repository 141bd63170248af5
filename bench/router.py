"""A zenoh router on one loopback endpoint, in its own process, until SIGTERM.

``python bench/router.py --listen tcp/127.0.0.1:PORT`` opens the zenoh library in router mode
(what ``zenohd`` runs) and prints ``router on ENDPOINT``; an endpoint it cannot bind is a one-line
error and exit status 2. Written for bench/bench_scaling.py: the replicas of ``coach serve --robots
auto`` and the fleet are its clients, and its CPU is measured apart from theirs.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

import zenoh


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--listen", required=True, metavar="ENDPOINT")
    args = parser.parse_args()
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([args.listen]))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        print(f"router: {exc}", file=sys.stderr, flush=True)
        return 2
    print(f"router on {args.listen}", flush=True)
    stop.wait()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
