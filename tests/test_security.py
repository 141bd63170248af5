"""Security: the loopback-only default, and the documented robot-network configuration in deploy/.

The deploy/*.json5 files are the tested ones: each test copies them into tmp_path with the
certificate paths of a throw-away PKI (made here with the ``openssl`` CLI) and a loopback
endpoint, loads them with ``load_config`` and opens real zenoh sessions. The router is the
zenoh library in router mode (what ``zenohd -c deploy/router.json5`` runs), on 127.0.0.1 only.
"""
from __future__ import annotations

import io
import ipaddress
import json
import re
import shutil
import socket
import subprocess
import time
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from adapters.bus import Bus
from adapters.memory_bus import InMemoryBus
from adapters.tablet import TabletServer
from adapters.zenoh_bus import ZenohBus
from adapters.zenoh_config import (
    bound_locators,
    default_config,
    exposure,
    load_config,
    one_line_error,
)
from gwr.messages import key
from gwr.service import FeedbackService
from gwr.store import save_profile
from gwr.subnode import SubnodeGWR
from sim.dataset import generate

ROOT = Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"
ROBOT = "pepper1"  # the robot the deploy/ files grant rights for
DEADLINE_S = 5.0  # upper bound of a wait that should succeed; returns as soon as it does
QUIET_S = 0.5  # how long a put that must NOT arrive is given to arrive anyway

# ---- a throw-away PKI ------------------------------------------------------------------------
def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def _make_ca(folder: Path, name: str) -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", f"{name}-key.pem", "-out", f"{name}.pem", "-days", "2", "-subj", f"/CN={name}",
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=folder)


def _make_cert(folder: Path, name: str, common_name: str, san: str, *, ca: str = "ca") -> None:
    """``name.pem`` / ``name-key.pem`` for ``common_name``, signed by ``ca``."""
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", f"{name}-key.pem", "-out", f"{name}.csr", "-subj", f"/CN={common_name}", cwd=folder)
    (folder / f"{name}.ext").write_text(
        f"basicConstraints=CA:FALSE\nsubjectAltName={san}\nextendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}-key.pem",
             "-set_serial", str(time.time_ns() % 2**62), "-out", f"{name}.pem", "-days", "2",
             "-extfile", f"{name}.ext", cwd=folder)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CA with the router's and the clients' certificates (file names as deploy/ expects them),
    plus, in ``rogue/``, another CA with its own certificates of the same names."""
    if shutil.which("openssl") is None:
        pytest.skip("the TLS tests make their certificates with the openssl CLI")
    folder = tmp_path_factory.mktemp("pki")
    rogue = folder / "rogue"
    rogue.mkdir()
    for where in (folder, rogue):
        _make_ca(where, "ca")
        _make_cert(where, "router", "coach-router", "DNS:localhost,IP:127.0.0.1")
        for role in ("service", f"controller-{ROBOT}", f"camera-{ROBOT}", "camera-pepper2"):
            _make_cert(where, role, f"coach-{role}", f"DNS:coach-{role}")
    # The right CA, but a router certificate for another name than the one connected to.
    _make_cert(folder, "router-elsewhere", "coach-router", "DNS:router.elsewhere")
    return folder


# ---- the deploy/ files, placed on loopback ---------------------------------------------------
def deployed(name: str, certs: Path, into: Path, port: int = 0,
             swap: dict[str, str] | None = None, *, loopback: bool = True) -> zenoh.Config:
    """deploy/<name>.json5 loaded by ``load_config``, with ``certs`` for /etc/coach/tls/, loopback
    endpoints (the router on an ephemeral port, clients to ``localhost:port``) and the certificate
    file names in ``swap`` replaced (a client presenting another certificate)."""
    text = (DEPLOY / f"{name}.json5").read_text(encoding="utf-8")
    endpoints = (("tls/0.0.0.0:7447", "tls/127.0.0.1:0"), ("tls/router.lab:7447", f"tls/localhost:{port}"))
    for example, here in (*(endpoints if loopback else ()), *(swap or {}).items(), ("/etc/coach/tls/", f"{certs}/")):
        text = text.replace(example, here)
    path = into / f"{name}.json5"
    path.write_text(text, encoding="utf-8")
    config = load_config(path)
    left = ("/etc/coach", "0.0.0.0", "router.lab") if loopback else ("/etc/coach",)
    assert not any(example in str(config) for example in left), name
    return config


@pytest.fixture
def router(pki: Path, tmp_path: Path) -> Iterator[tuple[zenoh.Session, int]]:
    """deploy/router.json5 on tls/127.0.0.1:<ephemeral>; yields the session and its port."""
    config = deployed("router", pki, tmp_path)
    config.insert_json5("adminspace/enabled", "true")  # test only: to read the ephemeral port back
    session = zenoh.open(config)
    try:
        (locator,) = bound_locators(session)
        assert locator.startswith("tls/127.0.0.1:"), locator
        yield session, int(locator.rsplit(":", 1)[1])
    finally:
        session.close()


@pytest.fixture
def clients() -> Iterator[Callable[[zenoh.Config], ZenohBus]]:
    """Open ZenohBus clients; all closed at teardown."""
    opened: list[ZenohBus] = []

    def open_bus(config: zenoh.Config) -> ZenohBus:
        opened.append(ZenohBus(config))
        return opened[-1]
    yield open_bus
    for bus in reversed(opened):
        bus.close()


def wait_for(condition: Callable[[], bool], timeout: float = DEADLINE_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def deliver(sender: Bus, key_: str, received: list, payload: dict) -> bool:
    """Put ``payload`` until a copy arrives in ``received`` (declarations propagate asynchronously)."""
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        sender.publish(key_, payload)
        if wait_for(lambda: payload in [p for _k, p in received], 0.05):
            return True
    return False


# ---- the loopback-only default ---------------------------------------------------------------
def _host(endpoint: str) -> str:
    """The host of ``proto/host:port[#...]``: ``127.0.0.1`` or ``[::1]``."""
    address = endpoint.split("/", 1)[1].split("#", 1)[0]
    return address.rsplit(":", 1)[0]


def test_default_config_listens_and_connects_on_loopback_only_without_multicast() -> None:
    config = json.loads(str(default_config(connect=["tcp/127.0.0.1:7447", "tcp/[::1]:7447"])))
    listen, connect = config["listen"]["endpoints"], config["connect"]["endpoints"]
    assert listen and connect
    assert all(_host(e) in ("127.0.0.1", "[::1]") for e in (*listen, *connect)), (listen, connect)
    assert config["scouting"]["multicast"]["enabled"] is False
    assert config["mode"] == "peer"


def test_a_default_session_is_bound_to_loopback_only() -> None:
    """Read back what the session actually bound (no traffic leaves the machine)."""
    session = zenoh.open(default_config())
    try:
        locators = bound_locators(session)
    finally:
        session.close()
    assert locators and all(_host(loc) == "127.0.0.1" for loc in locators), locators
    assert all(not loc.endswith(":0") for loc in locators), locators


def test_zenoh_defaults_and_a_plain_listener_on_the_network_are_reported_as_exposed() -> None:
    assert exposure(default_config()) == []
    assert len(exposure(zenoh.Config())) == 3  # zenoh's own defaults: tcp/[::], no ACL, multicast
    (plain, no_acl) = exposure(default_config(listen=["tcp/0.0.0.0:7447"]))
    assert "tcp/0.0.0.0:7447" in plain and "access control" in no_acl


@pytest.mark.parametrize("name", ["router", "service", "controller", "camera"])
def test_the_deploy_files_as_written_are_not_exposed(pki: Path, tmp_path: Path, name: str) -> None:
    config = deployed(name, pki, tmp_path, loopback=False)
    assert exposure(config) == []
    if name == "router":  # the check is about the real listener, not a loopback stand-in
        assert json.loads(config.get_json("listen/endpoints")) == ["tls/0.0.0.0:7447"]
    else:
        assert json.loads(config.get_json("mode")) == "client"


def test_a_missing_certificate_is_a_one_line_error_naming_the_field(pki: Path, tmp_path: Path) -> None:
    with pytest.raises(OSError) as info:
        deployed("camera", pki, tmp_path, 7447, swap={f"tls/camera-{ROBOT}-key": "tls/nothing-key"})
    message = str(info.value)
    assert "camera.json5: transport/link/tls/connect_private_key: cannot read " in message
    assert "nothing-key.pem" in message and "\n" not in message


def test_a_failed_open_is_one_line_without_rust_locations() -> None:
    config = default_config(listen=[], connect=["tcp/127.0.0.1:9"])
    config.insert_json5("mode", '"client"')
    with pytest.raises(zenoh.ZError) as info:
        zenoh.open(config).close()
    assert ".rs:" in str(info.value)  # what zenoh says ...
    message = one_line_error(info.value)  # ... and what a user is shown
    assert "Unable to connect" in message and ".rs:" not in message and "\n" not in message


def test_every_json5_block_of_the_deployment_guide_is_a_deploy_file_verbatim() -> None:
    guide = (ROOT / "docs" / "deployment.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```json5\n(.*?)\n```", guide, flags=re.S)
    files = {path.read_text(encoding="utf-8").rstrip("\n") for path in DEPLOY.glob("*.json5")}
    assert blocks and all(block in files for block in blocks)


# ---- TLS ----------------------------------------------------------------------------------------
def test_service_and_controller_exchange_a_put_and_a_query_over_mutual_tls(
        router: tuple[zenoh.Session, int], pki: Path, tmp_path: Path,
        clients: Callable[[zenoh.Config], ZenohBus]) -> None:
    _session, port = router
    service = clients(deployed("service", pki, tmp_path, port))
    controller = clients(deployed("controller", pki, tmp_path, port))
    feedback: list = []
    controller.subscribe(key(ROBOT, "feedback"), lambda k, p: feedback.append((k, p)))
    service.declare_queryable(key(ROBOT, "control"), lambda _k, request: {"ok": True, "echo": request["cmd"]})
    assert deliver(service, key(ROBOT, "feedback"), feedback, {"seq": 1})
    deadline = time.monotonic() + DEADLINE_S
    replies: list = []
    while not replies and time.monotonic() < deadline:
        replies = controller.query_sync(key(ROBOT, "control"), {"cmd": "stop"}, timeout=0.5)
    assert replies == [{"ok": True, "echo": "stop"}]


@pytest.mark.parametrize("what, tls", [
    ("no CA: the router is not trusted", {"root_ca_certificate": None}),
    ("no client certificate", {"connect_certificate": None, "connect_private_key": None}),
    ("a client certificate from another CA", {"connect_certificate": "rogue/camera-pepper1.pem",
                                              "connect_private_key": "rogue/camera-pepper1-key.pem"}),
    ("trusting only another CA", {"root_ca_certificate": "rogue/ca.pem"}),
])
def test_a_client_without_the_right_certificates_cannot_connect(
        router: tuple[zenoh.Session, int], pki: Path, tmp_path: Path, what: str, tls: dict) -> None:
    _session, port = router
    config = deployed("camera", pki, tmp_path, port)
    for field, value in tls.items():
        config.insert_json5(f"transport/link/tls/{field}",
                            json.dumps(None if value is None else str(pki / value)))
    with pytest.raises(zenoh.ZError, match="[Uu]nable to connect"):
        zenoh.open(config).close()


def test_a_router_certificate_for_another_name_is_refused(pki: Path, tmp_path: Path) -> None:
    """verify_name_on_connect: the router's certificate must name the host connected to."""
    config = deployed("router", pki, tmp_path, swap={"tls/router": "tls/router-elsewhere"})
    config.insert_json5("adminspace/enabled", "true")
    session = zenoh.open(config)
    try:
        port = int(bound_locators(session)[0].rsplit(":", 1)[1])
        with pytest.raises(zenoh.ZError, match="[Uu]nable to connect"):
            zenoh.open(deployed("camera", pki, tmp_path, port)).close()
        unchecked = deployed("camera", pki, tmp_path, port)
        unchecked.insert_json5("transport/link/tls/verify_name_on_connect", "false")
        zenoh.open(unchecked).close()  # the name was the only thing wrong
    finally:
        session.close()


# ---- access control ---------------------------------------------------------------------------
def test_a_camera_may_publish_poses_of_its_robot_only(
        router: tuple[zenoh.Session, int], pki: Path, tmp_path: Path,
        clients: Callable[[zenoh.Config], ZenohBus]) -> None:
    _session, port = router
    service = clients(deployed("service", pki, tmp_path, port))
    controller = clients(deployed("controller", pki, tmp_path, port))
    camera = clients(deployed("camera", pki, tmp_path, port))
    poses: list = []
    heard: list = []  # what the controller hears on feedback and events
    service.subscribe("coach/*/pose", lambda k, p: poses.append((k, p)))
    for kind in ("feedback", "events"):
        controller.subscribe(key(ROBOT, kind), lambda k, p: heard.append((k, p)))
    assert deliver(camera, key(ROBOT, "pose"), poses, {"seq": 1, "from": "camera"})
    assert deliver(service, key(ROBOT, "feedback"), heard, {"seq": 1, "from": "service"})
    assert deliver(service, key(ROBOT, "events"), heard, {"event": "rep_done", "from": "service"})
    for kind in ("feedback", "events"):
        camera.publish(key(ROBOT, kind), {"forged": kind})
    camera.publish(key("pepper2", "pose"), {"forged": "pose of another robot"})
    time.sleep(QUIET_S)
    assert not [p for _k, p in heard if "forged" in p], heard
    assert not [p for _k, p in poses if "forged" in p], poses


def test_only_the_service_certificate_may_announce_the_service(
        router: tuple[zenoh.Session, int], pki: Path, tmp_path: Path,
        clients: Callable[[zenoh.Config], ZenohBus]) -> None:
    """A forged liveliness token would make a controller believe a service is up."""
    _session, port = router
    controller = clients(deployed("controller", pki, tmp_path, port))
    camera = clients(deployed("camera", pki, tmp_path, port))
    seen: list = []
    controller.watch_liveliness(key(ROBOT, "service"), lambda k, alive: seen.append((k, alive)))
    camera.declare_token(key(ROBOT, "service"))
    time.sleep(QUIET_S)
    assert seen == []
    service = clients(deployed("service", pki, tmp_path, port))
    service.declare_token(key(ROBOT, "service"))
    assert wait_for(lambda: (key(ROBOT, "service"), True) in seen), seen


def test_a_certificate_of_the_ca_with_an_unlisted_name_can_do_nothing(
        router: tuple[zenoh.Session, int], pki: Path, tmp_path: Path,
        clients: Callable[[zenoh.Config], ZenohBus]) -> None:
    """default_permission "deny": connecting is not enough, the CN must be granted rights."""
    _session, port = router
    service = clients(deployed("service", pki, tmp_path, port))
    controller = clients(deployed("controller", pki, tmp_path, port))
    stranger = clients(deployed("camera", pki, tmp_path, port, swap={
        f"tls/camera-{ROBOT}": "tls/camera-pepper2"}))
    poses: list = []
    service.subscribe("coach/*/pose", lambda k, p: poses.append((k, p)))
    assert deliver(controller, key(ROBOT, "pose"), poses, {"seq": 1, "from": "controller"})
    for robot in (ROBOT, "pepper2"):
        stranger.publish(key(robot, "pose"), {"forged": robot})
    heard: list = []
    stranger.subscribe("coach/**", lambda k, p: heard.append((k, p)))
    time.sleep(QUIET_S)
    controller.publish(key(ROBOT, "pose"), {"seq": 2, "from": "controller"})
    service.publish(key(ROBOT, "feedback"), {"seq": 2, "from": "service"})
    assert wait_for(lambda: {"seq": 2, "from": "controller"} in [p for _k, p in poses])
    time.sleep(QUIET_S)
    assert not [p for _k, p in poses if "forged" in p], poses
    assert heard == []  # its subscription was refused, so nothing is delivered to it


# ---- what is actually bound: the kernel's socket table -----------------------------------------
def listening_hosts(port: int) -> set[str]:
    """Local addresses of TCP sockets listening on ``port``, from /proc/net/tcp{,6} (Linux)."""
    hosts: set[str] = set()
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, _remote, state = line.split()[1:4]
            address, port_hex = local.split(":")
            if state != "0A" or int(port_hex, 16) != port:  # 0A: LISTEN
                continue
            raw = bytes.fromhex(address)
            words = b"".join(raw[i:i + 4][::-1] for i in range(0, width // 2, 4))  # per-word byte order
            hosts.add(str(ipaddress.ip_address(words)))
    return hosts


needs_proc = pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads Linux's /proc/net/tcp")


@needs_proc
def test_the_socket_table_reader_sees_a_listener_on_any_address() -> None:
    """The reader below would report a wildcard bind (the check is able to fail)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("0.0.0.0", 0))
        sock.listen(1)
        assert listening_hosts(sock.getsockname()[1]) == {"0.0.0.0"}


@needs_proc
def test_a_default_bus_listens_on_loopback_only() -> None:
    bus = ZenohBus()
    try:
        ports = {int(loc.rsplit(":", 1)[1]) for loc in bus.locators()}
        hosts = set().union(*(listening_hosts(port) for port in ports))
    finally:
        bus.close()
    assert hosts == {"127.0.0.1"}, hosts


@needs_proc
def test_the_tablet_server_listens_on_loopback_only_by_default() -> None:
    with TabletServer() as tablet:
        assert listening_hosts(tablet.port) == {"127.0.0.1"}


# ---- user ids name files only once validated -----------------------------------------------------
@pytest.fixture(scope="module")
def tiny_model() -> SubnodeGWR:
    return SubnodeGWR(random_state=0).fit(generate("01", "correct"))


def _tree(folder: Path) -> set[Path]:
    return {p.relative_to(folder) for p in folder.rglob("*")}


@pytest.mark.parametrize("user", ["../../etc/x", "..", "a/../../x", "/etc/passwd", ".hidden", "x\x00y",
                                  "..\\..\\x", "a" * 65])
def test_enrolling_a_user_id_that_is_a_path_writes_nothing(tiny_model: SubnodeGWR, tmp_path: Path,
                                                            user: str) -> None:
    data_dir = tmp_path / "deep" / "data"  # deep: a profile path escaping it still lands in tmp_path
    data_dir.mkdir(parents=True)
    before = _tree(tmp_path)
    bus = InMemoryBus()
    service = FeedbackService(bus, tiny_model, [ROBOT], data_dir=data_dir, threaded=False).start()
    try:
        (refused,) = bus.query_sync(key(ROBOT, "control"), {"cmd": "enroll", "user": user}, 2.0)
        (accepted,) = bus.query_sync(key(ROBOT, "control"), {"cmd": "enroll", "user": "alice"}, 2.0)
    finally:
        service.close()
        bus.close()
    assert refused["ok"] is False and "user" in refused["error"], refused
    assert accepted["ok"] is True, accepted  # the same request with a plain id is served
    written = _tree(tmp_path) - before
    assert all(data_dir in (tmp_path / p).parents for p in written), written
    assert {p.name for p in written if (tmp_path / p).is_file()} <= {"alice.npz"}, written


@pytest.mark.parametrize("user", ["../x", "a/b", ".x", ""])
def test_a_profile_is_never_saved_under_a_user_id_that_is_a_path(tmp_path: Path, user: str) -> None:
    with pytest.raises(ValueError, match="user id"):
        save_profile(tmp_path / "p.npz", user, [])
    assert _tree(tmp_path) == set()


# ---- no code execution on loaded data ---------------------------------------------------------------
# Every file the project loads, made so that loading it unsafely (unpickling, a YAML loader that
# builds objects) would create a marker file: each is refused in one line, and nothing ran.


class _Touch:
    """Unpickled, it creates ``marker`` (what a malicious file would do instead)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return (Path.touch, (self.marker,))


def _with_pickled_member(path: Path, member: str, marker: Path) -> None:
    """Replace (or add) the ``.npy`` member ``member`` of an npz by an object array that runs code
    when unpickled."""
    buf = io.BytesIO()
    np.save(buf, np.array([_Touch(marker)], dtype=object), allow_pickle=True)
    kept = {}
    with zipfile.ZipFile(path) as zf:
        kept = {name: zf.read(name) for name in zf.namelist() if name != member}
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in kept.items():
            zf.writestr(name, data)
        zf.writestr(member, buf.getvalue())


def test_the_marker_pickle_would_run_code_if_unpickled(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    pickle_bytes = io.BytesIO()
    np.save(pickle_bytes, np.array([_Touch(marker)], dtype=object), allow_pickle=True)
    pickle_bytes.seek(0)
    np.load(pickle_bytes, allow_pickle=True)  # the unsafe way, once, to show what is at stake
    assert marker.exists()


def _model_file(tmp_path: Path, tiny_model: SubnodeGWR) -> Path:
    from gwr.store import save_model
    return save_model(tiny_model, tmp_path / "model.npz")


@pytest.mark.parametrize("member", ["weights.npy", "extra.npy"])
def test_a_model_file_that_would_run_code_is_refused_and_nothing_runs(tmp_path: Path, tiny_model: SubnodeGWR,
                                                                       member: str) -> None:
    from gwr.store import StoreError, load_model
    path, marker = _model_file(tmp_path, tiny_model), tmp_path / "ran"
    _with_pickled_member(path, member, marker)
    with pytest.raises(StoreError, match=str(path)):
        load_model(path)
    assert not marker.exists()


def test_a_profile_that_would_run_code_is_refused_and_nothing_runs(tmp_path: Path, tiny_model: SubnodeGWR) -> None:
    from gwr.store import StoreError, load_profile, profile_subnodes
    model = SubnodeGWR(random_state=0).fit(generate("01", "correct"))
    model.learn_user("alice", generate("04", "correct"), force=True)
    path = save_profile(tmp_path / "alice.npz", "alice", profile_subnodes(model, "alice"), [])
    marker = tmp_path / "ran"
    with zipfile.ZipFile(path) as zf:
        first = next(n for n in zf.namelist() if n.endswith(".npy") and n != "__meta__.npy")
    _with_pickled_member(path, first, marker)
    with pytest.raises(StoreError, match=str(path)):
        load_profile(path)
    assert not marker.exists()


def test_a_model_given_to_a_command_that_would_run_code_is_one_line_and_exit_2(
        tmp_path: Path, tiny_model: SubnodeGWR, capsys: pytest.CaptureFixture[str]) -> None:
    from controller.cli import main
    path, marker = _model_file(tmp_path, tiny_model), tmp_path / "ran"
    _with_pickled_member(path, "weights.npy", marker)
    assert main(["model", "info", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and not marker.exists()


_YAML_THAT_RUNS = "!!python/object/apply:pathlib.Path.touch [{marker}]\n"


def test_a_behaviour_file_that_would_run_code_is_a_problem_and_nothing_runs(tmp_path: Path) -> None:
    from behaviours.loader import check_behaviour
    marker = tmp_path / "ran"
    path = tmp_path / "evil.yaml"
    path.write_text("name: evil\ninitial: " + _YAML_THAT_RUNS.format(marker=json.dumps(str(marker))))
    behaviour, problems = check_behaviour(path)
    assert behaviour is None and len(problems) == 1 and str(problems[0]).startswith(f"{path}:")
    assert not marker.exists()


def test_a_scenario_that_would_run_code_is_one_line_and_nothing_runs(tmp_path: Path) -> None:
    from sim.scenario import load_scenario
    marker = tmp_path / "ran"
    path = tmp_path / "evil.yaml"
    path.write_text("user: " + _YAML_THAT_RUNS.format(marker=json.dumps(str(marker))))
    with pytest.raises(ValueError, match=str(path)) as info:
        load_scenario(path)
    assert "\n" not in str(info.value) and not marker.exists()
