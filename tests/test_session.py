"""The coaching session on a FakeRobot and an in-memory bus, driven by a scripted feedback service."""
from __future__ import annotations

import asyncio
import dataclasses
from typing import Any

import numpy as np
import pytest

from adapters.memory_bus import InMemoryBus
from adapters.naoqi import NaoqiRobot
from adapters.robot import ARM_JOINTS, FakeRobot, Robot
from behaviours.loader import load_behaviour
from controller.records import rep_verdict
from controller.session import CoachSession
from gwr.body25 import GROUPS, JOINTS
from gwr.messages import key
from gwr.verdict import dominant_issue
from sim.pepper import SimulatedPepper

ROBOT = "r1"


class ScriptedService:
    """Answers control queries like the feedback service and lets a test emit its events."""

    def __init__(self, bus: InMemoryBus) -> None:
        self.bus, self.controls = bus, []
        self.events_key = key(ROBOT, "events")
        bus.declare_queryable(key(ROBOT, "control"), self._control)
        self.token = bus.declare_token(key(ROBOT, "service"))

    def _control(self, _k: str, request: dict) -> dict:
        self.controls.append(request["cmd"])
        return {"ok": True}

    def emit(self, event: str, **fields: Any) -> None:
        self.bus.publish(self.events_key, {"event": event, **fields})

    def positioning(self, ok: bool, offset: float | None = None) -> None:
        offset = (0.0 if ok else -0.2) if offset is None else offset
        self.emit("positioning", ok=ok, move=[] if ok else ["left"], centre={"offset": offset},
                  joints={"missing": []})

    def rep(self, n: int, red: dict[str, float] | None = None, tempo: float = 1.0) -> None:
        """A rep_done as the service sends it; its dominant issue by the service's rule (gwr.verdict)."""
        red = red or {}
        joints = {name: {"mean_error_px": 8.0 if red.get(name) else 1.0, "red_fraction": red.get(name, 0.0)}
                  for name in JOINTS}
        flagged = np.array([red.get(name, 0.0) >= 0.1 for name in JOINTS])
        frames = np.array([[red.get(name, 0.0) > k / 10 for name in JOINTS] for k in range(10)])
        dominant, _ = dominant_issue(frames, flagged, tempo > 1.5)
        self.emit("rep_done", rep=n, tempo=tempo, joints=joints, flagged=[JOINTS[j] for j in np.flatnonzero(flagged)],
                  dominant_issue=dominant)


ARMS = {j: 0.8 for j in GROUPS["arms"]}
LEGS = {j: 0.7 for j in GROUPS["legs"]}


def behaviour(**coaching: Any):
    b = load_behaviour()
    return dataclasses.replace(b, coaching=dataclasses.replace(b.coaching, **coaching))


async def settle(session: CoachSession, timeout: float = 10.0) -> None:
    """Until the session has nothing left to do: no trigger queued or being handled, no speech,
    gesture or control under way (a state's timer may be running). A robot over qi answers from
    another thread, so the loop also gets a moment for it between looks."""
    deadline = asyncio.get_running_loop().time() + timeout
    while True:
        for _ in range(5):
            await asyncio.sleep(0)
        if session.quiet():
            return
        assert asyncio.get_running_loop().time() < deadline, f"still busy in {session.machine.state}"
        await asyncio.sleep(0.001)


class Harness:
    def __init__(self, enrolled: bool = True, robot: Robot | None = None, **coaching: Any) -> None:
        self.bus = InMemoryBus()
        self.service = ScriptedService(self.bus)
        self.robot = robot or FakeRobot()
        self.published: list[dict] = []
        self.bus.subscribe(key(ROBOT, "events"), lambda k, p: self.published.append(p))
        self.session = CoachSession(behaviour(**coaching), self.robot, self.bus, robot_id=ROBOT, user="ana",
                                    enrolled=enrolled, tablet_url="http://127.0.0.1:8080/")

    async def __aenter__(self) -> Harness:  # noqa: PYI034
        await self.robot.connect()
        await self.session.open()
        await self.session.fire("start")
        await settle(self.session)
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            await self.session.close()
            await self.robot.close()
        finally:
            self.bus.close()

    async def positioned_in_exercise(self) -> None:
        self.service.positioning(True)
        self.service.positioning(True)  # twice in the same place: standing, not walking through
        await settle(self.session)
        if self.session.machine.state == "session_enrollment":
            self.service.emit("enrollment_done", profile_saved=True, triggered=True, first_frame_d_pose_px=20.0)
            await settle(self.session)
        assert self.session.machine.state == "session_exercise_rep"

    async def reps(self, *reds: dict[str, float] | None) -> None:
        start = self.session.count
        for i, red in enumerate(reds):
            self.service.rep(start + i + 1, red)
            await settle(self.session)

    def said(self) -> list[str]:
        return [c[1][0] for c in self.robot.calls if c[0] == "say"]


def run(coro):
    return asyncio.run(coro)


def test_clean_reps_are_praised_after_praise_every_reps():
    async def main():
        async with Harness(reps=10, praise_every=2) as h:
            await h.positioned_in_exercise()
            await h.reps(None)
            assert not any(s.startswith(("Great job", "Very good", "Excellent")) for s in h.said())
            await h.reps(None)
            praise = [s for s in h.said() if s.startswith(("Great job", "Very good", "Excellent"))]
            assert praise == ["Great job, ana!"]
            assert "session_praise" in h.session.record.states
            assert h.session.machine.state == "session_exercise_rep"
    run(main())


def test_persistent_issue_is_corrected_naming_the_body_part():
    async def main():
        async with Harness(reps=10, correct_after=2) as h:
            await h.positioned_in_exercise()
            await h.reps(ARMS)
            assert "session_correct" not in h.session.record.states  # once is not yet an issue
            await h.reps(ARMS)
            assert "Watch your arms." in h.said()
            assert h.session.record.states.count("session_correct") == 1
            assert h.session.record.reps[-1].feedback == ["That's 2.", "Watch your arms."]
    run(main())


def test_issue_that_changes_is_not_corrected_with_correct_after_two():
    async def main():
        async with Harness(reps=10, correct_after=2, praise_every=5) as h:
            await h.positioned_in_exercise()
            await h.reps(ARMS, LEGS, None)
            assert "session_correct" not in h.session.record.states
    run(main())


def test_correct_after_one_names_the_dominant_issue_of_each_rep():
    async def main():
        async with Harness(reps=10, correct_after=1, praise_every=5) as h:
            await h.positioned_in_exercise()
            await h.reps(ARMS, None, LEGS)
            corrections = [s for s in h.said() if "your" in s]
            assert corrections == ["Watch your arms.", "Careful with your legs, look at the red point on my tablet."]
            assert [r.flagged for r in h.session.record.reps] == [list(GROUPS["arms"]), [], sorted(
                GROUPS["legs"], key=JOINTS.index)]
    run(main())


def test_gestures_move_only_arm_joints():
    async def main():
        async with Harness(enrolled=False, reps=2, correct_after=1) as h:
            await h.positioned_in_exercise()
            await h.reps(ARMS, None)
            await settle(h.session)
            gestures = [c[1][0] for c in h.robot.calls if c[0] == "gesture"]
            assert len(gestures) >= 4  # wave, armraise, point, cheer / wave
            for g in gestures:
                assert g.names and set(g.names) <= set(ARM_JOINTS)
            assert {g["name"] for g in h.session.record.gestures} >= {"wave", "armraise", "point"}
    run(main())


def test_farewell_summarises_reps_main_issue_and_progress():
    async def main():
        async with Harness(reps=4, correct_after=1) as h:
            await h.positioned_in_exercise()
            await h.reps(ARMS, LEGS | ARMS, ARMS, None)  # the knees' rep is a legs rep: the root cause
            await settle(h.session)
            s = h.session.record.summary
            assert s["reps"] == 4 and s["main_issue"] == "arms" and s["main_issue_reps"] == 2
            assert s["first_rep_error_px"] > s["last_rep_error_px"] and s["progress_px"] > 0
            assert h.session.record.states[-2:] == ["session_farewell", "idle"]
            assert any(p["event"] == "summary" and p["main_issue"] == "arms" for p in h.published)
            assert h.service.controls[-1] == "stop"
            assert h.robot.tablet_url is None  # hidden at the end
    run(main())


def test_every_state_change_is_published_on_events_in_order():
    async def main():
        async with Harness(enrolled=False, reps=1) as h:
            h.service.positioning(False)
            await settle(h.session)
            await h.positioned_in_exercise()
            await h.reps(None)
            await settle(h.session)
            published = [p["state"] for p in h.published if p["event"] == "state"]
            assert published == h.session.record.states
            assert published[:4] == ["session", "session_greet", "session_positioning", "session_enrollment"]
            assert "session_exercise_feedback" in published and published[-1] == "idle"
    run(main())


def test_new_user_enrolls_and_the_profile_is_recorded_known_user_does_not():
    async def main():
        async with Harness(enrolled=False) as h:
            await h.positioned_in_exercise()
            assert h.service.controls[:2] == ["enroll", "start"]
            assert h.session.record.profile_saved
            assert any(s.startswith("First, do one slow squat") for s in h.said())
        async with Harness(enrolled=True) as h:
            await h.positioned_in_exercise()
            assert "session_enrollment" not in h.session.record.states
            assert h.service.controls == ["start"]
    run(main())


def test_rep_finished_while_pepper_talks_is_counted_later():
    async def main():
        async with Harness(reps=10) as h:
            await h.positioned_in_exercise()
            h.service.rep(1)
            h.service.rep(2)  # arrives while the machine is in feedback
            await settle(h.session, 80)
            assert h.session.count == 2
            assert h.said()[-2:] == ["1.", "That's 2."]
    run(main())


def test_service_loss_pauses_and_its_return_resumes_where_we_were():
    async def main():
        async with Harness(reps=10) as h:
            await h.positioned_in_exercise()
            h.service.token.close()
            await settle(h.session)
            assert h.session.machine.state == "paused"
            h.service.token = h.bus.declare_token(key(ROBOT, "service"))
            await settle(h.session)
            assert h.session.machine.state == "session_exercise_rep"
    run(main())


def test_head_touch_ends_the_session_with_farewell():
    async def main():
        async with Harness(reps=10) as h:
            await h.positioned_in_exercise()
            h.robot.touch()
            await settle(h.session)
            assert h.session.record.states[-2:] == ["session_farewell", "idle"]
    run(main())


def test_person_lost_waits_and_comes_back_to_the_rep():
    async def main():
        async with Harness(reps=10) as h:
            await h.positioned_in_exercise()
            h.service.emit("person_lost", seconds=1.0, mode="exercise")
            await settle(h.session)
            assert h.session.machine.state == "session_waiting"
            h.service.positioning(True)
            await settle(h.session)
            assert h.session.machine.state == "session_exercise_rep"
    run(main())


def test_rep_verdict_uses_the_issue_fraction_and_tempo():
    joints = {name: {"mean_error_px": 2.0, "red_fraction": 0.0} for name in JOINTS}
    joints["RWrist"]["red_fraction"] = 0.25
    event = {"joints": joints, "tempo": 0.5, "dominant_issue": "tempo"}
    assert rep_verdict(event, 1, 0.3).flagged == []
    low = rep_verdict(event, 1, 0.2)
    assert low.flagged == ["RWrist"] and low.issues == ["arms", "tempo"] and low.dominant == "tempo"


def test_unknown_language_is_refused():
    with pytest.raises(ValueError, match="language 'fr'"):
        CoachSession(load_behaviour(), FakeRobot(), InMemoryBus(), language="fr")


def test_walking_through_the_tolerance_is_not_yet_positioned():
    async def main():
        async with Harness(reps=10) as h:
            h.service.positioning(False, offset=-0.2)
            h.service.emit("positioning", ok=True, move=[], centre={"offset": -0.05}, joints={"missing": []})
            await settle(h.session)
            assert h.session.machine.state == "session_positioning"  # still moving: one verdict only
            h.service.emit("positioning", ok=True, move=[], centre={"offset": -0.002}, joints={"missing": []})
            await settle(h.session)
            assert h.session.machine.state == "session_positioning"  # moved 23 px since the last verdict
            h.service.emit("positioning", ok=True, move=[], centre={"offset": 0.0}, joints={"missing": []})
            await settle(h.session)
            assert h.session.machine.state == "session_exercise_rep"
    run(main())


@pytest.mark.parametrize("missing, then", [([], "session_enrollment"), (["LAnkle", "LBigToe"], "session_positioning")])
def test_after_a_hint_a_person_wholly_in_view_is_coached_where_they_stand(missing, then):
    """Turned a little and off-centre, but every joint seen: after the hint's timeout the session goes
    on (a person who cannot or will not move is coached all the same); a body cut off is asked again."""
    async def main():
        async with Harness(enrolled=False, reps=10) as h:
            h.service.emit("positioning", ok=False, move=["turn left"], centre={"offset": 0.03},
                           joints={"missing": missing})
            await settle(h.session)
            assert h.session.machine.state == "session_positioning"
            h.session.enqueue("timeout")  # the state's timer
            await settle(h.session)
            assert h.session.machine.state == then
    run(main())


def test_positioning_of_an_empty_picture_does_not_count_as_a_person():
    async def main():
        async with Harness(reps=10) as h:
            h.service.emit("positioning", ok=False, move=[], centre={"offset": None},
                           joints={"missing": list(JOINTS)})
            await settle(h.session)
            assert h.session.machine.state == "session_greet" and not h.session.visible
    run(main())


def test_head_touch_over_qi_ends_the_session_with_farewell():
    async def main():
        with SimulatedPepper() as pepper:
            async with Harness(reps=10, robot=NaoqiRobot(pepper.url)) as h:
                await h.positioned_in_exercise()
                await h.reps(None)
                pepper.touch_head("MiddleTactilTouched")
                for _ in range(100):
                    if h.session.machine.state == "idle":
                        break
                    await asyncio.sleep(0.01)
                assert h.session.record.states[-2:] == ["session_farewell", "idle"]
                assert {"event": "touch", "sensor": "MiddleTactilTouched"} in h.session.record.events
                said = [c.args[0] for c in pepper.calls_to("ALTextToSpeech", "say")]
                assert said[-1] == h.session.record.said[-1] and said[-1].startswith("Well done, ana! You did one squat.")
    run(main())


def test_a_known_user_whose_body_changed_enrolls_again_once():
    async def main():
        async with Harness(enrolled=True, reps=10) as h:
            await h.positioned_in_exercise()
            h.service.emit("selected", user="ana", first_frame_d_pose_px=22.5, learning_needed=True)
            await settle(h.session)
            assert h.session.machine.state == "session_enrollment" and h.session.needs_enrollment
            assert h.service.controls == ["start", "enroll"]
            h.service.emit("enrollment_done", profile_saved=True, triggered=True, first_frame_d_pose_px=22.5)
            await settle(h.session)
            assert h.session.machine.state == "session_exercise_rep" and not h.session.needs_enrollment
            h.service.emit("selected", user="ana", first_frame_d_pose_px=30.0, learning_needed=True)
            await settle(h.session)
            assert h.session.machine.state == "session_exercise_rep"  # once per session, no loop
            assert h.session.record.enrollment["profile_saved"] is True
    run(main())


def test_a_user_enrolled_in_this_session_is_not_enrolled_again():
    async def main():
        async with Harness(enrolled=False, reps=10) as h:
            await h.positioned_in_exercise()
            assert h.service.controls == ["enroll", "start"]
            h.service.emit("selected", user="ana", first_frame_d_pose_px=4.3, learning_needed=True,
                           learning_rule="RWrist 12.3 px > 10 px on the first frame (any_joint rule; mean 4.3 px)")
            await settle(h.session)
            assert h.session.machine.state == "session_exercise_rep" and h.service.controls == ["enroll", "start"]
            assert sum(s.startswith("First, do one slow squat") for s in h.said()) == 1
    run(main())


def test_a_known_user_who_still_fits_is_not_enrolled_again():
    async def main():
        async with Harness(enrolled=True, reps=10) as h:
            await h.positioned_in_exercise()
            h.service.emit("selected", user="ana", first_frame_d_pose_px=6.0, learning_needed=False)
            h.service.emit("selected", user="ana", first_frame_d_pose_px=40.0, learning_needed=False)  # the service decides
            h.service.emit("selected", user="ana", first_frame_d_pose_px=40.0)  # no verdict: no re-enrolment
            await settle(h.session)
            assert h.session.machine.state == "session_exercise_rep" and h.service.controls == ["start"]
    run(main())


@pytest.mark.parametrize(("language", "move", "words"), [
    ("en", "left", "step to your left"), ("en", "back", "step back"), ("de", "right", "nach rechts"),
    ("de", "closer", "näher")])
def test_the_position_hint_says_which_way_to_move(language, move, words):
    async def main():
        async with Harness(reps=10) as h:
            h.session.language = language
            h.service.emit("positioning", ok=False, move=[move], centre={"offset": -0.2}, joints={"missing": []})
            await settle(h.session)
            assert h.session.machine.state == "session_positioning"
            hint = h.said()[-1]
            assert words in hint and "{" not in hint
    run(main())


def test_one_squat_left_is_said_in_the_singular():
    async def main():
        async with Harness(reps=2, praise_every=1, correct_after=5) as h:
            await h.positioned_in_exercise()
            await h.reps(None)
            await settle(h.session)
            assert "Let's go: one squat to do." in h.said() or "Keep going, one more." in h.said()
            assert not any("1 squats" in s or "1 more" in s for s in h.said())
    run(main())


def test_the_tablet_instruction_reads_steps_and_turns() -> None:
    from controller.events import instruction as _instruction
    assert _instruction(["left"]) == "Step left"
    assert _instruction(["back", "turn right"]) == "Step back, turn right"
    assert _instruction(["turn left"]) == "Turn left"


def test_every_direction_of_the_service_has_a_phrase_in_each_language() -> None:
    from behaviours.loader import load_behaviour
    from gwr import positioning
    behaviour = load_behaviour()
    directions = {"left", "right", "back", "closer", "turn left", "turn right"}
    source = open(positioning.__file__, encoding="utf-8").read()
    for d in directions:
        assert f'"{d}"' in source  # the service can say it ...
        key = "move_" + d.replace(" ", "_")
        for language in ("en", "de"):  # ... and Pepper can put it in words
            assert behaviour.phrases[key].texts[language], (key, language)


def test_the_services_dominant_issue_is_spoken_only_when_it_is_persistent_enough_or_the_tempo():
    joints = {name: {"mean_error_px": 1.0, "red_fraction": 0.0} for name in JOINTS}
    joints["RWrist"] = {"mean_error_px": 4.0, "red_fraction": 0.15}  # red in 15 % of the frames
    brief = rep_verdict({"joints": joints, "dominant_issue": "arms", "tempo": 1.0}, 1, issue_fraction=0.3)
    assert brief.flagged == [] and brief.issues == [] and brief.dominant is None
    lasting = rep_verdict({"joints": joints, "dominant_issue": "arms", "tempo": 1.0}, 1, issue_fraction=0.1)
    assert lasting.issues == ["arms"] and lasting.dominant == "arms"
    fast = rep_verdict({"joints": joints, "dominant_issue": "tempo", "tempo": 1.7}, 1, issue_fraction=0.3)
    assert fast.issues == ["tempo"] and fast.dominant == "tempo"
