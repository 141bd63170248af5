"""The message bus: one suite run against InMemoryBus and ZenohBus, plus zenoh-only checks.

Two buses per test "see each other": a shared in-memory hub, or two zenoh sessions in this
process (the first listening on an ephemeral loopback port, the second connecting to it). Zenoh
declarations propagate asynchronously, so tests wait with deadlines instead of sleeping.
"""
from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import pytest
import zenoh

from adapters.bus import Bus, BusClosed
from adapters.memory_bus import InMemoryBus, InMemoryHub
from adapters.zenoh_bus import ZenohBus
from adapters.zenoh_config import default_config, load_config
from gwr.body25 import N_JOINTS
from gwr.messages import ControlRequest, key

POSE = key("r1", "pose")
FEEDBACK = key("r1", "feedback")
CONTROL = key("r1", "control")
SERVICE = key("r1", "service")
DEADLINE_S = 5.0  # generous upper bound; the waits below return as soon as the condition holds


def pose_payload(seq: int) -> dict:
    return {"seq": seq, "stamp": 0.01 * seq, "width": 480, "height": 320,
            "keypoints": [[float(seq), 2.0 * j, 0.9] for j in range(N_JOINTS)]}


def wait_for(condition: Callable[[], bool], timeout: float = DEADLINE_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.002)
    return condition()


async def async_wait_for(condition: Callable[[], bool], timeout: float = DEADLINE_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        await asyncio.sleep(0.002)
    return condition()


def probed(received: list) -> bool:
    return any("probe" in payload for _key, payload in received)


def route(sender: Bus, key_: str, received: list) -> None:
    """Put probes until one reaches ``received``: the subscriber's declaration has propagated."""
    def probe_arrived() -> bool:
        sender.publish(key_, {"probe": True})
        return probed(received)
    assert wait_for(probe_arrived), f"no route to a subscriber of {key_}"


async def async_route(sender: Bus, key_: str, arrived: Callable[[], bool]) -> None:
    """``route`` for a subscriber whose callbacks run on this loop."""
    deadline = time.monotonic() + DEADLINE_S
    while not arrived():
        assert time.monotonic() < deadline, f"no route to a subscriber of {key_}"
        sender.publish(key_, {"probe": True})
        await asyncio.sleep(0.002)


def real(received: list) -> list:
    return [(k, p) for k, p in received if "probe" not in p]


def raw_put(bus: Bus, key_: str, data: bytes) -> None:
    """Bytes as a foreign publisher puts them, bypassing the bus codec."""
    if isinstance(bus, ZenohBus):
        bus.session.put(key_, data)
    else:
        bus.put_raw(key_, data)


def raw_query(bus: Bus, key_: str, data: bytes) -> list[dict]:
    if isinstance(bus, ZenohBus):
        replies = [r.ok.payload.to_bytes() for r in bus.session.get(key_, payload=data, timeout=2.0) if r.ok]
    else:
        replies = bus.query_raw(key_, data)
    return [json.loads(body) for body in replies]


@pytest.fixture(params=["memory", "zenoh"])
def make_buses(request):
    """``make_buses(n, loop=None)``: n buses that see each other; all closed at teardown."""
    created: list[Bus] = []

    def make(n: int = 2, loop: asyncio.AbstractEventLoop | None = None) -> list[Bus]:
        if request.param == "memory":
            hub = InMemoryHub()
            buses: list[Bus] = [InMemoryBus(loop=loop, hub=hub) for _ in range(n)]
            created.extend(buses)
            return buses
        first = ZenohBus(default_config(), loop=loop)
        created.append(first)
        locators = first.locators()
        for _ in range(n - 1):
            created.append(ZenohBus(default_config(connect=locators), loop=loop))
        return created[-n:]

    yield make
    for bus in created:
        bus.close()


# ---- put / subscribe ---------------------------------------------------------------------------

def test_put_reaches_subscriber_on_other_bus_with_its_key(make_buses):
    publisher, subscriber = make_buses(2)
    received: list = []
    subscriber.subscribe(key("*", "pose"), lambda k, p: received.append((k, p)))
    route(publisher, POSE, received)
    publisher.publish(POSE, pose_payload(7))
    assert wait_for(lambda: real(received))
    assert real(received) == [(POSE, pose_payload(7))]


def test_subscriber_receives_only_keys_matching_its_expression(make_buses):
    publisher, subscriber = make_buses(2)
    received: list = []
    robot_r1 = POSE.rsplit("/", 1)[0] + "/*"  # every kind of robot r1
    subscriber.subscribe(robot_r1, lambda k, p: received.append((k, p)))
    route(publisher, POSE, received)
    publisher.publish(key("r2", "pose"), {"n": 1})
    publisher.publish(key("r1", "events"), {"event": "rep_done"})
    assert wait_for(lambda: real(received))
    time.sleep(0.05)  # a wrongly routed r2 put, sent first, would have arrived by now
    assert real(received) == [(key("r1", "events"), {"event": "rep_done"})]


def test_puts_arrive_complete_and_in_order(make_buses):
    publisher, subscriber = make_buses(2)
    received: list = []
    subscriber.subscribe(POSE, lambda k, p: received.append((k, p)))
    route(publisher, POSE, received)
    for seq in range(300):
        publisher.publish(POSE, {"seq": seq})
    assert wait_for(lambda: len(real(received)) == 300)
    assert [p["seq"] for _k, p in real(received)] == list(range(300))


def test_payloads_that_are_not_json_objects_are_dropped_and_counted(make_buses):
    publisher, subscriber = make_buses(2)
    received: list = []
    subscriber.subscribe(POSE, lambda k, p: received.append((k, p)))
    route(publisher, POSE, received)
    bad = [b"not json", b"[1, 2, 3]", b"\xff\xfe\x00", b'{"x": NaN}', b""]
    for data in bad:
        raw_put(publisher, POSE, data)
    publisher.publish(POSE, {"seq": 1})
    assert wait_for(lambda: real(received))
    assert wait_for(lambda: subscriber.dropped == len(bad))
    assert real(received) == [(POSE, {"seq": 1})]
    assert publisher.dropped == 0


def test_callbacks_run_on_the_loop_thread_when_a_loop_is_given(make_buses):
    async def scenario() -> None:
        publisher, subscriber = make_buses(2, loop=asyncio.get_running_loop())
        threads: set[int] = set()
        received: list = []

        def on_pose(k: str, p: dict) -> None:
            threads.add(threading.get_ident())
            received.append((k, p))

        subscriber.subscribe(POSE, on_pose)
        await async_route(publisher, POSE, lambda: probed(received))
        # Published from a worker thread, so in-memory deliveries also start off the loop.
        await asyncio.to_thread(lambda: [publisher.publish(POSE, {"seq": s}) for s in range(50)])
        assert await async_wait_for(lambda: len(real(received)) == 50)
        assert threads == {threading.get_ident()}

    asyncio.run(scenario())


def test_a_batch_subscriber_keeps_only_the_keys_it_is_asked_to_and_never_decodes_the_others(make_buses):
    """A replica on ``coach/*/pose`` decodes its own robots' poses only: another robot's payload, even
    one that is not JSON, is neither delivered nor counted as dropped."""
    publisher, subscriber = make_buses(2)
    other = key("r2", "pose")
    received: list = []
    asked: list[str] = []

    def keep(k: str) -> bool:
        asked.append(k)
        return k == POSE

    subscriber.subscribe_batch(key("*", "pose"), received.extend, direct=True, keep=keep)
    route(publisher, POSE, received)
    for seq in range(20):
        raw_put(publisher, other, b"not json")
        publisher.publish(other, {"seq": seq})
        publisher.publish(POSE, {"seq": seq})
    assert wait_for(lambda: len(real(received)) == 20)
    assert wait_for(lambda: asked.count(other) == 40)
    assert real(received) == [(POSE, {"seq": s}) for s in range(20)]
    assert subscriber.dropped == 0


def test_batch_subscriber_gets_a_queued_burst_in_order_in_one_or_two_calls(make_buses):
    async def scenario() -> None:
        publisher, subscriber = make_buses(2, loop=asyncio.get_running_loop())
        batches: list[list] = []
        subscriber.subscribe_batch(POSE, batches.append)

        def seqs() -> list[int]:
            return [p["seq"] for batch in batches for _k, p in batch if "seq" in p]

        arrived: list = []  # counted on the transport thread, to know when the burst is in
        subscriber.subscribe(POSE, lambda k, p: arrived.append(p), direct=True)
        await async_route(publisher, POSE, lambda: probed([kp for batch in batches for kp in batch]))
        batches.clear()
        for seq in range(500):
            publisher.publish(POSE, {"seq": seq})
        # Keep the loop busy until every message has reached the bus, so they queue up (the
        # batch subscriber's zenoh thread may trail the direct one's by a little).
        assert wait_for(lambda: sum("seq" in p for p in arrived) == 500)
        time.sleep(0.05)
        assert await async_wait_for(lambda: len(seqs()) == 500)
        assert seqs() == list(range(500))
        assert sum(any("seq" in p for _k, p in batch) for batch in batches) <= 2

    asyncio.run(scenario())


def test_a_failing_callback_does_not_stop_later_deliveries(make_buses):
    publisher, subscriber = make_buses(2)
    received: list = []

    def on_pose(k: str, p: dict) -> None:
        received.append((k, p))
        if p.get("seq") == 0:
            raise RuntimeError("callback bug")

    subscriber.subscribe(POSE, on_pose)
    route(publisher, POSE, received)
    for seq in range(3):
        publisher.publish(POSE, {"seq": seq})
    assert wait_for(lambda: len(real(received)) == 3)


def test_closed_subscription_gets_no_more_callbacks(make_buses):
    publisher, subscriber = make_buses(2)
    received: list = []
    subscription = subscriber.subscribe(POSE, lambda k, p: received.append((k, p)))
    route(publisher, POSE, received)
    subscription.close()
    subscription.close()
    count = len(received)
    publisher.publish(POSE, {"seq": 1})
    time.sleep(0.05)
    assert len(received) == count
    assert subscription.closed


def test_publish_refuses_payloads_that_are_not_json_and_wildcard_keys(make_buses):
    (bus,) = make_buses(1)
    with pytest.raises(ValueError, match="not JSON-ready"):
        bus.publish(POSE, {"t": object()})
    with pytest.raises(ValueError, match="not JSON-ready"):
        bus.publish(POSE, {"x": float("nan")})
    with pytest.raises(ValueError, match="wildcard"):
        bus.publish(key("*", "pose"), {})
    with pytest.raises(ValueError, match="invalid key expression"):
        bus.publish("coach//pose", {})


# ---- queryable / query -------------------------------------------------------------------------

def serve_echo(bus: Bus, calls: list) -> None:
    def handler(k: str, request: dict) -> dict:
        calls.append((k, request, threading.get_ident()))
        return {"ok": True, "cmd": request.get("cmd")}
    bus.declare_queryable(CONTROL, handler)


def test_query_gets_the_handler_reply(make_buses):
    service, client = make_buses(2)
    calls: list = []
    serve_echo(service, calls)
    assert wait_for(lambda: client.query_sync(CONTROL, {"cmd": "probe"}) != [])
    replies = client.query_sync(CONTROL, {"cmd": "start", "user": "ann"})
    assert replies == [{"ok": True, "cmd": "start"}]
    assert calls[-1][:2] == (CONTROL, {"cmd": "start", "user": "ann"})


def test_wildcard_query_reaches_every_robot_queryable(make_buses):
    service, client = make_buses(2)
    for robot in ("r1", "r2"):
        service.declare_queryable(key(robot, "control"), lambda k, r: {"ok": True, "key": k})
    assert wait_for(lambda: len(client.query_sync(key("*", "control"), {})) == 2)
    keys = sorted(reply["key"] for reply in client.query_sync(key("*", "control"), {}))
    assert keys == [key("r1", "control"), key("r2", "control")]


def test_async_query_is_served_by_a_handler_on_the_loop_thread(make_buses):
    async def scenario() -> None:
        service, client = make_buses(2, loop=asyncio.get_running_loop())
        calls: list = []
        serve_echo(service, calls)

        async def answered() -> bool:
            return await client.query(CONTROL, {"cmd": "probe"}, timeout=0.5) != []
        deadline = time.monotonic() + DEADLINE_S
        while not await answered():
            assert time.monotonic() < deadline, "queryable never became reachable"
            await asyncio.sleep(0.005)
        replies = await client.query(CONTROL, {"cmd": "stop"})
        assert replies == [{"ok": True, "cmd": "stop"}]
        assert {thread for _k, _r, thread in calls} == {threading.get_ident()}

    asyncio.run(scenario())


def test_bad_json_request_gets_an_error_reply(make_buses):
    service, client = make_buses(2)
    calls: list = []
    serve_echo(service, calls)
    assert wait_for(lambda: client.query_sync(CONTROL, {}) != [])
    (reply,) = raw_query(client, CONTROL, b"{not json")
    assert reply["ok"] is False and reply["error"].startswith("request:")
    (reply,) = raw_query(client, CONTROL, b'["a list"]')
    assert reply["ok"] is False and "JSON object" in reply["error"]
    assert all(request != ["a list"] for _k, request, _t in calls)


def test_handler_exception_gets_an_error_reply_and_the_queryable_keeps_serving(make_buses):
    service, client = make_buses(2)

    def handler(k: str, request: dict) -> dict:
        if request.get("cmd") == "explode":
            raise RuntimeError("boom")
        return {"ok": True}

    service.declare_queryable(CONTROL, handler)
    assert wait_for(lambda: client.query_sync(CONTROL, {}) != [])
    (reply,) = client.query_sync(CONTROL, {"cmd": "explode"})
    assert reply["ok"] is False and "RuntimeError: boom" in reply["error"]
    assert client.query_sync(CONTROL, {"cmd": "start"}) == [{"ok": True}]


def test_a_request_the_handler_refuses_gets_the_message_error_as_reply(make_buses):
    service, client = make_buses(2)

    def handler(k: str, request: dict) -> dict:
        return {"ok": True, "cmd": ControlRequest.from_dict(request).cmd}

    service.declare_queryable(CONTROL, handler)
    assert wait_for(lambda: client.query_sync(CONTROL, {"cmd": "stop"}) != [])
    (reply,) = client.query_sync(CONTROL, {"cmd": "dance"})
    assert reply == {"ok": False, "error": "cmd: expected one of start, stop, enroll, got 'dance'"}


def test_handler_reply_that_is_not_json_gets_an_error_reply(make_buses):
    service, client = make_buses(2)
    service.declare_queryable(CONTROL, lambda k, r: {"ok": True, "when": object()})
    assert wait_for(lambda: client.query_sync(CONTROL, {}) != [])
    (reply,) = client.query_sync(CONTROL, {})
    assert reply["ok"] is False and "not JSON-ready" in reply["error"]


def test_query_without_a_queryable_returns_no_reply_without_waiting_the_timeout(make_buses):
    _service, client = make_buses(2)
    start = time.monotonic()
    assert client.query_sync(key("nobody", "control"), {"cmd": "start"}, timeout=2.0) == []
    assert time.monotonic() - start < 1.0


def test_query_sync_on_the_bus_loop_thread_is_refused(make_buses):
    async def scenario() -> None:
        (bus,) = make_buses(1, loop=asyncio.get_running_loop())
        with pytest.raises(RuntimeError, match="await bus.query"):
            bus.query_sync(CONTROL, {})

    asyncio.run(scenario())


# ---- liveliness --------------------------------------------------------------------------------

def test_token_appearance_and_withdrawal_reach_a_watcher_within_a_second(make_buses):
    service, watcher = make_buses(2)
    changes: list = []
    watcher.watch_liveliness(key("*", "service"), lambda k, alive: changes.append((k, alive)))
    token = service.declare_token(SERVICE)
    assert wait_for(lambda: (SERVICE, True) in changes)
    start = time.monotonic()
    token.close()
    assert wait_for(lambda: (SERVICE, False) in changes, timeout=1.0)
    assert time.monotonic() - start < 1.0
    assert changes == [(SERVICE, True), (SERVICE, False)]


def test_watcher_is_told_of_tokens_declared_before_it(make_buses):
    service, watcher = make_buses(2)
    service.declare_token(SERVICE)
    seen: list = []

    def present() -> bool:  # the token needs to have propagated before a history query finds it
        probe = watcher.watch_liveliness(SERVICE, lambda k, alive: seen.append((k, alive)))
        found = wait_for(lambda: (SERVICE, True) in seen, timeout=0.2)
        probe.close()
        return found
    assert wait_for(present)


def test_closing_a_bus_withdraws_its_tokens(make_buses):
    service, watcher = make_buses(2)
    changes: list = []
    watcher.watch_liveliness(SERVICE, lambda k, alive: changes.append((k, alive)))
    service.declare_token(SERVICE)
    assert wait_for(lambda: (SERVICE, True) in changes)
    service.close()
    assert wait_for(lambda: (SERVICE, False) in changes, timeout=1.0)


def test_liveliness_callbacks_run_on_the_loop_thread(make_buses):
    async def scenario() -> None:
        service, watcher = make_buses(2, loop=asyncio.get_running_loop())
        threads: set[int] = set()
        changes: list = []

        def on_change(k: str, alive: bool) -> None:
            threads.add(threading.get_ident())
            changes.append(alive)

        watcher.watch_liveliness(SERVICE, on_change)
        token = await asyncio.to_thread(service.declare_token, SERVICE)
        assert await async_wait_for(lambda: True in changes)
        await asyncio.to_thread(token.close)
        assert await async_wait_for(lambda: False in changes, timeout=1.0)
        assert threads == {threading.get_ident()}

    asyncio.run(scenario())


# ---- closing -----------------------------------------------------------------------------------

def test_close_is_idempotent_and_later_calls_raise_bus_closed(make_buses):
    (bus,) = make_buses(1)
    bus.subscribe(POSE, lambda k, p: None)
    bus.declare_token(SERVICE)
    bus.close()
    bus.close()
    assert bus.closed
    for call in (lambda: bus.publish(POSE, {}), lambda: bus.subscribe(POSE, lambda k, p: None),
                 lambda: bus.declare_token(SERVICE), lambda: bus.query_sync(CONTROL, {}),
                 lambda: bus.declare_queryable(CONTROL, lambda k, r: {})):
        with pytest.raises(BusClosed):
            call()


# ---- zenoh only --------------------------------------------------------------------------------

@pytest.fixture
def zenoh_bus():
    bus = ZenohBus()
    yield bus
    bus.close()


def test_ephemeral_listen_port_is_read_back_as_a_loopback_locator(zenoh_bus):
    (locator,) = zenoh_bus.locators()
    host, port = locator.removeprefix("tcp/").rsplit(":", 1)
    assert host == "127.0.0.1" and int(port) > 0


def test_default_config_is_a_loopback_peer_without_multicast():
    config = default_config(connect=["tcp/127.0.0.1:7447"])
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_publisher_is_declared_once_per_key(zenoh_bus):
    for seq in range(5):
        zenoh_bus.publish(POSE, {"seq": seq})
    zenoh_bus.publish(FEEDBACK, {"seq": 0})
    assert sorted(zenoh_bus._publishers) == sorted([POSE, FEEDBACK])


def test_events_wait_for_a_congested_link_while_poses_are_dropped(zenoh_bus):
    zenoh_bus.publish(POSE, {"seq": 0})
    zenoh_bus.publish(key("r1", "events"), {"event": "rep_done"})
    publishers = zenoh_bus._publishers
    assert publishers[POSE].congestion_control == zenoh.CongestionControl.DROP
    assert publishers[key("r1", "events")].congestion_control == zenoh.CongestionControl.BLOCK


def test_load_config_reads_a_json5_deployment_file(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{\n  // robot network\n  mode: "client",\n'
                    '  connect: { endpoints: ["tcp/127.0.0.1:7447"] },\n}\n')
    config = load_config(path)
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize("text, expected", [
    ('{ mode: "peer", ', "line 1:"),
    ('{ mode: "banana" }', "unknown variant `banana`"),
    ('{ no_such_field: 1 }', "unknown field `no_such_field`"),
    ('{ listen: { endpoints: ["nowhere"] } }', "Endpoints must be of the form"),
])
def test_load_config_names_the_file_and_the_problem_in_one_line(tmp_path, text, expected):
    path = tmp_path / "bad.json5"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(f"{path}: invalid zenoh config: ") and expected in message
    assert "\n" not in message and ".rs:" not in message


def test_load_config_of_a_missing_file_is_an_os_error(tmp_path):
    with pytest.raises(OSError, match="missing.json5: cannot read zenoh config"):
        load_config(tmp_path / "missing.json5")


# ---- across two processes ----------------------------------------------------------------------

PEER_SCRIPT = r"""
import json, sys
import zenoh

connect, pose_key, feedback_key, control_key, service_key = sys.argv[1:6]
config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("scouting/multicast/enabled", "false")
config.insert_json5("listen/endpoints", "[]")
config.insert_json5("connect/endpoints", json.dumps([connect]))
session = zenoh.open(config)
feedback = session.declare_publisher(feedback_key)


def on_pose(sample):
    pose = json.loads(sample.payload.to_string())
    feedback.put(json.dumps({"seq": pose["seq"], "from": "peer"}))


def on_control(query):
    request = json.loads(query.payload.to_string()) if query.payload is not None else {}
    query.reply(query.key_expr, json.dumps({"ok": True, "cmd": request.get("cmd")}))


subscriber = session.declare_subscriber(pose_key, on_pose)
queryable = session.declare_queryable(control_key, on_control)
token = session.liveliness().declare_token(service_key)
print("ready", flush=True)
sys.stdin.read()  # serve until the test closes our stdin
subscriber.undeclare()
queryable.undeclare()
session.close()  # also undeclares the publisher (undeclaring it here could race a callback's put)
"""


@pytest.fixture
def peer_process(zenoh_bus):
    (locator,) = zenoh_bus.locators()
    proc = subprocess.Popen([sys.executable, "-c", PEER_SCRIPT, locator, POSE, FEEDBACK, CONTROL, SERVICE],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    yield proc
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=5)
    proc.stdin.close()
    proc.stdout.close()


def test_bus_talks_to_a_plain_zenoh_peer_in_another_process(zenoh_bus, peer_process):
    bus = zenoh_bus
    changes: list = []
    feedback: list = []
    bus.watch_liveliness(SERVICE, lambda k, alive: changes.append(alive))
    bus.subscribe(FEEDBACK, lambda k, p: feedback.append(p))
    assert peer_process.stdout.readline().strip() == "ready"
    assert wait_for(lambda: True in changes), "the peer's liveliness token never appeared"

    assert wait_for(lambda: bus.query_sync(CONTROL, {"cmd": "enroll"}) != [])
    assert bus.query_sync(CONTROL, {"cmd": "start"}) == [{"ok": True, "cmd": "start"}]

    sent: list[int] = []

    def answered() -> bool:
        sent.append(len(sent))
        bus.publish(POSE, pose_payload(sent[-1]))
        return bool(feedback)
    assert wait_for(answered)
    assert feedback[0]["from"] == "peer" and feedback[0]["seq"] in sent

    peer_process.stdin.close()  # the peer exits, its session closes, its token goes
    assert peer_process.wait(timeout=DEADLINE_S) == 0
    assert wait_for(lambda: changes[-1] is False, timeout=2.0)
