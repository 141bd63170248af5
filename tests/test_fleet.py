"""A replica of the feedback service in this process (gwr.fleet.Replica): claiming a robot and
handing every robot on when it closes, on the in-memory bus (liveliness delivered at once, in the
declaring thread) and on a zenoh session on loopback (delivered later, on zenoh's threads)."""
from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from adapters.memory_bus import InMemoryBus, InMemoryHub
from adapters.zenoh_bus import ZenohBus
from adapters.zenoh_config import default_config
from gwr.fleet import Replica, model_identity
from gwr.service import FeedbackService
from gwr.subnode import SubnodeGWR
from sim.dataset import generate

ROBOTS = ["r1", "r2", "r3"]
SETTLED_S = 1.0  # generous: what zenoh delivers on its own threads after a close has come by then


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gwr.store import save_model
    model = SubnodeGWR(random_state=0).fit(generate("01", "correct"))
    return save_model(model, tmp_path_factory.mktemp("model") / "model.npz")


@pytest.fixture
def model(model_file: Path) -> SubnodeGWR:
    from gwr.store import load_model
    return load_model(model_file)


def owner_tokens(hub: InMemoryHub) -> list[str]:
    return sorted(k for k in hub.tokens if "/@owner/" in k or k.endswith("/service"))


@pytest.fixture
def hub() -> InMemoryHub:
    return InMemoryHub()


@pytest.fixture
def replica(hub: InMemoryHub, model: SubnodeGWR) -> Iterator[tuple[Replica, FeedbackService]]:
    bus = InMemoryBus(hub=hub)
    service = FeedbackService(bus, model, [], own_intake=False).start()
    rep = Replica(bus, service, "alpha", model_identity(model), settle_s=0.0).start()
    try:
        yield rep, service
    finally:
        rep.close()
        service.close()
        bus.close()


def test_a_robot_asking_for_a_control_is_claimed_once_with_one_owner_token(
        hub: InMemoryHub, replica: tuple[Replica, FeedbackService]) -> None:
    rep, service = replica
    asker = InMemoryBus(hub=hub)
    (reply,) = asker.query_sync("coach/r1/control", {"cmd": "start"})
    assert reply["ok"] is True
    assert list(rep.owned) == ["r1"] and list(service.robots) == ["r1"] and rep.handovers == 1
    assert hub.tokens == {"coach/@replica/" + rep.digest + "/alpha": 1, "coach/@owner/r1/alpha": 1,
                          "coach/r1/service": 1}
    asker.close()


def test_a_closed_replica_serves_nothing_and_leaves_no_robot_token(
        hub: InMemoryHub, replica: tuple[Replica, FeedbackService]) -> None:
    """Its own owner tokens vanishing, seen by its own watcher while it closes, claim nothing again."""
    rep, service = replica
    asker = InMemoryBus(hub=hub)
    for robot in ROBOTS:
        asker.query_sync(f"coach/{robot}/control", {"cmd": "start"})
    assert sorted(rep.owned) == ROBOTS
    rep.close()
    assert rep.owned == {} and service.robots == {} and owner_tokens(hub) == []
    asker.close()


def test_a_closed_replica_on_zenoh_claims_nothing_again_from_zenoh_s_late_news(model: SubnodeGWR) -> None:
    """On zenoh the replica's own owner tokens are reported gone after close() returns, on zenoh's
    threads: the replica must not take those robots back then."""
    bus = ZenohBus()
    asker = ZenohBus(default_config(connect=bus.locators()))
    service = FeedbackService(bus, model, [], own_intake=False).start()
    rep = Replica(bus, service, "alpha", model_identity(model), settle_s=0.2).start()
    try:
        for robot in ROBOTS:
            deadline = time.monotonic() + 10.0
            while not asker.query_sync(f"coach/{robot}/control", {"cmd": "start"}, timeout=1.0):
                assert time.monotonic() < deadline, f"{robot}: no replica answered"
        assert sorted(rep.owned) == ROBOTS
        rep.close()
        time.sleep(SETTLED_S)
        assert rep.owned == {} and service.robots == {} and rep.handovers == len(ROBOTS)
    finally:
        rep.close()
        service.close()
        asker.close()
        bus.close()
