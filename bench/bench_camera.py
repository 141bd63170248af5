"""Benchmark of the robot's camera path through the strict simulated Pepper, and of ``coach doctor``.

Measures, over the real qi protocol on loopback (NAOqi 2.5: plain tcp; 2.9: TLS with login):

- the frame rate ``NaoqiRobot`` gets at each resolution over each simulated link (Wi-Fi, 100 Mb/s
  and gigabit Ethernet), ``--seconds`` per resolution, against the rate the link is set to give;
- the resolution ``--camera-resolution auto`` takes over each link, and how long choosing takes;
- a :class:`~adapters.frames.FrameFeed` read by two consumers (the pose loop and the live view):
  frames per second, and subscriptions made (one);
- ``coach doctor`` wall time on each profile.

Writes ``bench/results/camera.json`` and prints a summary.
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from adapters.frames import FrameFeed
from adapters.naoqi import NaoqiRobot
from adapters.naoqi_camera import RESOLUTION_SIZES, resolution_label
from controller.cli import main
from sim.pepper import SimulatedPepper
from sim.video_device import LINK_RATES

RESULTS = HERE / "results" / "camera.json"
LINKS = ("wifi", "ethernet", "gigabit")


async def rates(url: str, seconds: float) -> dict[str, float]:
    robot = NaoqiRobot(url, attempts=2)
    try:
        await robot.connect()
        return {resolution_label(r): round((await robot.camera.measure(r, seconds)).fps, 2)
                for r in sorted(RESOLUTION_SIZES)}
    finally:
        await robot.close()


async def auto(url: str) -> dict[str, Any]:
    robot = NaoqiRobot(url, attempts=2, camera_resolution=None)
    try:
        await robot.connect()
        t0 = time.monotonic()
        await robot.get_frame()
        return {"chosen": resolution_label(robot.camera.resolution), "seconds": round(time.monotonic() - t0, 2)}
    finally:
        await robot.close()


async def shared_feed(url: str, seconds: float) -> dict[str, Any]:
    robot = NaoqiRobot(url, attempts=2)
    try:
        await robot.connect()
        feed = FrameFeed(robot).start()
        pose_frames, view_frames, seen = 0, set(), 0
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            frame = await feed.next(seen)
            seen = frame.seq
            pose_frames += 1
            view_frames.add(feed.latest().seq)
            await asyncio.sleep(0.02)  # the estimator's time, about
        await feed.stop()
        return {"fps": round(feed.mean_fps, 2), "pose_loop_frames": pose_frames, "live_view_frames": len(view_frames)}
    finally:
        await robot.close()


def doctor_seconds(pepper: SimulatedPepper) -> float:
    t0 = time.monotonic()
    with contextlib.redirect_stdout(io.StringIO()):
        main(["doctor", "--robot", pepper.login_url, "--json", "--tablet-timeout", "1"])
    return round(time.monotonic() - t0, 2)


def run(seconds: float) -> dict[str, Any]:
    result: dict[str, Any] = {"machine": platform.platform(), "python": platform.python_version(),
                              "seconds_per_resolution": seconds, "links": {}, "doctor_s": {}}
    for link in LINKS:
        entry: dict[str, Any] = {"set_to": {resolution_label(r): fps for r, fps in LINK_RATES[link].items()}}
        for version in ("2.5", "2.9"):
            with SimulatedPepper(naoqi_version=version, link=link) as pepper:
                entry[f"measured_{version}"] = asyncio.run(rates(pepper.login_url, seconds))
                if version == "2.5":
                    entry["auto"] = asyncio.run(auto(pepper.login_url))
                    before = len(pepper.calls_to("ALVideoDevice", "subscribeCamera"))
                    entry["shared_feed"] = asyncio.run(shared_feed(pepper.login_url, 3.0))
                    entry["shared_feed"]["subscriptions"] = (len(pepper.calls_to("ALVideoDevice", "subscribeCamera"))
                                                             - before)
        result["links"][link] = entry
        print(f"{link:9s} set {entry['set_to']}\n          2.5 {entry['measured_2.5']}\n"
              f"          2.9 {entry['measured_2.9']}\n          auto {entry['auto']}, feed {entry['shared_feed']}")
    for version in ("2.5", "2.9"):
        with SimulatedPepper(naoqi_version=version) as pepper:
            result["doctor_s"][version] = doctor_seconds(pepper)
    print(f"coach doctor (Wi-Fi, tablet timeout 1 s): {result['doctor_s']}")
    return result


def main_(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="measurement per resolution (s)")
    args = parser.parse_args(argv)
    result = run(args.seconds)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written {RESULTS}")


if __name__ == "__main__":
    main_()
