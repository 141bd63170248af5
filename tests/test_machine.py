"""The coaching HSM built from the behaviour file: reachability, a full session, timeouts, history."""
from __future__ import annotations

import asyncio
import re
from collections import deque
from pathlib import Path

import pytest

from behaviours.loader import default_behaviour_path, load_behaviour
from controller.machine import CoachMachine

SHIPPED = default_behaviour_path().read_text(encoding="utf-8")


class FakeSession:
    """The model: conditions from a few counters, entry hooks recorded in order."""

    def __init__(self, reps: int = 4, issue_at: int | None = 2, praise_at: int | None = 3) -> None:
        self.reps, self.issue_at, self.praise_at = reps, issue_at, praise_at
        self.count = 0
        self.is_positioned = self.in_view = False
        self.needs_enrollment = True
        self.entered: list[tuple[str, str | None, str | None]] = []
        self.enter_hooks: list[str] = []

    def on_state(self, name, spec):
        self.entered.append((name, spec.say, spec.gesture))

    def on_enter_session_praise(self):
        self.enter_hooks.append("praise")

    def issue_found(self) -> bool:
        return self.count == self.issue_at

    async def praise_due(self) -> bool:  # an async condition must work too
        return self.count == self.praise_at

    @property
    def all_reps_done(self) -> bool:
        return self.count >= self.reps


async def until(predicate, timeout: float = 5.0) -> bool:
    """Whether ``predicate()`` comes true within ``timeout`` s (looked at as the loop turns)."""
    deadline = asyncio.get_running_loop().time() + timeout
    while not predicate():
        if asyncio.get_running_loop().time() > deadline:
            return False
        await asyncio.sleep(0.005)
    return True


def run(coro):
    return asyncio.run(coro)


async def built(model, behaviour=None):
    return CoachMachine(model, behaviour or load_behaviour())


def fast_copy(tmp_path: Path, seconds: float = 0.02, only: str | None = None) -> Path:
    """The shipped behaviour with tiny timeouts (all, or only those firing ``only``'s line)."""
    if only is None:
        text = re.sub(r"seconds: \d+(\.\d+)?", f"seconds: {seconds}", SHIPPED)
    else:
        assert SHIPPED.count(only) == 1
        text = SHIPPED.replace(only, re.sub(r"seconds: \d+", f"seconds: {seconds}", only))
    path = tmp_path / "fast_coach.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def settle(machine, name: str) -> str:
    state = machine.get_state(name)
    while state.initial:
        name = f"{name}_{state.initial}"
        state = machine.get_state(name)
    return name


def test_every_state_is_reachable_from_idle_over_the_machines_transitions():
    async def main():
        coach = await built(FakeSession())
        machine = coach.machine
        by_source: dict[str, list[str]] = {}
        for tr in machine.get_transitions():
            by_source.setdefault(tr.source, []).append(tr.dest)
        start = settle(machine, "idle")
        seen, queue = {start}, deque([start])
        while queue:
            leaf = queue.popleft()
            owners = [leaf[:i] for i in range(len(leaf), 0, -1) if i == len(leaf) or leaf[i] == "_"]
            for owner in owners:
                for dest in by_source.get(owner, []):
                    target = settle(machine, dest)
                    if target not in seen:
                        seen.add(target)
                        queue.append(target)
        entered = {leaf[:i] for leaf in seen for i in range(1, len(leaf) + 1) if i == len(leaf) or leaf[i] == "_"}
        assert entered >= set(machine.get_nested_state_names())
        await coach.close()
    run(main())


def test_happy_path_session_walks_greet_to_farewell_and_back_to_idle():
    async def main():
        model = FakeSession(reps=4, issue_at=2, praise_at=3)
        coach = await built(model)
        assert coach.state == "idle"
        for trigger, expected in [("start", "session_greet"), ("person_seen", "session_positioning"),
                                  ("positioned", "session_enrollment"), ("enrollment_done", "session_exercise_rep")]:
            await coach.fire(trigger)
            assert coach.state == expected
        visited = []
        while coach.state != "session_farewell":
            await coach.fire("rep_done")
            assert coach.state == "session_exercise_feedback"
            model.count += 1
            await coach.fire("feedback_done")
            visited.append(coach.state)
            if coach.state == "session_correct":
                await coach.fire("correct_done")
            elif coach.state == "session_praise":
                await coach.fire("praise_done")
        assert model.count == 4
        assert visited == ["session_exercise_rep", "session_correct", "session_praise", "session_praise"]
        await coach.fire("farewell_done")
        assert coach.state == "idle"
        says = [say for _, say, _ in model.entered]
        assert says[:5] == [None, "greet", "position", "enroll", "exercise"]
        assert "correct" in says and "farewell" in says
        assert ("session_praise", "praise", "cheer") in model.entered
        assert model.enter_hooks == ["praise", "praise"]
        await coach.close()
    run(main())


def test_parents_are_entered_before_children_with_their_own_phrase():
    async def main():
        model = FakeSession()
        model.is_positioned, model.needs_enrollment = True, False
        coach = await built(model)
        await coach.fire("start")
        await coach.fire("person_seen")
        assert coach.state == "session_exercise_rep"
        names = [name for name, _, _ in model.entered]
        assert names.index("session_exercise") < names.index("session_exercise_rep")
        await coach.close()
    run(main())


def test_unanswered_triggers_are_ignored_and_undeclared_ones_rejected():
    async def main():
        coach = await built(FakeSession())
        await coach.fire("rep_done")
        assert coach.state == "idle"
        with pytest.raises(ValueError, match="rep_dun"):
            await coach.fire("rep_dun")
        await coach.close()
    run(main())


def test_declared_interface_lists_own_and_inherited_triggers():
    async def main():
        coach = await built(FakeSession())
        answers = coach.answers("session_exercise_rep")
        assert answers[0] == "rep_done"
        assert {"stop", "service_lost", "person_lost"} <= set(answers)
        spec = coach.spec("session_exercise_feedback")
        assert spec.timeout.trigger == "feedback_done" and spec.say == "count"
        await coach.close()
    run(main())


def test_model_missing_a_condition_is_refused():
    class Incomplete:
        is_positioned = in_view = needs_enrollment = praise_due = all_reps_done = False
    with pytest.raises(ValueError, match="issue_found"):
        CoachMachine(Incomplete(), load_behaviour())


def test_timeouts_fire_on_the_event_loop_and_chain(tmp_path):
    async def main():
        model = FakeSession()
        coach = await built(model, load_behaviour(fast_copy(tmp_path)))
        await coach.fire("start")
        for _ in range(100):  # greet times out -> farewell, whose timeout fires farewell_done -> idle
            await asyncio.sleep(0.01)
            if coach.state == "idle":
                break
        names = [name for name, _, _ in model.entered]
        assert coach.state == "idle"
        assert names[-2:] == ["session_farewell", "idle"]
        await coach.close()
    run(main())


def test_timeout_fires_the_states_own_trigger(tmp_path):
    async def main():
        model = FakeSession(issue_at=None, praise_at=None)
        model.is_positioned, model.needs_enrollment = True, False
        only = "timeout: {seconds: 4, trigger: feedback_done}"
        coach = await built(model, load_behaviour(fast_copy(tmp_path, only=only)))
        await coach.fire("start")
        await coach.fire("person_seen")
        await coach.fire("rep_done")
        assert coach.state == "session_exercise_feedback"
        assert await until(lambda: coach.state == "session_exercise_rep")  # feedback_done came from the timer
        await coach.close()
    run(main())


def test_leaving_a_state_cancels_its_timeout(tmp_path):
    async def main():
        model = FakeSession()
        coach = await built(model, load_behaviour(fast_copy(tmp_path, seconds=0.05,
                                                              only="timeout: {seconds: 30, trigger: timeout}\n        \"on\":\n          person_seen:")))
        await coach.fire("start")
        timer = coach.timer()
        assert timer is not None and not timer.done()
        await coach.fire("person_seen")
        assert await until(timer.done)  # cancelled: it can no longer fire
        await asyncio.sleep(0)
        assert coach.state == "session_positioning"
        await coach.close()
    run(main())


def test_service_lost_pauses_and_service_back_resumes_where_it_was():
    async def main():
        model = FakeSession()
        coach = await built(model)
        for trigger in ("start", "person_seen", "positioned", "enrollment_done", "rep_done"):
            await coach.fire(trigger)
        assert coach.state == "session_exercise_feedback"
        await coach.fire("service_lost")
        assert coach.state == "paused"
        assert coach.history("paused") == "session_exercise_feedback"
        assert model.entered[-1][1] == "pause"
        await coach.fire("service_back")
        assert coach.state == "session_exercise_feedback"
        assert coach.history("paused") is None
        await coach.close()
    run(main())


def test_person_lost_waits_and_person_back_resumes_inside_the_session():
    async def main():
        model = FakeSession()
        coach = await built(model)
        for trigger in ("start", "person_seen", "positioned"):
            await coach.fire(trigger)
        assert coach.state == "session_enrollment"
        await coach.fire("person_lost")
        await coach.fire("service_lost")  # nested pauses keep their own histories
        await coach.fire("service_back")
        assert coach.state == "session_waiting"
        await coach.fire("person_back")
        assert coach.state == "session_enrollment"
        await coach.close()
    run(main())


def test_stop_ends_any_session_state_with_a_farewell():
    async def main():
        coach = await built(FakeSession())
        for trigger in ("start", "person_seen", "positioned", "enrollment_done"):
            await coach.fire(trigger)
        await coach.fire("stop")
        assert coach.state == "session_farewell"
        await coach.fire("stop")
        assert coach.state == "idle"
        await coach.close()
    run(main())


def test_events_fired_from_a_callback_are_queued_after_the_current_transition():
    class Eager(FakeSession):
        def __init__(self):
            super().__init__()
            self.coach = None
            self.states_at_hook: list[str] = []

        async def on_state(self, name, spec):
            super().on_state(name, spec)
            self.states_at_hook.append(self.state)
            if name == "session_greet":
                await self.coach.fire("person_seen")

    async def main():
        model = Eager()
        model.coach = await built(model)
        await model.coach.fire("start")
        assert model.coach.state == "session_positioning"
        assert model.states_at_hook[:2] == ["session_greet", "session_greet"]
        await model.coach.close()
    run(main())
