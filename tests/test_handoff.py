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
from gwr.service import FeedbackService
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
