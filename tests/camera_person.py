"""A person in front of the simulated Pepper's camera, for the ``coach run --pose-source camera`` tests.

A :class:`sim.user.SimulatedUser` rendered by :mod:`sim.render` (off-centre at first, so positioning
has work to do) is what the simulated ``ALVideoDevice`` shows. The person hears the states the coach
enters through its log (the ``state ...`` lines), as a person hears what Pepper says, and moves at 30
frames a second in real time whoever looks: a camera shows the present, not the next pose.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sim.render import pose_camera
from sim.user import SimulatedUser

REPO = Path(__file__).resolve().parents[1]
PERSON_FPS = 30.0


class HeardStates(logging.Handler):
    """The coach's ``state <name>`` log lines, queued for the person (any thread may log)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.states: queue.SimpleQueue[str] = queue.SimpleQueue()

    def emit(self, record: logging.LogRecord) -> None:
        if record.msg == "state %s":
            self.states.put(str(record.args[0]))


@pytest.fixture
def heard() -> Iterator[HeardStates]:
    handler = HeardStates()
    session_log = logging.getLogger("controller.session")
    level = session_log.level
    session_log.setLevel(logging.INFO)
    session_log.addHandler(handler)
    yield handler
    session_log.removeHandler(handler)
    session_log.setLevel(level)


def scripted_person(heard: HeardStates, reps: int, **user_options: Any) -> tuple[SimulatedUser, Any]:
    """A camera showing the simulated user doing ``reps`` correct reps, reacting to what it hears."""
    options = {"rep_frames": 100, "rest_frames": 15, "walk_frames": 15, "reaction_frames": 5,
               "enter_after_frames": 5, **user_options}
    user = SimulatedUser("07", ["correct"] * reps, **options)
    camera = pose_camera(user.avatar, lambda: user.joints)
    lock = threading.Lock()  # the robot's frame requests arrive on qi's threads
    start = time.monotonic()
    shown = [0]

    def next_frame() -> Any:
        with lock:
            while not heard.states.empty():
                user.hear(heard.states.get())
            due = int((time.monotonic() - start) * PERSON_FPS)
            while shown[0] < due:
                user.next_frame()
                shown[0] += 1
            return camera()
    return user, next_frame


def behaviour_with_reps(tmp_path: Path, reps: int) -> Path:
    """The shipped squat coach asking for ``reps`` repetitions."""
    text = (REPO / "behaviours" / "squat_coach.yaml").read_text()
    assert "  reps: 10 " in text
    path = tmp_path / f"{reps}_reps.yaml"
    path.write_text(text.replace("  reps: 10 ", f"  reps: {reps} ", 1))
    return path
