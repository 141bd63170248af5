"""The behaviour file is data: other YAML tools can carry it, and what the code used to decide for it
(the trigger a state's speech fires, a failed robot call's outcome, the names of the issues, which
entry hooks exist) is the file's or checked against it."""
from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path

import pytest
import yaml

from adapters.memory_bus import InMemoryBus
from adapters.robot import FakeRobot, RobotError
from behaviours.loader import check_behaviour, default_behaviour_path, load_behaviour
from controller.machine import CoachMachine
from controller.session import CoachSession
from gwr.body25 import GROUPS, JOINTS
from gwr.messages import key

SHIPPED = default_behaviour_path().read_text(encoding="utf-8")
ROBOT = "r1"


def written(tmp_path: Path, text: str, name: str = "coach.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def shape(behaviour) -> dict:
    """What a behaviour means, without where it was read from (lines, path) or the order of mappings
    (a sorting dumper reorders triggers and joints; the alternatives of one trigger keep theirs)."""
    def transitions(spec):
        return sorted(((t.trigger, t.dest, t.conditions, t.unless) for t in spec.transitions), key=lambda t: t[0])
    return {"states": {n: (s.parent, s.initial, s.say, s.gesture, s.done, s.on_failure, s.rep_feedback, s.timeout,
                           s.history, sorted(s.children), transitions(s)) for n, s in behaviour.states.items()},
            "phrases": {k: p.texts for k, p in behaviour.phrases.items()},
            "gestures": {k: (g.description, dict(zip(g.names, zip(g.angles, g.times))))
                         for k, g in behaviour.gestures.items()},
            "triggers": dict(behaviour.triggers), "coaching": behaviour.coaching, "initial": behaviour.initial}


@pytest.mark.parametrize("sort_keys", [True, False])
def test_the_shipped_behaviour_loaded_and_dumped_by_pyyaml_still_validates_unchanged(tmp_path, sort_keys):
    dumped = yaml.safe_dump(yaml.safe_load(SHIPPED), sort_keys=sort_keys, allow_unicode=True)
    behaviour, problems = check_behaviour(written(tmp_path, dumped))
    assert problems == []
    assert shape(behaviour) == shape(load_behaviour())


def test_an_unquoted_on_after_a_yaml_1_1_tool_is_reported_with_how_to_fix_it(tmp_path):
    unquoted = SHIPPED.replace('"on":', "on:")
    assert check_behaviour(written(tmp_path, unquoted, "plain.yaml"))[1] == []  # read as YAML 1.2 would
    dumped = yaml.safe_dump(yaml.safe_load(unquoted), sort_keys=False)  # PyYAML turned on: into true:
    path = written(tmp_path, dumped, "dumped.yaml")
    behaviour, problems = check_behaviour(path)
    assert behaviour is None
    lines = [i + 1 for i, text in enumerate(dumped.splitlines()) if text.strip().startswith("true:")]
    reported = [p for p in problems if "boolean" in p.message]
    assert [p.line for p in reported] == lines and len(lines) == 13
    assert all('quote the name, e.g. "on":' in str(p) and str(p).startswith(f"{path}:") for p in reported)


def test_two_mistakes_of_different_kinds_are_both_reported_with_their_lines(tmp_path):
    text = SHIPPED.replace("done: praise_done", "done: praised", 1).replace("  reps: 10 ", "  reps: 0  ", 1)
    path = written(tmp_path, text)
    _, problems = check_behaviour(path)
    lines = text.splitlines()
    done_line = next(i + 1 for i, t in enumerate(lines) if "done: praised" in t)
    reps_line = next(i + 1 for i, t in enumerate(lines) if t.startswith("  reps: 0"))
    assert [(p.line, p.file) for p in problems] == [(reps_line, str(path)), (done_line, str(path))]
    assert "praised" in problems[1].message and "at least 1" in problems[0].message


def test_a_done_trigger_the_state_does_not_answer_is_reported(tmp_path):
    text = SHIPPED.replace("done: farewell_done", "done: praise_done", 1)
    behaviour, problems = check_behaviour(written(tmp_path, text))
    assert behaviour is None
    assert any("session_farewell" in p.message and "done fires 'praise_done'" in p.message for p in problems)


def test_a_model_with_an_entry_hook_for_no_state_is_refused_when_the_machine_is_built():
    class Renamed:
        is_positioned = in_view = needs_enrollment = issue_found = praise_due = all_reps_done = False

        def on_enter_session_stretch(self) -> None:  # no such state in the behaviour
            pass

    with pytest.raises(ValueError, match="on_enter_session_stretch"):
        CoachMachine(Renamed(), load_behaviour())


# --- the session plays what the file says -----------------------------------------------------------


class Failing(FakeRobot):
    """A robot whose text-to-speech refuses what ``refuse`` matches."""

    def __init__(self, refuse: str) -> None:
        super().__init__()
        self.refuse = refuse

    async def say(self, text: str, language: str | None = None) -> None:
        if self.refuse in text:
            raise RobotError(f"ALTextToSpeech.say refused {text!r}")
        await super().say(text, language)


async def settled(session: CoachSession) -> None:
    """Until the session has nothing left to do: its queue empty, and no speech under way."""
    while True:
        for _ in range(5):
            await asyncio.sleep(0)
        if session.quiet():
            return


async def one_rep(behaviour, robot, red: dict[str, float] | None = None) -> CoachSession:
    """A known, framed user does one rep (with the joints in ``red`` red in that fraction of its frames)."""
    bus = InMemoryBus()
    bus.declare_queryable(key(ROBOT, "control"), lambda _k, _r: {"ok": True})
    bus.declare_token(key(ROBOT, "service"))
    session = CoachSession(behaviour, robot, bus, robot_id=ROBOT, user="ana", enrolled=True)
    await robot.connect()
    await session.open()
    await session.fire("start")
    for _ in range(2):
        bus.publish(key(ROBOT, "events"), {"event": "positioning", "ok": True, "move": [],
                                           "centre": {"offset": 0.0}, "joints": {"missing": []}})
    await settled(session)
    assert session.machine.state == "session_exercise_rep"
    joints = {j: {"red_fraction": (red or {}).get(j, 0.0), "mean_error_px": 1.0} for j in JOINTS}
    dominant = "arms" if red else None
    bus.publish(key(ROBOT, "events"), {"event": "rep_done", "rep": 1, "tempo": 1.0, "joints": joints,
                                       "dominant_issue": dominant})
    await settled(session)
    return session


def with_coaching(behaviour, **numbers):
    return dataclasses.replace(behaviour, coaching=dataclasses.replace(behaviour.coaching, **numbers))


def test_a_failed_count_fires_the_states_failure_outcome_not_its_done_trigger(tmp_path):
    text = SHIPPED.replace("robot_failed: *after_count  # the count was not said: go on all the same",
                           "robot_failed: positioning", 1)
    behaviour = with_coaching(load_behaviour(written(tmp_path, text)), praise_every=5)

    async def main() -> tuple[list[str], list[str]]:
        session = await one_rep(behaviour, Failing(refuse="1."))
        states, errors = list(session.record.states), list(session.record.errors)
        await session.close()
        return states, errors

    states, errors = asyncio.run(main())
    after = states.index("session_exercise_feedback") + 1
    assert states[after] == "session_positioning" and "session_exercise_feedback" not in states[after:]
    assert any("ALTextToSpeech.say refused" in e for e in errors)


def test_without_a_failure_outcome_a_failed_count_waits_for_the_states_timeout(tmp_path):
    text = SHIPPED.replace("            on_failure: robot_failed\n            rep_feedback: true\n",
                           "            rep_feedback: true\n", 1)
    behaviour = with_coaching(load_behaviour(written(tmp_path, text)), praise_every=5)

    async def main() -> tuple[str, bool]:
        session = await one_rep(behaviour, Failing(refuse="1."))
        stuck = session.machine.state
        timer = session.machine.timer()
        await session.close()
        return stuck, timer is not None

    stuck, timing = asyncio.run(main())
    assert stuck == "session_exercise_feedback" and timing  # feedback_done comes from the 4 s timeout


def test_the_issue_is_named_with_the_behaviours_words(tmp_path):
    text = SHIPPED.replace('  joint_arms:\n    en: ["arms"]', '  joint_arms:\n    en: ["shoulders and arms"]', 1)
    behaviour = with_coaching(load_behaviour(written(tmp_path, text)), correct_after=1)

    async def main() -> list[str]:
        robot = FakeRobot()
        session = await one_rep(behaviour, robot, red={j: 0.8 for j in GROUPS["arms"]})
        await session.close()
        return [c[1][0] for c in robot.calls if c[0] == "say"]

    said = asyncio.run(main())
    assert "Watch your shoulders and arms." in said


def test_what_a_state_says_about_the_rep_is_listed_with_it_as_the_file_says(tmp_path):
    text = SHIPPED.replace("            rep_feedback: true\n", "", 1)  # the count is no longer feedback on the rep
    behaviour = with_coaching(load_behaviour(written(tmp_path, text)), praise_every=5)

    async def main() -> tuple[list[str], list[str]]:
        plain = await one_rep(with_coaching(load_behaviour(), praise_every=5), FakeRobot())
        edited = await one_rep(behaviour, FakeRobot())
        await plain.close()
        await edited.close()
        return plain.record.reps[0].feedback, edited.record.reps[0].feedback

    plain, edited = asyncio.run(main())
    assert plain == ["1."] and edited == []
