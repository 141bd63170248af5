"""The live recording's behaviour and session: what Pepper says and when, on poses fed one by one.

:class:`controller.recording.RecordingSession` runs the shipped ``behaviours/record_demonstration.yaml``
on a :class:`adapters.robot.FakeRobot` (an in-memory robot; ``tests/test_record_live.py`` runs the
same end to end over qi with a camera and MediaPipe); poses are lifelike keypoints fed with their
own stamps, and the reps are judged by the real :func:`gwr.demonstration.analyse`.
"""
from __future__ import annotations

import asyncio
from collections.abc import Callable

import numpy as np
import pytest

from adapters.robot import FakeRobot
from behaviours.loader import check_behaviour, load_behaviour
from controller.cli import main
from controller.machine import CoachMachine
from controller.recording import RecordingSession, record_behaviour_path
from gwr.demonstration import analyse
from gwr.enrolment import NoRepError
from gwr.live_demo import STEADY_FPS
from sim.lifelike import Variant, perform

SQUATS = Variant("squats", lead_in_s=2.0, rest_s=2.0, tail_s=2.0, reps=4, wobble_px=0.8)


def judge(steady: np.ndarray):
    try:
        return analyse(steady, fps=STEADY_FPS), None
    except NoRepError:
        return None, None


async def _run(keypoints: np.ndarray, stamps: np.ndarray, *, reps: int = 3, language: str | None = None,
               touch_at: float | None = None,
               each: Callable[[RecordingSession], None] | None = None) -> tuple[RecordingSession, FakeRobot]:
    robot = FakeRobot()
    await robot.connect()
    session = RecordingSession(load_behaviour(record_behaviour_path()), robot, judge, reps=reps,
                               language=language, tablet_url="http://127.0.0.1:1/view")
    running = asyncio.ensure_future(session.run(timeout=60.0))
    for kp, t in zip(keypoints, stamps):
        if running.done():
            break
        await session.pose(kp, float(t))
        if each is not None:
            each(session)
        if touch_at is not None and t >= touch_at:
            robot.touch()
            touch_at = None
        await asyncio.sleep(0.002)  # the pump, the speech and the timers get their turn
    while not running.done() and not session.states or session.states[-1] != "idle":
        await session.pose(np.zeros((25, 3)), float(stamps[-1]) + 2.0)  # nobody: the recording winds down
        await asyncio.sleep(0.05)
        if running.done():
            break
    await asyncio.wait_for(running, 30.0)
    return session, robot


def test_the_recording_behaviour_is_valid_and_the_session_answers_all_its_conditions(capsys) -> None:
    behaviour, problems = check_behaviour(record_behaviour_path())
    assert problems == [] and behaviour is not None and behaviour.languages == ("en", "de")
    assert behaviour.coaching.reps == 3
    CoachMachine(RecordingSession.__new__(RecordingSession), behaviour)  # every condition implemented
    assert main(["behaviour", "validate", str(record_behaviour_path())]) == 0
    assert "record_demonstration" in capsys.readouterr().out


def test_three_reps_are_counted_aloud_then_the_verdict_and_goodbye() -> None:
    perf = perform("01", "correct", SQUATS, seed=1)
    session, robot = asyncio.run(_run(perf.keypoints, perf.stamps))
    states = session.states
    assert states[:3] == ["recording", "recording_greet", "recording_still"] or "recording_positioning" in states
    assert states.count("recording_demonstrate_count") == 3 and session.count == 3
    assert states[-3:] == ["consistent", "farewell", "idle"], states
    said = session.said
    counts = [s for s in said if s in ("1.", "2.", "3.", "That's 1.", "That's 2.", "That's 3.")]
    assert [c[-2] for c in counts] == ["1", "2", "3"]
    assert any("3 times" in s for s in said) and any("consistent" in s for s in said)
    assert session.result is not None and len(session.result.reps) >= 3
    methods = robot.methods()
    assert methods.index("show_tablet") < methods.index("say") and methods[-1] == "hide_tablet"


def test_an_expert_wholly_in_view_but_off_centre_is_recorded_where_they_stand_after_a_hint() -> None:
    perf = perform("01", "correct", SQUATS, seed=1)
    off_centre = perf.keypoints.copy()
    off_centre[..., 0] += 70.0  # about half a metre to the side, every joint still in the frame
    timed_out = []

    def hint_timer(session: RecordingSession) -> None:
        if session.states[-1:] == ["recording_positioning"] and not timed_out:
            timed_out.append(True)
            session.enqueue("timeout")  # the positioning state's timer

    session, _ = asyncio.run(_run(off_centre, perf.stamps, each=hint_timer))
    assert timed_out and not session.positioned  # never framed well
    assert session.states.index("recording_positioning") < session.states.index("recording_still")
    assert session.count == 3 and session.states[-3:] == ["consistent", "farewell", "idle"], session.states


def test_a_head_touch_after_one_rep_ends_it_with_one_rep() -> None:
    perf = perform("01", "correct", SQUATS, seed=1)
    after_first = perf.stamps[perf.reps[0][1]] + 1.0
    session, _ = asyncio.run(_run(perf.keypoints, perf.stamps, reps=3, touch_at=after_first))
    assert session.stopped_by is not None and "check" in session.states
    assert session.states[-3:] == ["single", "farewell", "idle"], session.states
    assert any("one repetition" in s for s in session.said)


def test_standing_still_until_the_touch_learns_nothing_and_says_so() -> None:
    perf = perform("01", "correct", SQUATS, seed=1)
    standing = perf.keypoints[: perf.reps[0][0]]
    stamps = perf.stamps[: perf.reps[0][0]]
    session, _ = asyncio.run(_run(standing, stamps, touch_at=float(stamps[-10])))
    assert session.result is None and session.states[-3:] == ["norep", "farewell", "idle"], session.states


def test_pepper_speaks_the_language_asked_for() -> None:
    perf = perform("01", "correct", SQUATS, seed=1)
    session, robot = asyncio.run(_run(perf.keypoints, perf.stamps, reps=2, language="de"))
    assert any("Übung" in s for s in session.said)
    assert all(c[1][1] == "German" for c in robot.calls if c[0] == "say")


def test_a_language_the_behaviour_lacks_is_refused() -> None:
    with pytest.raises(ValueError, match="'fr' is not one of the behaviour's"):
        RecordingSession(load_behaviour(record_behaviour_path()), FakeRobot(), judge, reps=3, language="fr")


def test_a_recording_that_runs_out_of_time_is_judged_on_what_was_recorded() -> None:
    perf = perform("01", "correct", SQUATS, seed=1)

    async def run() -> RecordingSession:
        robot = FakeRobot()
        await robot.connect()
        session = RecordingSession(load_behaviour(record_behaviour_path()), robot, judge, reps=10)
        running = asyncio.ensure_future(session.run(timeout=600.0))
        for kp, t in zip(perf.keypoints, perf.stamps):
            await session.pose(kp, float(t))
            await asyncio.sleep(0.0)
        await session.give_up("out of time")  # what run() does when its timeout passes, with 4 of 10 reps
        await running
        return session

    session = asyncio.run(run())
    assert "out of time" in session.errors and "check" not in session.states  # ended at once, no verdict said
    assert session.result is not None and len(session.result.reps) == len(perf.reps)
