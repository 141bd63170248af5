"""NaoqiRobot against SimulatedPepper over the real qi protocol on loopback, and the Robot contract.

The contract tests run against FakeRobot and against NaoqiRobot + SimulatedPepper in both profiles
(NaoqiRobot over plain tcp to "2.5", over TLS with a login to "2.9"), through a small probe that reads
what each backend recorded. The camera and Autonomous Life have their own files
(``test_naoqi_camera.py``, ``test_naoqi_autonomy.py``).
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from adapters.naoqi import NaoqiRobot, redact_url, split_url
from adapters.naoqi_link import RobotLoginError, certificate_fingerprint
from adapters.robot import (
    ARM_JOINTS,
    FRAME_HEIGHT,
    FRAME_WIDTH,
    FakeRobot,
    GestureError,
    Robot,
    RobotConnectionError,
    RobotError,
    validate_gesture,
)
from sim.pepper import SimulatedPepper

WAVE = {"names": ["RShoulderPitch", "RElbowRoll"], "angles": [[0.2, 1.0], [0.5, 0.3]], "times": [[0.5, 1.0], [0.5, 1.0]]}
TOKEN = "tok-9f2c-SECRET"


class Runner:
    """One event loop per test, so the robot, its callbacks and the test body share it."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()

    def __call__(self, coro: Any) -> Any:
        return self.loop.run_until_complete(asyncio.wait_for(coro, 10))

    def until(self, predicate: Callable[[], bool], timeout: float = 3.0) -> bool:
        async def poll() -> bool:
            deadline = time.monotonic() + timeout
            while not predicate():
                if time.monotonic() > deadline:
                    return False
                await asyncio.sleep(0.01)
            return True
        return self(poll())


@pytest.fixture
def run() -> Iterator[Runner]:
    runner = Runner()
    yield runner
    runner.loop.close()


PROFILES = ["2.5", "2.9"]


@pytest.fixture(params=PROFILES)
def pepper(request: pytest.FixtureRequest) -> Iterator[SimulatedPepper]:
    sim = SimulatedPepper(naoqi_version=request.param).start()
    yield sim
    sim.stop()


@pytest.fixture
def pepper25() -> Iterator[SimulatedPepper]:
    sim = SimulatedPepper(naoqi_version="2.5").start()
    yield sim
    sim.stop()


@pytest.fixture
def robot(pepper: SimulatedPepper, run: Runner) -> Iterator[NaoqiRobot]:
    r = NaoqiRobot(pepper.login_url, attempts=3, backoff=0.05)
    run(r.connect())
    yield r
    run(r.close())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- the contract, run against both backends --------------------------------------------------------


class FakeProbe:
    has_tablet = True

    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot

    def spoken(self) -> list[str]:
        return [c[1][0] for c in self.robot.calls if c[0] in ("say", "animated_say")]

    def moved_joints(self) -> list[tuple[str, ...]]:
        return [c[1][0].names for c in self.robot.calls if c[0] == "gesture"]

    def n_calls(self) -> int:
        return len(self.robot.calls)

    def tablet(self) -> str | None:
        return self.robot.tablet_url

    def awareness(self) -> bool:
        return self.robot.awareness

    def touch(self) -> None:
        self.robot.touch()


class NaoqiProbe:
    def __init__(self, sim: SimulatedPepper) -> None:
        self.sim = sim

    def spoken(self) -> list[str]:
        return [c.args[0] for c in self.sim.calls if c.method == "say"]

    def moved_joints(self) -> list[tuple[str, ...]]:
        return [tuple(c.args[0]) for c in self.sim.calls_to("ALMotion", "angleInterpolation")]

    def n_calls(self) -> int:
        return len(self.sim.calls)

    @property
    def has_tablet(self) -> bool:
        return not self.sim.tls  # no ALTabletService on a 2.9 Pepper

    def tablet(self) -> str | None:
        return self.sim.tablet_url if self.sim.tablet_visible else None

    def awareness(self) -> bool:
        return self.sim.awareness_enabled

    def touch(self) -> None:
        self.sim.touch_head()


@pytest.fixture(params=["fake", "naoqi-2.5", "naoqi-2.9"])
def backend(request: pytest.FixtureRequest, run: Runner) -> Iterator[tuple[Robot, Any]]:
    if request.param == "fake":
        fake = FakeRobot()
        run(fake.connect())
        yield fake, FakeProbe(fake)
        run(fake.close())
        return
    sim = SimulatedPepper(naoqi_version=request.param.split("-")[1]).start()
    r = NaoqiRobot(sim.login_url, attempts=2, backoff=0.05)
    try:
        run(r.connect())
        yield r, NaoqiProbe(sim)
    finally:
        run(r.close())
        sim.stop()


def test_contract_say_speaks_each_text_once(backend, run):
    robot, probe = backend
    run(robot.say("Hello, let's squat"))
    run(robot.animated_say("Well done"))
    assert probe.spoken() == ["Hello, let's squat", "Well done"]


def test_contract_gesture_moves_the_arm_joints_it_names(backend, run):
    robot, probe = backend
    run(robot.gesture(WAVE))
    assert probe.moved_joints() == [("RShoulderPitch", "RElbowRoll")]


@pytest.mark.parametrize("joint", ["HeadYaw", "HipPitch", "KneePitch", "WheelFL"])
def test_contract_non_arm_joint_is_refused_before_any_call(backend, run, joint):
    robot, probe = backend
    before = probe.n_calls()
    spec = {"names": ["RShoulderPitch", joint], "angles": [[0.1], [0.1]], "times": [[1.0], [1.0]]}
    with pytest.raises(GestureError, match=joint):
        run(robot.gesture(spec))
    assert probe.n_calls() == before


def test_contract_tablet_shows_then_hides_the_url(backend, run):
    robot, probe = backend
    run(robot.show_tablet("http://198.18.0.1:8080/coach"))
    # A robot without a tablet (NAOqi 2.9) takes both calls and shows nothing: the session goes on.
    assert probe.tablet() == ("http://198.18.0.1:8080/coach" if probe.has_tablet else None)
    run(robot.hide_tablet())
    assert probe.tablet() is None


def test_contract_frame_is_paper_sized_bgr(backend, run):
    robot, _ = backend
    frame = run(robot.get_frame())
    assert frame.shape == (FRAME_HEIGHT, FRAME_WIDTH, 3) and frame.dtype == np.uint8


def test_contract_head_touch_reaches_the_callback(backend, run):
    robot, probe = backend
    touched: list[str] = []
    robot.on_touch(touched.append)
    probe.touch()
    assert run.until(lambda: touched == ["FrontTactilTouched"])


def test_contract_prepare_turns_awareness_off_and_restore_back_on(backend, run):
    robot, probe = backend
    assert probe.awareness()
    run(robot.prepare())
    assert not probe.awareness()
    run(robot.restore())
    assert probe.awareness()


def test_contract_unknown_body_language_is_refused(backend, run):
    robot, probe = backend
    with pytest.raises(ValueError, match="body_language"):
        run(robot.animated_say("hi", body_language="wild"))
    assert probe.spoken() == []


# -- NAOqi calls as the robot receives them ---------------------------------------------------------


def test_say_with_language_uses_the_two_argument_overload(robot, pepper, run):
    run(robot.say("Hallo", "German"))
    run(robot.say("Hello"))
    assert [c.args for c in pepper.calls_to("ALTextToSpeech", "say")] == [("Hallo", "German"), ("Hello",)]


def test_animated_say_sends_body_language_mode_and_sets_language_first(robot, pepper, run):
    run(robot.animated_say("Still", body_language="disabled"))
    run(robot.animated_say("Arms", "French", body_language="random"))
    says = pepper.calls_to("ALAnimatedSpeech", "say")
    assert [c.args for c in says] == [("Still", {"bodyLanguageMode": "disabled"}),
                                      ("Arms", {"bodyLanguageMode": "random"})]
    set_lang = pepper.calls_to("ALTextToSpeech", "setLanguage")
    assert [c.args for c in set_lang] == [("French",)] and set_lang[0].time <= says[1].time


def test_gesture_is_one_absolute_angle_interpolation(robot, pepper, run):
    run(robot.gesture(WAVE))
    (call,) = pepper.calls_to("ALMotion", "angleInterpolation")
    assert call.args == (WAVE["names"], WAVE["angles"], WAVE["times"], True)
    assert set(call.args[0]) <= set(ARM_JOINTS)


def test_named_gesture_runs_through_the_animation_player(robot, pepper, run):
    run(robot.gesture({"animation": "animations/Stand/Gestures/Hey_1"}))
    assert [c.args for c in pepper.calls_to("ALAnimationPlayer", "run")] == [("animations/Stand/Gestures/Hey_1",)]
    with pytest.raises(GestureError):
        run(robot.gesture({"animation": "animations/Stand/Waiting/Walk_1"}))


def test_the_robot_lists_its_languages_battery_and_version(robot, pepper, run):
    assert run(robot.languages()) == pepper.languages
    assert run(robot.battery()) == pepper.battery_percent
    assert run(robot.system_version()).startswith(pepper.naoqi_version)


def test_a_language_the_robot_lacks_is_refused_by_it(robot, pepper, run):
    with pytest.raises(RobotError, match="not installed"):
        run(robot.say("Bonjour", "Klingon"))
    assert [r.call for r in pepper.refusals] == ["ALTextToSpeech.say"]


def test_naoqi_2_5_has_a_tablet_and_reports_its_wifi(run):
    with SimulatedPepper(naoqi_version="2.5", tablet_wifi="DISCONNECTED") as sim:
        r = NaoqiRobot(sim.url, attempts=1)
        try:
            run(r.connect())
            assert run(r.has_tablet()) and run(r.tablet_wifi()) == "DISCONNECTED"
        finally:
            run(r.close())


def test_a_robot_without_tablet_service_is_said_once_and_the_session_goes_on(run, caplog):
    caplog.set_level(logging.WARNING)
    with SimulatedPepper(naoqi_version="2.9") as sim:
        r = NaoqiRobot(sim.login_url, attempts=1)
        try:
            run(r.connect())
            assert not run(r.has_tablet()) and run(r.tablet_wifi()) is None
            for _ in range(3):
                run(r.show_tablet("http://198.18.0.1:8080/x/"))
                run(r.hide_tablet())
            run(r.say("still talking"))
        finally:
            run(r.close())
    assert caplog.text.count("has no ALTabletService") == 1
    assert sim.calls_to("ALTabletService") == [] and sim.calls_to("ALTextToSpeech", "say")


def test_close_releases_and_restores_even_when_restore_is_refused(pepper, run, monkeypatch):
    r = NaoqiRobot(pepper.login_url, attempts=1)
    run(r.connect())
    run(r.get_frame())
    run(r.prepare())

    async def refused() -> None:
        raise RobotError("ALAutonomousLife.setState: refused")
    monkeypatch.setattr(r.autonomy, "restore", refused)
    run(r.close())
    assert pepper.camera_subscribers == {}


# -- credentials and NAOqi 2.9's login ------------------------------------------------------------------


@pytest.fixture
def pepper29() -> Iterator[SimulatedPepper]:
    sim = SimulatedPepper(naoqi_version="2.9").start()
    yield sim
    sim.stop()


def say_over(run: Runner, url: str, text: str) -> NaoqiRobot:
    """Connect to ``url``, say ``text``, close; the robot object, for its attributes."""
    r = NaoqiRobot(url, attempts=1)
    try:
        run(r.connect())
        run(r.say(text))
    finally:
        run(r.close())
    return r


def test_naoqi_2_9_speaks_tls_and_wants_the_login(pepper29, run):
    assert pepper29.url.startswith("tcps://")
    say_over(run, pepper29.login_url, "over TLS")
    assert said(pepper29) == [("over TLS",)] and pepper29.refused_logins == 0


@pytest.mark.parametrize("login, match", [
    ("", "needs a login"), ("nao:wrong-password@", "refused the login of user 'nao'"),
    ("intruder:simulated-pepper-password@", "refused the login of user 'intruder'")])
def test_a_refused_login_is_one_clear_error_at_once_and_never_repeated(pepper29, run, login, match):
    r = NaoqiRobot(pepper29.url.replace("tcps://", f"tcps://{login}"), attempts=5, backoff=0.5)
    t0 = time.monotonic()
    with pytest.raises(RobotLoginError, match=match) as refused:
        run(r.connect())
    run(r.close())
    assert time.monotonic() - t0 < 0.5  # no backoff: a wrong password stays wrong
    assert "wrong-password" not in str(refused.value) and pepper29.refused_logins == 1
    assert pepper29.calls == []


def test_plain_tcp_to_a_naoqi_2_9_port_fails_with_a_hint(pepper29, run):
    r = NaoqiRobot(pepper29.url.replace("tcps://", "tcp://"), attempts=1)
    with pytest.raises(RobotConnectionError, match="accepts only tcps://nao:PASSWORD@HOST:9503"):
        run(r.connect())
    run(r.close())


def test_tls_to_a_naoqi_2_5_port_fails_with_a_hint(pepper25, run):
    r = NaoqiRobot(pepper25.url.replace("tcp://", "tcps://nao:x@"), attempts=1)
    with pytest.raises(RobotConnectionError, match="tcp://HOST:9559"):
        run(r.connect())
    run(r.close())


def test_credentials_reach_libqi_but_never_the_logs(pepper29, run, caplog, capfd):
    caplog.set_level(logging.DEBUG)
    user, password = pepper29.credentials
    r = NaoqiRobot(pepper29.url, user=user, token=password, attempts=1)
    try:
        run(r.connect())
        run(r.say("hello"))
    finally:
        run(r.close())
    assert r.link._auth.created >= 1 and pepper29.refused_logins == 0  # libqi asked, the robot accepted
    captured = capfd.readouterr()
    assert password not in caplog.text and password not in captured.out + captured.err
    assert password not in repr(r) and password not in repr(r.link) and password not in repr(r.link._auth)
    assert "connected to robot" in caplog.text


def test_credentials_from_url_userinfo_are_stripped_and_used(pepper29, run, caplog):
    caplog.set_level(logging.DEBUG)
    r = NaoqiRobot(pepper29.login_url, attempts=1)
    try:
        run(r.connect())
    finally:
        run(r.close())
    assert r.url == pepper29.url and pepper29.credentials[1] not in caplog.text


def test_credentials_from_environment(pepper29, run, monkeypatch):
    monkeypatch.setenv("NAOQI_USER", pepper29.credentials[0])
    monkeypatch.setenv("NAOQI_TOKEN", pepper29.credentials[1])
    say_over(run, pepper29.url, "from the environment")
    assert said(pepper29) == [("from the environment",)]


def test_no_credentials_means_no_authenticator(pepper25, monkeypatch):
    monkeypatch.delenv("NAOQI_USER", raising=False)
    monkeypatch.delenv("NAOQI_TOKEN", raising=False)
    assert NaoqiRobot(pepper25.url).link._auth is None


def test_the_certificate_fingerprint_is_the_robots(pepper29):
    assert certificate_fingerprint(pepper29.url) == pepper29.certificate_sha256


@pytest.mark.parametrize("url, expected", [
    ("10.0.0.5", ("tcp://10.0.0.5:9559", None, None)),
    ("tcps://nao:p%40ss@pepper.local", ("tcps://pepper.local:9503", "nao", "p@ss")),
    ("tcp://127.0.0.1:1234", ("tcp://127.0.0.1:1234", None, None)),
])
def test_split_url(url, expected):
    assert split_url(url) == expected


@pytest.mark.parametrize("url", ["http://pepper:80", "tcp://:9559", "tcp://host:99999", "",
                                 "tcps://nao:secret@host:9503/path", "tcp://host:9559?x=1"])
def test_malformed_url_is_refused_without_leaking(url):
    with pytest.raises(ValueError, match="robot url") as refused:
        NaoqiRobot(url)
    assert "secret" not in str(refused.value)
    assert "secret" not in redact_url("tcp://nao:secret@host:9559")


# -- connection loss ---------------------------------------------------------------------------------


def test_connect_gives_up_after_bounded_attempts_with_backoff(run):
    r = NaoqiRobot(f"tcp://127.0.0.1:{free_port()}", attempts=3, backoff=0.1, max_backoff=0.15)
    t0 = time.monotonic()
    with pytest.raises(RobotConnectionError, match="3 attempts"):
        run(r.connect())
    assert time.monotonic() - t0 >= 0.1 + 0.15 - 0.02
    run(r.close())


class Restartable:
    """A simulated Pepper that can be 'rebooted' on the same port, and a robot talking to it."""

    def __init__(self, run: Runner, **sim_options: Any) -> None:
        self.run, self.options = run, sim_options
        self.first = SimulatedPepper(**sim_options).start()
        self.second: SimulatedPepper | None = None
        self.robot = NaoqiRobot(self.first.login_url, attempts=5, backoff=0.05)
        run(self.robot.connect())

    def restart(self) -> SimulatedPepper:
        self.first.stop()
        options = {k: v for k, v in self.options.items() if k == "naoqi_version"}
        self.second = SimulatedPepper(self.first.port, **options).start()
        return self.second

    def close(self) -> None:
        self.run(self.robot.close())
        for sim in (self.first, self.second):
            if sim is not None:
                sim.stop()


@pytest.fixture
def restartable(run: Runner) -> Iterator[Callable[..., Restartable]]:
    made: list[Restartable] = []

    def make(**sim_options: Any) -> Restartable:
        made.append(Restartable(run, **sim_options))
        return made[-1]
    yield make
    for r in made:
        r.close()


def said(sim: SimulatedPepper) -> list[tuple[Any, ...]]:
    return [c.args for c in sim.calls_to("ALTextToSpeech", "say")]


@pytest.mark.parametrize("version", PROFILES)
def test_restart_on_same_port_next_call_succeeds_and_nothing_is_repeated(restartable, run, version):
    rig = restartable(naoqi_version=version)
    touched: list[str] = []
    rig.robot.on_touch(touched.append)
    run(rig.robot.say("one"))
    run(rig.robot.get_frame())
    second = rig.restart()
    run(rig.robot.say("two"))
    assert run(rig.robot.get_frame()).shape == (FRAME_HEIGHT, FRAME_WIDTH, 3)
    second.touch_head()
    assert run.until(lambda: touched == ["FrontTactilTouched"])
    assert said(rig.first) == [("one",)] and said(second) == [("two",)]


def test_speech_cut_by_a_drop_is_not_said_again(restartable, run):
    rig = restartable(speech_seconds=2.0)

    async def say_and_drop() -> None:
        task = asyncio.ensure_future(rig.robot.say("long sentence"))
        while not said(rig.first):
            await asyncio.sleep(0.01)
        rig.restart()
        await task

    with pytest.raises(RobotConnectionError, match="not repeated"):
        run(say_and_drop())
    run(rig.robot.say("next"))
    assert said(rig.first) == [("long sentence",)] and said(rig.second) == [("next",)]


def test_prepared_settings_are_reapplied_after_reconnect(restartable, run):
    rig = restartable()
    run(rig.robot.prepare())
    second = rig.restart()  # a rebooted robot: awareness back on, Autonomous Life solitary
    run(rig.robot.say("still here"))
    assert not second.awareness_enabled and second.life_state == "disabled" and not second.head_moving()
    run(rig.robot.restore())
    assert second.awareness_enabled and second.life_state == "solitary" and second.refusals == []


def test_the_tablet_page_is_shown_again_after_reconnect(restartable, run):
    rig = restartable()
    run(rig.robot.show_tablet("http://127.0.0.1:8080/"))
    second = rig.restart()  # a rebooted robot shows nothing on its tablet
    run(rig.robot.say("back"))
    assert [c.args for c in second.calls_to("ALTabletService", "showWebview")] == [("http://127.0.0.1:8080/",)]


def test_a_hidden_tablet_page_is_not_shown_again_after_reconnect(restartable, run):
    rig = restartable()
    run(rig.robot.show_tablet("http://127.0.0.1:8080/"))
    run(rig.robot.hide_tablet())
    second = rig.restart()
    run(rig.robot.say("back"))
    assert second.calls_to("ALTabletService", "showWebview") == []


# -- gesture validation -----------------------------------------------------------------------------


@pytest.mark.parametrize("spec, match", [
    ({"names": ["RShoulderPitch"], "angles": [[0.1, 0.2]], "times": [[1.0]]}, "1 times"),
    ({"names": ["RShoulderPitch"], "angles": [[0.1, 0.2]], "times": [[1.0, 1.0]]}, "strictly increasing"),
    ({"names": ["LElbowRoll"], "angles": [[0.5]], "times": [[1.0]]}, "outside"),
    ({"names": ["RHand", "RHand"], "angles": [[0.5], [0.5]], "times": [[1.0], [1.0]]}, "repeat"),
    ({"names": ["RHand"], "angles": [[float("nan")]], "times": [[1.0]]}, "finite"),
    ({"names": ["RHand"], "angles": [[0.5]]}, "missing"),
    ({"animation": "animations/Stand/Gestures/Hey_1", "names": ["RHand"]}, "combined"),
])
def test_bad_gesture_is_refused_with_a_reason(spec, match):
    with pytest.raises(GestureError, match=match):
        validate_gesture(spec)


def test_fake_robot_records_calls_in_order(run):
    fake = FakeRobot(frame_source=lambda: None)
    run(fake.connect())
    run(fake.say("a"))
    assert run(fake.get_frame()) is None
    run(fake.close())
    assert fake.methods() == ["say", "get_frame"]
    with pytest.raises(Exception, match="closed"):
        run(fake.say("b"))
