"""The checks of ``coach doctor``: is this robot ready for a coaching session, and what to do if not.

Each check gives a :class:`Check`: OK, WARN (a session runs, but without something: the tablet, a
second language, a full battery) or FAIL (a session would not work: no camera rate, no speech in
the coaching language, a required service missing, a tablet that cannot load the page). The checks
only read the robot, except two things a session does too: the camera is subscribed once per
resolution to measure it, releasing subscriptions earlier sessions left behind, and the tablet is
shown the coach's page for a moment -- with a one-time probe in the URL, so the page's own report
back proves the tablet loaded it.
"""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass

from adapters.naoqi import NaoqiRobot
from adapters.naoqi_camera import CAMERA_NAME, MIN_FPS, RESOLUTION_SIZES, resolution_label
from adapters.naoqi_link import certificate_fingerprint
from adapters.netaddr import HEAD_TABLET_HOST
from adapters.robot import RobotConnectionError, RobotError
from adapters.tablet import TabletServer
from behaviours.schema import Behaviour
from controller.phrases import NAOQI_LANGUAGES

logger = logging.getLogger(__name__)

OK, WARN, FAIL = "OK", "WARN", "FAIL"
WORKS_FROM_FPS = 8.0  # the session follows reps from this camera rate up
LOW_BATTERY_PERCENT = 20
REQUIRED = {
    "ALTextToSpeech": "Pepper says nothing",
    "ALMotion": "no gestures, and the robot cannot be woken up",
    "ALVideoDevice": "no camera",
    "ALMemory": "a touch of the head cannot end the session",
}
OPTIONAL = {
    "ALTabletService": "no live view on the tablet; the session goes on with speech and gestures",
    "ALAutonomousLife": "autonomous abilities cannot be switched off: the head may move during the session",
    "ALBasicAwareness": "awareness cannot be switched off: the head may follow people during the session",
    "ALBattery": "the battery cannot be read",
    "ALAnimatedSpeech": "speech with body language is unavailable",
    "ALAnimationPlayer": "named animations are unavailable",
}


@dataclass(frozen=True)
class Check:
    """One line of the doctor's table."""

    check: str
    status: str
    detail: str
    fix: str = ""

    def to_json(self) -> dict[str, str]:
        return asdict(self)


@dataclass(frozen=True)
class DoctorOptions:
    tablet_host: str
    behaviour: Behaviour
    camera_seconds: float = 2.0
    tablet_timeout: float = 10.0


async def run_checks(robot: NaoqiRobot, options: DoctorOptions) -> list[Check]:
    """Every check, in the order of the table (the robot is connected)."""
    checks = [await _connection(robot)]
    services = set(await robot.link.services())
    checks += _services(services)
    steps: list[Callable[[], Awaitable[list[Check]]]] = []
    if "ALVideoDevice" in services:
        steps.append(lambda: _camera(robot, options.camera_seconds))
    steps.append(lambda: _tablet(robot, services, options))
    if "ALTextToSpeech" in services:
        steps.append(lambda: _languages(robot, options.behaviour))
    steps += [lambda: _battery(robot, services), lambda: _autonomy(robot, services)]
    for step in steps:
        try:
            checks += await step()
        except RobotConnectionError:
            raise
        except RobotError as exc:  # a check that could not run is a finding, not a crash
            checks.append(Check("robot call", FAIL, str(exc), "see the robot's log (NAOqi) for why it refused"))
    return checks


async def _connection(robot: NaoqiRobot) -> Check:
    try:
        version = await robot.system_version()
    except RobotError:
        version = "version unknown"
    if robot.link.scheme == "tcps":
        try:
            fingerprint = await asyncio.to_thread(certificate_fingerprint, robot.url)
        except OSError as exc:
            fingerprint = f"unreadable ({exc})"
        login = "logged in" if robot.link.authenticated else "no login"
        return Check("connection", OK, f"{robot.url}: NAOqi {version}, TLS, {login}; the robot's certificate is "
                                       f"not verified (self-signed), SHA-256 {fingerprint}",
                     "compare the fingerprint with the robot's own once, on a network you trust")
    return Check("connection", OK, f"{robot.url}: NAOqi {version}, plain tcp (no encryption, no login)")


def _services(present: set[str]) -> list[Check]:
    checks = []
    for name, lost in REQUIRED.items():
        checks.append(Check(f"service {name}", OK, "present") if name in present else
                      Check(f"service {name}", FAIL, f"missing: {lost}", "restart NAOqi, or use a robot that has it"))
    for name, lost in OPTIONAL.items():
        checks.append(Check(f"service {name}", OK, "present") if name in present else
                      Check(f"service {name}", WARN, f"missing: {lost}"))
    return checks


async def _camera(robot: NaoqiRobot, seconds: float) -> list[Check]:
    checks = []
    stale = [h for h in await robot.link.call("ALVideoDevice", "getSubscribers") if str(h).startswith(CAMERA_NAME)]
    if stale:
        checks.append(Check("camera subscriptions", WARN, f"{len(stale)} left by earlier sessions "
                                                           f"({', '.join(stale)}): released now",
                            "none needed; NAOqi allows six per name, each session releases them"))
    results = []
    for resolution in sorted(RESOLUTION_SIZES):
        result = await robot.camera.measure(resolution, seconds)
        results.append(result)
        checks.append(Check(f"camera {resolution_label(resolution)}", OK,
                            f"{result.fps:.1f} fps ({result.frames} frame{'s' * (result.frames != 1)} in "
                            f"{result.seconds:.1f} s)"))
    usable = [m for m in results if m.fps >= MIN_FPS]
    best = max(usable, key=lambda m: m.resolution) if usable else max(results, key=lambda m: m.fps)
    label = f"{resolution_label(best.resolution)} at {best.fps:.1f} fps"
    if best.fps >= MIN_FPS:
        checks.append(Check("camera rate", OK, f"{label}: --camera-resolution auto takes it"))
    elif best.fps >= WORKS_FROM_FPS:
        checks.append(Check("camera rate", WARN, f"best {label}: below {MIN_FPS:g} fps, coaching still works",
                            "bring the robot nearer its Wi-Fi access point, or connect it by cable"))
    else:
        checks.append(Check("camera rate", FAIL, f"best {label}: reps cannot be followed below "
                                                 f"{WORKS_FROM_FPS:g} fps",
                            "connect the robot by cable or to a faster Wi-Fi, or run the coach on a machine "
                            "on the robot's own network"))
    return checks


async def _tablet(robot: NaoqiRobot, services: set[str], options: DoctorOptions) -> list[Check]:
    if "ALTabletService" not in services:
        return [Check("tablet", WARN, "this robot has no ALTabletService (NAOqi 2.9): sessions go on with speech "
                                      "and gestures, without the live view")]
    wifi = await robot.tablet_wifi()
    checks = []
    if options.tablet_host == HEAD_TABLET_HOST:
        checks.append(Check("tablet Wi-Fi", OK, f"{wifi}; not needed, the page is served on the head's link"))
    elif wifi == "CONNECTED":
        checks.append(Check("tablet Wi-Fi", OK, "CONNECTED"))
    else:
        checks.append(Check("tablet Wi-Fi", FAIL, f"{wifi}: the tablet reaches this machine only through its own "
                                                  f"Wi-Fi", "connect the tablet to the robot's Wi-Fi network (the "
                                                  "tablet's settings), then run coach doctor again"))
        checks.append(Check("tablet page", FAIL, "not tried: the tablet has no Wi-Fi", "see tablet Wi-Fi"))
        return checks
    checks.append(await _tablet_page(robot, options))
    return checks


async def _tablet_page(robot: NaoqiRobot, options: DoctorOptions) -> Check:
    async with TabletServer(host=options.tablet_host) as server:
        probe = server.probe()
        await robot.show_tablet(probe.url)
        try:
            loaded = await asyncio.to_thread(probe.wait, options.tablet_timeout)
        finally:
            await robot.hide_tablet()
    if not loaded:
        return Check("tablet page", FAIL, f"the tablet did not load {server.base_url} within "
                                          f"{options.tablet_timeout:g} s",
                     f"check that the tablet reaches {options.tablet_host}:{server.port} (same network, no firewall "
                     f"on TCP), or pass --tablet-host with this machine's address on the robot's network")
    return Check("tablet page", OK, f"loaded from {server.base_url} in {probe.seconds:.1f} s "
                                    f"({probe.user_agent or 'no user agent'})")


async def _languages(robot: NaoqiRobot, behaviour: Behaviour) -> list[Check]:
    installed = set(await robot.languages())
    checks = []
    for code in behaviour.languages:
        name = NAOQI_LANGUAGES.get(code)
        main = code == behaviour.coaching.language
        what = f"language {code}" + (" (coaching)" if main else "")
        if name is None:
            checks.append(Check(what, WARN, f"the coach has no NAOqi name for {code!r}: it is spoken in the "
                                            f"robot's current language"))
        elif name in installed:
            checks.append(Check(what, OK, f"{name} installed"))
        else:
            checks.append(Check(what, FAIL if main else WARN, f"{name} is not installed (installed: "
                                                              f"{', '.join(sorted(installed))})",
                                f"install the {name} language pack on the robot"
                                + ("" if main else f", or drop {code!r} from the behaviour")))
    return checks


async def _battery(robot: NaoqiRobot, services: set[str]) -> list[Check]:
    if "ALBattery" not in services:
        return [Check("battery", WARN, "cannot be read (no ALBattery)")]
    charge = await robot.battery()
    if charge < LOW_BATTERY_PERCENT:
        return [Check("battery", WARN, f"{charge}%", "charge the robot before a session")]
    return [Check("battery", OK, f"{charge}%")]


async def _autonomy(robot: NaoqiRobot, services: set[str]) -> list[Check]:
    if "ALAutonomousLife" not in services:
        return []
    state = await robot.link.call("ALAutonomousLife", "getState")
    if state in ("interactive", "safeguard"):
        return [Check("autonomous life", WARN, f"{state}: an activity or the safety reflexes hold the robot; a "
                                               f"session leaves the state alone, and they may act during it",
                      "stop the running activity (or let it end) before the session")]
    plan = "set to disabled for the session, solitary again after" if state == "solitary" else "left as it is"
    return [Check("autonomous life", OK, f"{state}: {plan}")]
