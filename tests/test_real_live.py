"""Real recordings through the live feedback service (in-memory bus, one pose at a time, as a robot
sends them): the tempo it says at each rep's end is the one ``coach feedback`` reads.

The reference is the person's own rep, cut at its annotated start as ``coach record`` cuts a
demonstration, a few per cent into the way down: a trajectory that starts in motion. The live
tracker starts from the person's still standing pose; the first rep shows where the trajectory's
first step is (:meth:`gwr.live.RobotState._first_rep_origin`). Faster reps are DERIVED
(resampled in time, :func:`tests.real_data.faster`).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from adapters.memory_bus import InMemoryBus
from controller.commands.train import train_model
from gwr.params import GWRParams
from gwr.service import FeedbackService
from gwr.subnode import SubnodeGWR
from tests import real_targets
from tests.real_data import faster, load
from tests.real_targets import LEAD_IN

FPS = 30.0
CLIPS = ("cdc_half_squat_home", "fitnessscape_back_squat_gym", *real_targets.MOCAP_SUBJECTS)


class _Clock:
    now = 100.0

    def __call__(self) -> float:
        return self.now


def live_reps(model: SubnodeGWR, keypoints: np.ndarray) -> list[dict[str, Any]]:
    """The ``rep_done`` events of one session that sees ``keypoints`` (n, 25, 3) at 30 fps."""
    return [e for e in live_session(model, keypoints)[0] if e.get("event") == "rep_done"]


def live_session(model: SubnodeGWR, keypoints: np.ndarray) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The events and the ``feedback`` messages (one a pose: what the tablet draws) of one session
    that sees ``keypoints`` (n, 25, 3) at 30 fps."""
    bus, events, feedback, clock = InMemoryBus(), [], [], _Clock()
    bus.subscribe("coach/r/events", lambda _k, payload: events.append(payload))
    bus.subscribe("coach/r/feedback", lambda _k, payload: feedback.append(payload))
    service = FeedbackService(bus, model, ["r"], clock=clock, threaded=False).start()
    try:
        service._control("r", {"cmd": "start"})
        for seq, kp in enumerate(keypoints):
            clock.now = 100.0 + seq / FPS
            service._process([("pose", "r", {"seq": seq, "stamp": seq / FPS, "width": 480, "height": 320,
                                              "keypoints": kp.tolist()}, clock.now)])
    finally:
        service.close()
        bus.close()
    return events, feedback


def live_against_clean(name: str, derive: Callable[[np.ndarray], np.ndarray]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The live ``rep_done`` of a clip's own rep 1 (lead-in and tail) after ``derive`` and as
    recorded, against a model trained on rep 1."""
    clip = load(name)
    model = train_model(clip.rep_keypoints(1), GWRParams())
    clean = clip.rep_keypoints(1, lead_in=LEAD_IN, tail=10)
    (got,), (want,) = live_reps(model, derive(clean)), live_reps(model, clean)
    return got, want


@pytest.mark.parametrize("name", CLIPS)
def test_live_a_persons_own_rep_reads_tempo_1_and_too_fast_at_1_6x(name: str) -> None:
    clip = load(name)
    model = train_model(clip.rep_keypoints(1), GWRParams())
    attempt = clip.rep_keypoints(1, lead_in=LEAD_IN, tail=10)
    (own,) = live_reps(model, attempt)
    assert own["tempo"] == pytest.approx(1.0, abs=0.06) and own["too_fast"] is False, own["tempo"]
    assert len(own["flagged"]) <= real_targets.MAX_FLAGGED, own["flagged"]
    (fast,) = live_reps(model, np.concatenate([attempt[:LEAD_IN], faster(attempt[LEAD_IN:], 1.6)]))
    assert fast["too_fast"] is True, fast["tempo"]
    (faster_still,) = live_reps(model, np.concatenate([attempt[:LEAD_IN], faster(attempt[LEAD_IN:], 2.0)]))
    assert faster_still["tempo"] > fast["tempo"]


def test_live_the_next_reps_are_measured_from_the_origin_the_first_one_showed() -> None:
    """A whole three-rep recording in one session: every rep's tempo within 10 % of the expert's
    (each rep is the person's own, none of them the reference's exact timing but rep 1)."""
    clip = load(real_targets.MOCAP_S01)
    model = train_model(clip.rep_keypoints(1), GWRParams())
    reps = live_reps(model, clip.keypoints[clip.rep(1).start - LEAD_IN:])
    assert len(reps) == len(clip.reps) == 3
    assert all(r["tempo"] == pytest.approx(1.0, abs=0.1) and not r["too_fast"] for r in reps), [r["tempo"] for r in reps]
    assert all(len(r["flagged"]) <= real_targets.MAX_FLAGGED for r in reps), [r["flagged"] for r in reps]
