"""The transport's floor: a bare zenoh session that puts every pose's bytes straight back.

``python bench/echo.py --robots ID[,ID...]`` subscribes ``coach/<robot>/pose`` and puts the same
bytes on ``coach/<robot>/feedback``: what a feedback service costs with no work at all (the
same sessions, the same payload, the same two hops). It prints the endpoint it listens on and
runs until SIGTERM. Written for bench/bench_service.py, which measures the service against it.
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
    parser.add_argument("--robots", required=True)
    args = parser.parse_args()
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("adminspace/enabled", "true")
    session = zenoh.open(config)
    keep = []
    for robot in args.robots.split(","):
        pub = session.declare_publisher(f"coach/{robot}/feedback")
        keep.append(session.declare_subscriber(f"coach/{robot}/pose",
                                               lambda s, pub=pub: pub.put(s.payload.to_bytes())))
        keep.append(pub)
    locators = []
    for reply in session.get(f"@/{session.zid()}/*", timeout=2.0):
        try:
            info = json.loads(reply.ok.payload.to_bytes())
        except (ValueError, AttributeError):
            continue
        if isinstance(info, dict) and info.get("locators"):
            locators = info["locators"]
    print(f"echo on {locators[0]}", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
