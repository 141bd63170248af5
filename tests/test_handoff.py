"""The feedback service's hand-off to its worker (gwr.handoff.Handoff): order kept, and nothing
left in a queue no worker will take once it closes (a transport thread may still be delivering
while the service stops)."""
from __future__ import annotations

import threading
from concurrent.futures import Future
from pathlib import Path

import pytest

from adapters.memory_bus import InMemoryBus
from gwr.handoff import Handoff
from gwr.messages import key
from gwr.service import LOST_AFTER_S, FeedbackService
from gwr.subnode import SubnodeGWR
from sim.dataset import generate


class Recorder:
    """The service's side of a Handoff: records what it is handed, answers each control."""

    def __init__(self) -> None:
        self.handled: list[tuple] = []
        self.lock = threading.Lock()

    def __call__(self, items: list[tuple]) -> None:
        with self.lock:
            for item in items:
                self.handled.append(item[:3])
                if item[0] == "control":
                    done: Future = item[3]
                    done.set_result({"ok": True, "handled": item[2]})


def pose(robot: str, seq: int) -> tuple:
    return ("pose", robot, {"seq": seq}, 0.0)


def test_what_is_queued_is_handled_in_order_by_close() -> None:
    recorder = Recorder()
    handoff = Handoff(recorder)
    handoff.start()
    for seq in range(50):
        handoff.submit_poses([pose("r1", seq), pose("r2", seq)], now=float(seq))
    handoff.close()
    assert [item[2]["seq"] for item in recorder.handled if item[1] == "r1"] == list(range(50))
    assert len(recorder.handled) == 100


def test_a_burst_submitted_once_closed_is_handled_not_left_in_the_queue() -> None:
    recorder = Recorder()
    handoff = Handoff(recorder)
    handoff.start()
    handoff.close()
    handoff.submit_poses([pose("r1", 7)], now=1.0)
    assert recorder.handled == [("pose", "r1", {"seq": 7})]


def test_a_control_asked_once_closed_is_answered_by_the_handler_not_as_busy() -> None:
    recorder = Recorder()
    handoff = Handoff(recorder)
    handoff.start()
    handoff.close()
    assert handoff.ask("r1", {"cmd": "stop"}) == {"ok": True, "handled": {"cmd": "stop"}}


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gwr.store import save_model
    return save_model(SubnodeGWR(random_state=0).fit(generate("01", "correct")),
                      tmp_path_factory.mktemp("model") / "model.npz")


def test_a_pose_delivered_while_the_service_closes_is_answered(model_file: Path) -> None:
    """A transport thread still inside its delivery when close() has drained the queue."""
    from gwr.store import load_model
    bus = InMemoryBus()
    feedback: list[dict] = []
    bus.subscribe(key("r1", "feedback"), lambda _k, p: feedback.append(p))
    service = FeedbackService(bus, load_model(model_file), ["r1"]).start()
    try:
        assert service.submit_control("r1", {"cmd": "start"})["ok"] is True
        service.close()
        kp = generate("01", "correct")[0]
        service.submit_pose("r1", {"seq": 1, "stamp": 0.0, "width": 480, "height": 320, "keypoints": kp.tolist()})
        assert service.stats("r1")["poses_in"] == 1
        assert [f["seq"] for f in feedback] == [1]
    finally:
        bus.close()


class Blocking(Recorder):
    """A handler that holds each list until released, as a long batch holds the worker."""

    def __init__(self) -> None:
        super().__init__()
        self.entered, self.release = threading.Semaphore(0), threading.Event()

    def __call__(self, items: list[tuple]) -> None:
        self.entered.release()
        assert self.release.wait(10.0)
        super().__call__(items)


def test_handled_until_is_the_oldest_arrival_queued_or_in_hand() -> None:
    blocking = Blocking()
    handoff = Handoff(blocking)
    handoff.start()
    try:
        assert handoff.handled_until(5.0) == 5.0  # nothing waits
        inline = threading.Thread(target=handoff.submit_poses, args=([("pose", "r1", {"seq": 1}, 1.0)], 1.0))
        inline.start()
        assert blocking.entered.acquire(timeout=10.0)  # handled on arrival, held
        handoff.submit_poses([("pose", "r1", {"seq": 2}, 2.0)], now=2.0)  # queued behind it
        assert handoff.handled_until(5.0) == 1.0
        assert handoff.handled_until(0.5) == 0.5  # never later than now
        blocking.release.set()
        inline.join(10.0)
        handoff.drain()
        assert handoff.handled_until(5.0) == 5.0
        assert [item[2]["seq"] for item in blocking.handled] == [1, 2]
    finally:
        blocking.release.set()
        handoff.close()


def test_a_person_is_not_lost_while_their_poses_wait_behind_a_long_batch(model_file: Path) -> None:
    """``person_lost`` counts the second up to the oldest pose still waiting, not to the clock: a
    service a second behind (a burst of a fleet's poses) must not drop every robot's person."""
    from gwr.store import load_model
    clock = [100.0]
    bus = InMemoryBus()
    events: list[dict] = []
    bus.subscribe(key("r1", "events"), lambda _k, p: events.append(p))
    service = FeedbackService(bus, load_model(model_file), ["r1"], clock=lambda: clock[0]).start()
    frames = generate("01", "correct")
    seq = iter(range(1, 10_000))

    def pose(kp) -> tuple[str, dict]:
        clock[0] += 1 / 30
        return "r1", {"seq": next(seq), "stamp": clock[0], "width": 480, "height": 320, "keypoints": kp.tolist()}

    def send(kp) -> None:
        service.submit_poses([pose(kp)])

    held, release = threading.Event(), threading.Event()
    lost: list[str] = []

    def long_batch() -> None:  # holds the service as a batch being scored does, and ticks meanwhile
        with service._lock:
            held.set()
            assert release.wait(10.0)
            service.tick(clock[0])
            lost.extend(e["event"] for e in events if e["event"] == "person_lost")

    try:
        assert service.submit_control("r1", {"cmd": "start"})["ok"] is True
        for kp in frames[:10]:
            send(kp)
        worker = threading.Thread(target=long_batch)
        worker.start()
        assert held.wait(10.0)
        burst = [pose(kp) for kp in frames[10:15]]
        waiting = threading.Thread(target=service.submit_poses, args=(burst,))
        waiting.start()  # these poses arrive and wait for the service
        while service._handoff.handled_until(1e9) == 1e9:
            threading.Event().wait(0.001)
        clock[0] += 2 * LOST_AFTER_S  # the batch took two seconds
        release.set()
        worker.join(10.0)
        waiting.join(10.0)
        assert lost == []
        service.tick(clock[0])  # now nothing waits: the person was last seen two seconds ago
        assert [e["event"] for e in events].count("person_lost") == 1
    finally:
        release.set()
        service.close()
        bus.close()
