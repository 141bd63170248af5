"""Bad input at the robot's edge: robot URLs, ``--tablet-host``, for ``coach run`` and ``coach doctor``.

Every refusal is one line naming what is wrong (credentials redacted) and exit status 2, decided
before anything listens or subscribes. The addresses used for a robot "on the network" are from
TEST-NET-1 (192.0.2.0/24, RFC 5737): nothing is ever sent to them (choosing a route is a UDP
``connect``, which sends no packet, and the refusals come before any connection).
"""
from __future__ import annotations

import socket
from pathlib import Path

import pytest

from adapters.netaddr import is_local, local_addresses, route_to, tablet_host
from controller.cli import main
from sim.pepper import SimulatedPepper

POSES = Path(__file__).resolve().parents[1] / "examples" / "reference"
ROBOT_ON_THE_NETWORK = "192.0.2.10"
NOT_HERE = "192.0.2.55"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_a_robot_on_loopback_gets_the_page_on_loopback():
    assert tablet_host("127.0.0.1") == "127.0.0.1"
    assert tablet_host("localhost") == "127.0.0.1"
    assert tablet_host("127.0.0.1", "127.0.0.1") == "127.0.0.1"


def test_the_address_facing_a_robot_is_one_of_this_machines():
    assert route_to("127.0.0.1") == "127.0.0.1"
    assert "127.0.0.1" in local_addresses() and is_local("127.0.0.1") and not is_local(NOT_HERE)


@pytest.mark.parametrize("wildcard", ["0.0.0.0", "::"])
def test_a_wildcard_tablet_host_is_refused_with_the_addresses_to_use(wildcard):
    with pytest.raises(ValueError, match=rf"--tablet-host {wildcard}: .*not a wildcard.*127\.0\.0\.1"):
        tablet_host("127.0.0.1", wildcard)


@pytest.mark.parametrize("loopback", ["127.0.0.1", "::1", "127.0.0.2"])
def test_loopback_is_refused_for_a_robot_that_is_another_machine(loopback):
    with pytest.raises(ValueError, match=rf"--tablet-host {loopback}: the robot at {ROBOT_ON_THE_NETWORK} is "
                                         r"another machine.*leave --tablet-host out"):
        tablet_host(ROBOT_ON_THE_NETWORK, loopback)


def test_a_tablet_host_that_is_not_this_machine_is_refused_with_the_ones_it_could_use():
    with pytest.raises(ValueError, match=rf"--tablet-host {NOT_HERE} is not an address of this machine; it could "
                                         r"use: .*127\.0\.0\.1"):
        tablet_host("127.0.0.1", NOT_HERE)


@pytest.mark.parametrize("command", ["run", "doctor"])
@pytest.mark.parametrize("tablet, match", [
    ("127.0.0.1", "is another machine"), (NOT_HERE, "is not an address of this machine"),
    ("0.0.0.0", "not a wildcard")])
def test_the_cli_refuses_a_bad_tablet_host_before_anything_starts(tmp_path: Path, capsys, command, tablet, match):
    args = [command, "--robot", f"tcp://nao:secret@{ROBOT_ON_THE_NETWORK}:9559", "--tablet-host", tablet]
    if command == "run":
        args += ["--pose-source", str(POSES), "--out", str(tmp_path / "out")]
    assert main(args) == 2
    err = one_line_error(capsys)
    assert match in err and "secret" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["run", "doctor"])
@pytest.mark.parametrize("url, match", [
    ("tcp://nao:secret@:9559", "no host"), ("http://nao:secret@pepper:80", "scheme must be tcp or tcps"),
    ("tcps://nao:secret@pepper:99999", "port is not a number"), ("tcps://nao:secret@pepper:9503/x", "no path")])
def test_a_malformed_robot_url_is_one_line_without_the_password(tmp_path: Path, capsys, command, url, match):
    args = [command, "--robot", url]
    if command == "run":
        args += ["--pose-source", str(POSES), "--out", str(tmp_path / "out")]
    assert main(args) == 2
    err = one_line_error(capsys)
    assert match in err and "secret" not in err and err.startswith(f"coach {command}: error: --robot")


@pytest.mark.parametrize("command", ["run", "doctor"])
def test_an_unreachable_robot_is_one_line_naming_the_url(tmp_path: Path, capsys, command):
    port = free_port()
    args = [command, "--robot", f"tcp://nao:secret@127.0.0.1:{port}"]
    if command == "run":
        args += ["--pose-source", str(POSES), "--out", str(tmp_path / "out")]
    assert main(args) == 2
    err = one_line_error(capsys)
    assert f"tcp://127.0.0.1:{port}" in err and "no connection" in err and "secret" not in err


@pytest.mark.parametrize("command", ["run", "doctor"])
def test_a_refused_login_is_one_line_and_leaves_nothing_subscribed(tmp_path: Path, capsys, command):
    with SimulatedPepper(naoqi_version="2.9") as pepper:
        url = pepper.url.replace("tcps://", "tcps://nao:not-the-password@")
        args = [command, "--robot", url]
        if command == "run":
            args += ["--pose-source", str(POSES), "--out", str(tmp_path / "out")]
        assert main(args) == 2
        assert pepper.refused_logins == 1 and pepper.calls == [] and pepper.camera_subscribers == {}
    err = one_line_error(capsys)
    assert "refused the login of user 'nao'" in err and "not-the-password" not in err and pepper.url in err


@pytest.mark.parametrize("resolution", ["hd", "", "5"])
def test_an_unknown_camera_resolution_is_refused(tmp_path: Path, capsys, resolution):
    assert main(["run", "--robot", "tcp://127.0.0.1:9559", "--pose-source", str(POSES),
                 "--camera-resolution", resolution]) == 2
    assert "--camera-resolution" in one_line_error(capsys)
