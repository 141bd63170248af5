"""The feedback service on the in-memory bus: reps, tempo, issues, enrolment, positioning, errors."""
from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import gwr.spikes
from adapters.memory_bus import InMemoryBus
from gwr.body25 import INDEX, JOINTS
from gwr.live import RobotState
from gwr.messages import Feedback, key
from gwr.params import GWRParams
from gwr.phase import PhaseReference
from gwr.positioning import check_positioning
from gwr.service import LOST_AFTER_S, FeedbackService
from gwr.stillness import STILL_FRAMES, StillnessGate
from gwr.subnode import SubnodeGWR
from sim.avatars import make_avatar
from sim.camera import View
from sim.dataset import generate

FPS = 30.0
# Another build than the expert's (a body only shorter or taller is scaled to the trajectory's).
OTHER = make_avatar("other", 1.62, 25.0, leg_ratio=1.12, arm_ratio=0.85, shoulder_ratio=1.15, hip_ratio=1.2)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One trained model per module; each test loads its own copy (enrolment changes it)."""
    from gwr.store import save_model
    model = SubnodeGWR(random_state=0, selection="user", learning_trigger="any_joint").fit(generate("01", "correct"))
    return save_model(model, tmp_path_factory.mktemp("model") / "model.npz")


@pytest.fixture
def model(model_file: Path) -> SubnodeGWR:
    from gwr.store import load_model
    return load_model(model_file)


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Robot:
    """One robot on the bus: publishes poses, records its feedback and events."""

    def __init__(self, bus: InMemoryBus, robot: str, clock: Clock) -> None:
        self.bus, self.robot, self.clock = bus, robot, clock
        self.feedback: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []
        self.seq = 0
        bus.subscribe(key(robot, "feedback"), lambda _k, p: self.feedback.append(p))
        bus.subscribe(key(robot, "events"), lambda _k, p: self.events.append(p))

    def control(self, **request: Any) -> dict[str, Any]:
        (reply,) = self.bus.query_sync(key(self.robot, "control"), request, 2.0)
        return reply

    def send(self, keypoints: np.ndarray) -> None:
        for kp in keypoints:
            self.seq += 1
            self.clock.now += 1.0 / FPS
            self.bus.publish(key(self.robot, "pose"), {
                "seq": self.seq, "stamp": self.clock.now, "width": 480, "height": 320,
                "keypoints": np.asarray(kp).tolist()})

    def named(self, name: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e["event"] == name]


@pytest.fixture
def bus() -> Iterator[InMemoryBus]:
    b = InMemoryBus()
    yield b
    b.close()


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def service(bus: InMemoryBus, model: SubnodeGWR, clock: Clock, tmp_path: Path) -> Iterator[FeedbackService]:
    svc = FeedbackService(bus, model, ["r1", "r2"], data_dir=tmp_path, clock=clock, threaded=False).start()
    yield svc
    svc.close()


@pytest.fixture
def r1(bus: InMemoryBus, clock: Clock, service: FeedbackService) -> Robot:
    return Robot(bus, "r1", clock)


def performance(avatar: str, execution: str, reps: int) -> np.ndarray:
    """``reps`` repetitions back to back, each standing at its start and end."""
    return np.concatenate([generate(avatar, execution) for _ in range(reps)])


def red_frames(feedback: list[dict[str, Any]]) -> int:
    return sum(any(f["joint_red"]) for f in feedback)


# --------------------------------------------------------------------------- reps and tempo
def test_counts_each_rep_of_a_performance_and_answers_every_pose(r1: Robot) -> None:
    assert r1.control(cmd="start", user="", exercise="squat")["ok"] is True
    r1.send(performance("01", "correct", 3))
    done = r1.named("rep_done")
    assert [e["rep"] for e in done] == [1, 2, 3]
    assert len(r1.feedback) == 300
    assert [f["seq"] for f in r1.feedback] == list(range(1, 301))
    assert r1.feedback[-1]["rep"] == 3
    for e in done:
        assert e["dominant_issue"] is None and e["flagged"] == []
        assert 0.9 <= e["tempo"] <= 1.1
        assert set(e["joints"]) == set(JOINTS)


def test_feedback_messages_follow_the_wire_contract(r1: Robot) -> None:
    r1.control(cmd="start")
    r1.send(performance("01", "arms", 1))
    for payload in r1.feedback:
        fb = Feedback.from_dict(payload)
        assert len(fb.joint_error_px) == 25 and len(fb.joint_red) == 25
        assert 0.0 <= fb.phase <= 1.0 and fb.tempo >= 0.0
        assert fb.flagged == [JOINTS[j] for j in range(25) if fb.joint_red[j]]
    assert max(f["phase"] for f in r1.feedback) > 0.5  # past the bottom of the squat (step T/2)


def test_a_rep_done_too_fast_has_its_tempo_above_the_threshold_and_tempo_as_its_issue(r1: Robot,
                                                                                     model: SubnodeGWR) -> None:
    r1.control(cmd="start")
    r1.send(performance("01", "speed", 2))
    done = r1.named("rep_done")
    assert len(done) == 2
    for e in done:  # the rep in 60 % of the expert's time: tempo 1/0.6
        assert e["tempo"] == pytest.approx(1 / 0.6, rel=0.05) and e["tempo"] > model.params_.too_fast_tempo
        assert e["too_fast"] is True and e["dominant_issue"] == "tempo"


@pytest.mark.parametrize(("execution", "issue"), [("arms", "arms"), ("head", "head"), ("legs", "legs")])
def test_the_dominant_issue_names_the_body_part_done_wrong(r1: Robot, execution: str, issue: str) -> None:
    r1.control(cmd="start")
    r1.send(performance("01", execution, 1))
    (done,) = r1.named("rep_done")
    assert done["dominant_issue"] == issue


def test_the_trajectory_s_rep_landmarks_lie_inside_it_in_order(model: SubnodeGWR) -> None:
    ref = PhaseReference(model.reference_poses("squat"), model.exercise_fps("squat"))
    assert 0 < ref.leave_step < ref.start_step < ref.peak_step < ref.finish_step < ref.return_step < ref.n_steps - 1
    assert ref.excursion_px > 20.0


# --------------------------------------------------------------------------- enrolment
def test_enrolment_makes_a_different_body_s_correct_reps_clean(r1: Robot, tmp_path: Path,
                                                              bus: InMemoryBus, model_file: Path,
                                                              clock: Clock) -> None:
    r1.control(cmd="start", user="ana")
    r1.send(np.concatenate([np.repeat(performance(OTHER, "correct", 1)[:1], 60, axis=0),
                            performance(OTHER, "correct", 1)]))  # two seconds' standing: the wobble measured
    assert red_frames(r1.feedback) > 50  # the expert's trajectory does not fit this body
    r1.control(cmd="stop")

    reply = r1.control(cmd="enroll", user="ana", exercise="squat")
    assert reply["ok"] is True
    r1.send(performance(OTHER, "correct", 1))
    (done,) = r1.named("enrollment_done")
    assert done["user"] == "ana" and done["triggered"] is True and done["profile_saved"] is True
    assert done["first_frame_d_pose_px"] > 2.0
    assert (tmp_path / "profiles" / "ana.npz").is_file()

    r1.feedback.clear()
    assert r1.control(cmd="start", user="ana")["enrolled"] is True
    r1.send(performance(OTHER, "correct", 2))
    assert len(r1.feedback) == 200 and red_frames(r1.feedback) == 0
    assert [e["rep"] for e in r1.named("rep_done")][-2:] == [1, 2]  # counted afresh from start

    # A new service process finds the profile on disk at the user's next start.
    from gwr.store import load_model
    other_bus = InMemoryBus()
    try:
        with FeedbackService(other_bus, load_model(model_file), ["r9"], data_dir=tmp_path,
                             clock=clock, threaded=False):
            r9 = Robot(other_bus, "r9", clock)
            assert r9.control(cmd="start", user="ana")["enrolled"] is True
            r9.send(performance(OTHER, "correct", 1))
            assert red_frames(r9.feedback) == 0
    finally:
        other_bus.close()


def test_enrolment_ignores_poses_until_the_person_has_done_one_full_rep(r1: Robot) -> None:
    r1.control(cmd="enroll", user="bo")
    r1.send(generate("04", "correct")[:50])  # half a rep
    assert r1.named("enrollment_done") == [] and r1.feedback == []
    r1.send(generate("04", "correct")[50:])
    assert len(r1.named("enrollment_done")) == 1


# --------------------------------------------------------------------------- selection on a still frame
WALK_FRAMES = 20


def walk_in(avatar: str, from_m: float = 0.6) -> np.ndarray:
    """The person walking from ``from_m`` metres left of the centre to the centre, standing upright."""
    return np.stack([generate(avatar, "correct", View("walk", shift_left_m=float(s)), n_frames=10)[0]
                     for s in np.linspace(from_m, 0.0, WALK_FRAMES)])


def test_enrolment_of_a_person_walking_into_place_selects_on_the_still_frame_and_completes(r1: Robot) -> None:
    r1.control(cmd="enroll", user="dee")
    r1.send(walk_in("04"))
    assert r1.named("selected") == []  # still walking: nothing selected yet
    r1.send(performance("04", "correct", 1))  # stands still at the centre, then squats
    (selected,) = r1.named("selected")
    assert WALK_FRAMES < selected["seq"] <= WALK_FRAMES + STILL_FRAMES + 1
    assert selected["user"] == "dee" and selected["mode"] == "enroll"
    (done,) = r1.named("enrollment_done")
    assert done["triggered"] is True  # 04's proportions differ from the expert's (a joint > 5 px)


def test_a_person_who_stood_still_before_the_enroll_and_squats_at_once_is_enrolled(r1: Robot) -> None:
    """Pepper asks for the squat and the person starts at once, before the service had the
    ``enroll`` and six still frames after it: the still frames just before it count."""
    rep = generate("04", "correct")
    moving = np.flatnonzero(np.abs(rep[:, :, :2] - rep[0, :, :2]).max(axis=(1, 2)) > 0.5)[0]
    r1.send(np.repeat(rep[:1], 10, axis=0))  # idle: standing in place while Pepper speaks
    r1.control(cmd="enroll", user="dee")
    r1.send(rep[moving - 1:])  # one standing pose, then straight down
    r1.send(np.repeat(rep[-1:], 10, axis=0))
    (selected,) = r1.named("selected")
    assert selected["mode"] == "enroll" and selected["seq"] == 11  # the first pose after the control
    assert len(r1.named("enrollment_done")) == 1


def test_the_poses_from_before_a_control_come_first_in_the_persons_recent_poses() -> None:
    """An enrolment starts with the person's recent poses: they must stay in the order received."""
    standing = generate("04", "correct")[0]
    st = RobotState("r1", still=StillnessGate())
    for t in range(10):
        st.recent_raw.append((standing, float(t)))
    st.reset("enroll", "dee", "squat")
    st.recent_raw.append((standing, 10.0))  # the first pose after the control, as the service keeps it
    st.stood_before(standing, GWRParams().d_pose_px)
    stamps = [t for _, t in st.recent_raw]
    assert stamps == sorted(stamps) and stamps[-1] == 10.0 and len(stamps) == st.recent_raw.maxlen


def test_poses_from_before_a_control_do_not_count_when_the_person_stands_otherwise(r1: Robot) -> None:
    rep = generate("04", "correct")
    r1.send(np.repeat(rep[:1], 10, axis=0))
    r1.control(cmd="enroll", user="dee")
    other = rep[:30].copy()
    other[:, INDEX["RWrist"], 0] += 7.0  # a hand held otherwise than a moment ago
    r1.send(other)
    (selected,) = r1.named("selected")
    assert selected["seq"] == 10 + STILL_FRAMES + 1  # six still frames of its own, as without the poses before


def test_exercise_after_walking_in_counts_the_rep(r1: Robot) -> None:
    r1.control(cmd="start")
    r1.send(walk_in("01"))
    r1.send(performance("01", "correct", 1))
    assert [e["rep"] for e in r1.named("rep_done")] == [1]
    assert len(r1.feedback) == WALK_FRAMES + 100  # every pose answered, before the selection too


def test_keypoint_jitter_of_a_person_standing_still_is_not_motion(r1: Robot) -> None:
    r1.control(cmd="start")
    r1.send(generate("01", "correct", jitter_px=1.0, seed=3))
    (selected,) = r1.named("selected")
    assert selected["seq"] == STILL_FRAMES + 1
    assert [e["rep"] for e in r1.named("rep_done")] == [1]


def test_selected_event_says_when_a_known_user_s_body_no_longer_fits(r1: Robot) -> None:
    r1.control(cmd="enroll", user="eve")
    r1.send(performance(OTHER, "correct", 1))
    r1.events.clear()
    r1.control(cmd="start", user="eve")
    r1.send(generate(OTHER, "correct")[:10])
    (same,) = r1.named("selected")
    assert same["followed"] == "eve" and same["learning_needed"] is False
    assert same["first_frame_d_pose_px"] < 1.0
    r1.control(cmd="stop")
    r1.control(cmd="start", user="eve")
    r1.send(generate("01", "correct")[:10])  # eve's body changed: now the expert's
    changed = r1.named("selected")[-1]
    assert changed["followed"] == "eve" and changed["learning_needed"] is True
    assert "any_joint" in changed["learning_rule"] and changed["first_frame_d_pose_px"] > 2.0


def test_a_known_user_standing_a_little_differently_is_not_enrolled_again(r1: Robot) -> None:
    """One joint 7 px off (a hand held otherwise) is how a person stands another day, not a new body."""
    r1.control(cmd="enroll", user="eve")
    r1.send(performance(OTHER, "correct", 1))
    r1.events.clear()
    r1.control(cmd="start", user="eve")
    today = generate(OTHER, "correct")[:10].copy()
    today[:, INDEX["RWrist"], 0] += 7.0
    r1.send(today)
    (selected,) = r1.named("selected")
    assert selected["followed"] == "eve" and selected["learning_needed"] is False
    assert selected["max_joint_px"] > 5.0


def test_stillness_gate_waits_for_consecutive_still_usable_frames() -> None:
    still = generate("01", "correct")[0]
    gate = StillnessGate(frames=3, px_per_frame=1.5)
    assert [gate.update(still) for _ in range(4)] == [False, False, False, True]
    assert gate.update(None) is False  # an unusable frame starts the count again
    assert [gate.update(still) for _ in range(4)] == [False, False, False, True]
    walking = walk_in("01")
    gate.reset()
    assert not any(gate.update(kp) for kp in walking[:-1])
    assert gate.speed > 1.5
    assert StillnessGate(frames=0).update(walking[0]) is True


@pytest.mark.parametrize(("fps", "needed"), [(30.0, 6), (15.0, 4), (10.0, 3), (3.0, 3), (None, 6)])
def test_below_30_fps_the_stillness_gate_waits_as_long_not_as_many_frames(fps: float | None, needed: int) -> None:
    """STILL_FRAMES steps are 1/6 s at 30 fps; a camera at 3 fps (a busy estimator) would need 2 s of
    standing, more than a person stands before a squat. The gate waits 1/6 s in at least 3 frames,
    its window the latest frames covering it; poses without stamps count frames as before."""
    still = generate("01", "correct")[0]
    gate = StillnessGate()
    verdicts = [gate.update(still, None if fps is None else 100.0 + i / fps) for i in range(10)]
    assert verdicts.index(True) == needed - 1 and all(verdicts[needed - 1:])
    assert len(gate.window) == needed
    if fps is not None:
        assert gate.frame_s == pytest.approx(1.0 / fps)


@pytest.mark.parametrize(("frames", "speed"), [(-1, 1.5), (2.5, 1.5), (True, 1.5), (5, 0.0), (5, float("nan"))])
def test_bad_stillness_settings_are_refused_with_their_name(bus: InMemoryBus, model: SubnodeGWR,
                                                            frames: Any, speed: float) -> None:
    with pytest.raises(ValueError, match="still_"):
        FeedbackService(bus, model, ["r1"], threaded=False, still_frames=frames, still_px_per_frame=speed)


# --------------------------------------------------------------------------- time
def test_person_lost_once_after_one_second_without_a_usable_pose(r1: Robot, service: FeedbackService,
                                                                 clock: Clock) -> None:
    r1.control(cmd="start")
    r1.send(generate("01", "correct")[:30])
    seen = clock.now
    empty = np.zeros((10, 25, 3))
    r1.send(empty)  # frames with nobody in them do not count as seeing the person
    service.tick(seen + LOST_AFTER_S - 0.05)
    assert r1.named("person_lost") == []
    service.tick(seen + LOST_AFTER_S)
    service.tick(seen + LOST_AFTER_S + 0.5)
    assert len(r1.named("person_lost")) == 1
    r1.send(generate("01", "correct")[:5])  # back: lost again only after another second
    service.tick(clock.now + 0.5)
    assert len(r1.named("person_lost")) == 1


def test_a_rep_interrupted_by_losing_the_person_is_not_counted(r1: Robot, service: FeedbackService,
                                                               clock: Clock) -> None:
    r1.control(cmd="start")
    r1.send(generate("01", "correct")[:45])  # down in the squat
    service.tick(clock.now + 2.0)
    clock.now += 2.0
    r1.send(performance("01", "correct", 1))
    assert [e["rep"] for e in r1.named("rep_done")] == [1]


def test_positioning_events_at_least_twice_a_second_while_idle_only(r1: Robot, service: FeedbackService,
                                                                    clock: Clock) -> None:
    start = clock.now
    for i in range(20):  # 20 poses and timer ticks over 1 s
        r1.send(generate("01", "correct")[:1])
        service.tick(start + 0.05 * (i + 1))
    positioning = r1.named("positioning")
    assert len(positioning) >= 2
    assert positioning[-1]["ok"] is True and positioning[-1]["move"] == []
    r1.control(cmd="start")
    n = len(positioning)
    for i in range(20):
        r1.send(generate("01", "correct")[:1])
        service.tick(clock.now)
    assert len(r1.named("positioning")) == n


def _standing() -> np.ndarray:
    return generate("01", "correct")[0].copy()


def test_positioning_says_which_way_to_move() -> None:
    kp = _standing()
    assert check_positioning(kp, 480, 320).ok

    left = kp.copy()
    left[:, 0] -= 120  # on the image's left: the person's right
    v = check_positioning(left, 480, 320)
    assert not v.ok and v.centre_move == "left"
    right = kp.copy()
    right[:, 0] += 120
    assert check_positioning(right, 480, 320).centre_move == "right"

    small = kp.copy()
    centre = small[:, :2].mean(axis=0)
    small[:, :2] = centre + 0.5 * (small[:, :2] - centre)
    v = check_positioning(small, 480, 320)
    assert v.size_move == "closer" and v.centre_move is None

    big = kp.copy()
    big[:, 1] = centre[1] + 1.3 * (big[:, 1] - centre[1])
    assert check_positioning(big, 480, 320).size_move == "back"

    cut = kp.copy()
    for name in ("RAnkle", "RHeel", "RBigToe"):
        cut[INDEX[name], 2] = 0.2  # below the confidence threshold
    v = check_positioning(cut, 480, 320)
    assert not v.ok and v.missing == sorted(["RAnkle", "RHeel", "RBigToe"], key=JOINTS.index)
    assert v.missing_move == "back"


def _placed(avatar: str, yaw_cw_deg: float = 0.0, shift_left_m: float = 0.0) -> np.ndarray:
    """A standing avatar turned clockwise seen from above and shifted to the image's left (sim.camera)."""
    return generate(avatar, "correct", View("placed", yaw_cw_deg, shift_left_m), n_frames=10)[0]


@pytest.mark.parametrize("avatar", ["01", "04", "07"])  # tallest, shortest, another short build
@pytest.mark.parametrize("view", ["centered", "rotated", "translated", "rotated_translated"])
def test_positioning_accepts_the_paper_s_5_cm_and_5_degree_views(avatar: str, view: str) -> None:
    v = check_positioning(generate(avatar, "correct", view, n_frames=10)[0], 480, 320)
    assert v.ok and v.moves == []


@pytest.mark.parametrize("avatar", ["01", "04"])
@pytest.mark.parametrize(("shift_m", "move"), [(0.10, "left"), (-0.10, "right")])
def test_positioning_10_cm_off_centre_says_which_way_to_step(avatar: str, shift_m: float, move: str) -> None:
    v = check_positioning(_placed(avatar, shift_left_m=shift_m), 480, 320)
    assert not v.ok and v.moves == [move]
    assert v.centre_offset_m == pytest.approx(-shift_m, rel=0.15)  # metres from the body's own height


@pytest.mark.parametrize("avatar", ["01", "04"])
@pytest.mark.parametrize(("yaw", "move"), [(20.0, "turn left"), (-20.0, "turn right")])
def test_positioning_clearly_rotated_says_which_way_to_turn(avatar: str, yaw: float, move: str) -> None:
    v = check_positioning(_placed(avatar, yaw_cw_deg=yaw), 480, 320)
    assert not v.ok and v.moves == [move] and v.centre_move is None
    assert v.yaw_deg == pytest.approx(yaw, abs=1.0)
    assert v.to_dict()["rotation"] == {"ok": False, "yaw_deg": round(v.yaw_deg, 2), "move": move}


def test_positioning_rotation_tolerance_is_configurable_and_missing_feet_leave_it_unjudged() -> None:
    turned = _placed("01", yaw_cw_deg=5.0)
    assert check_positioning(turned, 480, 320, rotation_tolerance_deg=4.0).moves == ["turn left"]
    assert check_positioning(turned, 480, 320, rotation_tolerance_deg=6.0).ok
    off = _placed("01", shift_left_m=0.05)
    assert check_positioning(off, 480, 320, centre_tolerance_m=0.03).moves == ["left"]
    no_toes = turned.copy()
    no_toes[INDEX["LBigToe"], 2] = 0.0
    v = check_positioning(no_toes, 480, 320)
    assert v.yaw_deg is None and v.turn_move is None and not v.ok and v.missing == ["LBigToe"]


def test_positioning_event_carries_the_directions(r1: Robot, service: FeedbackService, clock: Clock) -> None:
    kp = _standing()
    kp[:, 0] += 120
    r1.send(kp[None])
    service.tick(clock.now)
    (event,) = r1.named("positioning")
    assert event["ok"] is False and event["move"] == ["right"]
    assert event["centre"]["move"] == "right" and event["joints"]["missing"] == []
    assert event["centre"]["offset_m"] > 0.075 and event["rotation"]["ok"] is True


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("request_", [
    {"cmd": "jump"}, {}, {"cmd": "start", "exercise": "pushup"}, {"cmd": "start", "user": "../../etc/passwd"},
    {"cmd": "enroll"}, {"cmd": "enroll", "user": ""}, {"cmd": "start", "user": 7}, {"cmd": ["start"]},
])
def test_bad_control_requests_get_an_error_reply(bus: InMemoryBus, service: FeedbackService,
                                                 request_: Any) -> None:
    (reply,) = bus.query_sync(key("r1", "control"), request_, 2.0)
    assert reply["ok"] is False
    assert isinstance(reply["error"], str) and reply["error"]
    assert service.stats("r1")["control_errors"] == 1
    assert service.robots["r1"].mode == "idle"


@pytest.mark.parametrize("raw", [b"start", b'["start"]', b"\xff\xfe", b'{"cmd": NaN}'])
def test_control_requests_that_are_not_json_objects_get_an_error_reply(bus: InMemoryBus,
                                                                       service: FeedbackService,
                                                                       raw: bytes) -> None:
    (reply,) = bus.query_raw(key("r1", "control"), raw, 2.0)
    answer = json.loads(reply)
    assert answer["ok"] is False and answer["error"]
    assert service.robots["r1"].mode == "idle"


def test_stop_replies_with_the_reps_done(r1: Robot) -> None:
    r1.control(cmd="start")
    r1.send(performance("01", "correct", 2))
    assert r1.control(cmd="stop") == {"ok": True, "reps": 2, "was": "exercise"}
    n = len(r1.feedback)
    r1.send(performance("01", "correct", 1))
    assert len(r1.feedback) == n  # no feedback once stopped


@pytest.mark.parametrize("payload", [
    {}, {"seq": 1, "stamp": 0.0, "width": 480, "height": 320},
    {"seq": 1, "stamp": 0.0, "width": 480, "height": 320, "keypoints": [[0, 0, 1]] * 24},
    {"seq": 1, "stamp": 0.0, "width": 480, "height": 320, "keypoints": [["a", 0, 1]] * 25},
    {"seq": 1, "stamp": 0.0, "width": 0, "height": 320, "keypoints": [[0, 0, 1]] * 25},
    {"seq": 1, "stamp": 0.0, "width": 480, "height": 320, "keypoints": [[0, 0, 2]] * 25},
    {"seq": "1", "stamp": 0.0, "width": 480, "height": 320, "keypoints": [[0, 0, 1]] * 25},
    {"seq": 1, "stamp": 0.0, "width": 480, "height": 320, "keypoints": [[True, 0, 1]] * 25},
    {"seq": 1, "stamp": 0.0, "width": 480, "height": 320, "keypoints": [["1.5", 0, 1]] * 25},
])
def test_bad_poses_are_dropped_and_counted(r1: Robot, bus: InMemoryBus, service: FeedbackService,
                                           payload: Any) -> None:
    r1.control(cmd="start")
    bus.publish(key("r1", "pose"), payload)
    assert r1.feedback == []
    stats = service.stats("r1")
    assert stats["dropped"] == 1 and stats["poses_in"] == 1
    r1.send(generate("01", "correct")[:3])
    assert len(r1.feedback) == 3


def test_pose_payloads_that_are_not_json_objects_never_reach_the_service(r1: Robot, bus: InMemoryBus,
                                                                         service: FeedbackService) -> None:
    r1.control(cmd="start")
    for raw in (b"pose", b"[1, 2]", b'{"seq": NaN}'):
        bus.put_raw(key("r1", "pose"), raw)
    assert bus.dropped == 3 and service.stats("r1")["poses_in"] == 0
    r1.send(generate("01", "correct")[:2])
    assert len(r1.feedback) == 2


def test_a_pose_in_another_frame_size_is_scaled_to_the_model_s(r1: Robot, bus: InMemoryBus) -> None:
    r1.control(cmd="start")
    kp = _standing()
    kp[:, :2] *= 2.0
    bus.publish(key("r1", "pose"), {"seq": 1, "stamp": 0.0, "width": 960, "height": 640,
                                    "keypoints": kp.tolist()})
    (fb,) = r1.feedback
    assert not any(fb["joint_red"]) and fb["d_pose_px"] < 1.0


# --------------------------------------------------------------------------- many robots
def test_robots_are_independent(bus: InMemoryBus, service: FeedbackService, clock: Clock) -> None:
    a, b = Robot(bus, "r1", clock), Robot(bus, "r2", clock)
    a.control(cmd="start")
    a.send(performance("01", "correct", 1))
    b.send(performance("01", "correct", 1))
    assert len(a.feedback) == 100 and b.feedback == []
    assert service.stats("r2")["poses_in"] == 100 and service.stats("r2")["feedback_out"] == 0


def test_threaded_worker_batches_robots_and_keeps_each_robot_s_order(model: SubnodeGWR, clock: Clock) -> None:
    """Eight robots sending at once from their own threads, each stamping with its own camera's
    clock (a clock shared by the senders gave a robot whose thread the others starved stamp gaps of
    4-7 s inside a rep under load, and a third rep)."""
    bus = InMemoryBus()
    robots = [f"r{i}" for i in range(8)]
    try:
        with FeedbackService(bus, model, robots, clock=clock, threaded=True) as svc:
            fleet = [Robot(bus, r, Clock()) for r in robots]
            for robot in fleet:
                assert robot.control(cmd="start")["ok"]
            frames = performance("01", "correct", 2)
            senders = [threading.Thread(target=robot.send, args=(frames,)) for robot in fleet]
            for t in senders:
                t.start()
            for t in senders:
                t.join()
        for robot in fleet:  # close() drained the queue
            assert [f["seq"] for f in robot.feedback] == list(range(1, 201))
            assert [e["rep"] for e in robot.named("rep_done")] == [1, 2]
        assert sum(svc.stats(r)["feedback_out"] for r in robots) == 8 * 200
    finally:
        bus.close()


def test_liveliness_token_per_robot_while_the_service_runs(model: SubnodeGWR) -> None:
    bus = InMemoryBus()
    changes: list[tuple[str, bool]] = []
    try:
        bus.watch_liveliness("coach/*/service", lambda k, alive: changes.append((k, alive)))
        svc = FeedbackService(bus, model, ["r1", "r2"], threaded=False).start()
        assert sorted(k for k, alive in changes if alive) == ["coach/r1/service", "coach/r2/service"]
        svc.close()
        assert sorted(k for k, alive in changes if not alive) == ["coach/r1/service", "coach/r2/service"]
    finally:
        bus.close()


def test_session_history_is_flushed_to_the_profile_on_close(bus: InMemoryBus, model: SubnodeGWR,
                                                            clock: Clock, tmp_path: Path) -> None:
    from gwr.store import load_profile
    svc = FeedbackService(bus, model, ["r1"], data_dir=tmp_path, clock=clock, threaded=False).start()
    r1 = Robot(bus, "r1", clock)
    r1.control(cmd="enroll", user="cy")
    r1.send(performance("04", "correct", 1))
    r1.control(cmd="start", user="cy")
    r1.send(performance("04", "correct", 2))
    r1.control(cmd="stop")
    svc.close()
    user, sets, history = load_profile(tmp_path / "profiles" / "cy.npz")
    assert user == "cy" and len(sets) == 1
    assert history[-1] == {"event": "session", "exercise": "squat", "reps": 2}


# ------------------------------------------------------------------------ live red debounce
def _spiked(frames: np.ndarray, joint: str, at: list[int], px: float = 30.0) -> np.ndarray:
    out = frames.copy()
    out[at, JOINTS.index(joint), 0] += px
    return out


def _standing_still(seconds: float = 3.0) -> np.ndarray:
    """The expert standing still: past two seconds of it, its wobble (none) sets the red thresholds."""
    return np.repeat(generate("01", "correct")[:1], int(seconds * FPS), axis=0)


def _wobbling(seconds: float, sd_px: float, seed: int) -> np.ndarray:
    """The expert standing, every joint wobbling by ``sd_px`` (independent per frame)."""
    still = _standing_still(seconds)
    still[..., :2] += np.random.default_rng(seed).normal(0.0, sd_px, still[..., :2].shape)
    return still


def test_a_wobble_measured_over_less_than_a_second_is_no_measure_yet(r1: Robot, service: FeedbackService) -> None:
    """Thresholds from the selection window alone (0.2 s: under two seconds of standing) are the
    most lenient, the wobble taken at its cap; past two seconds of standing they are measured."""
    params = service.params
    cap = params.d_pose_px + params.noise_k * params.max_noise_px
    r1.control(cmd="start")
    r1.send(_wobbling(0.25, 0.3, seed=1))
    st = service.robots["r1"]
    assert st.tracker is not None and np.allclose(st.thresholds, cap)
    r1.send(_wobbling(2.0, 0.3, seed=2))
    assert np.all(st.thresholds < cap - 3.0) and np.all(st.thresholds >= params.d_pose_px)


def test_the_wobble_measured_before_a_start_counts_when_the_person_stands_where_they_stood(
        r1: Robot, service: FeedbackService) -> None:
    """Enrolment, then ``start`` with the person standing as before: the first rep is judged on
    the wobble measured then, not at the cap; someone who moved meanwhile is measured afresh."""
    params = service.params
    cap = params.d_pose_px + params.noise_k * params.max_noise_px
    r1.control(cmd="enroll", user="ana")
    r1.send(_wobbling(3.0, 0.3, seed=3))
    assert np.all(service.robots["r1"].thresholds < cap - 3.0)
    r1.control(cmd="start", user="")
    r1.send(_wobbling(0.25, 0.3, seed=4))
    assert np.all(service.robots["r1"].thresholds < cap - 3.0)
    r1.control(cmd="stop")
    r1.control(cmd="start", user="")
    moved = _wobbling(0.25, 0.3, seed=5)
    moved[..., 0] += 40.0  # a step to the side
    r1.send(moved)
    assert np.allclose(service.robots["r1"].thresholds, cap)


def _open_spike_gate(monkeypatch: pytest.MonkeyPatch) -> None:
    """The spike guard's gate opened (:mod:`gwr.spikes`): a 30 px jump for a frame, which it takes as
    missing, reaches the debounce these tests are about."""
    monkeypatch.setattr(gwr.spikes, "SPIKE_SHARE", 1e9)


@pytest.fixture
def no_spike_guard(monkeypatch: pytest.MonkeyPatch) -> None:
    _open_spike_gate(monkeypatch)


@pytest.mark.usefixtures("no_spike_guard")
def test_a_one_frame_keypoint_spike_does_not_flicker_a_joint_red(r1: Robot) -> None:
    r1.control(cmd="start")
    r1.send(_spiked(_standing_still(), "LWrist", [75]))
    assert len(r1.feedback) == 90
    assert not any(f["joint_red"][JOINTS.index("LWrist")] for f in r1.feedback)


@pytest.mark.parametrize("guarded", [False, True], ids=["debounce", "debounce and spike guard"])
def test_a_lasting_error_turns_the_joint_red_one_frame_later(r1: Robot, monkeypatch: pytest.MonkeyPatch,
                                                             guarded: bool) -> None:
    """One frame later with the debounce; with the spike guard, a joint that jumps 30 px and stays is
    taken as missing for MAX_HELD frames first (a real error grows over frames, and is not held)."""
    if not guarded:
        _open_spike_gate(monkeypatch)
    r1.control(cmd="start")
    r1.send(_spiked(_standing_still(), "LWrist", list(range(75, 90))))
    wrist = [f["joint_red"][JOINTS.index("LWrist")] for f in r1.feedback]
    first = wrist.index(True)
    assert all(wrist[first:]) and first == len(wrist) - 15 + 1 + (gwr.spikes.MAX_HELD if guarded else 0)


@pytest.mark.parametrize("guarded", [False, True], ids=["no spike guard", "spike guard"])
def test_without_debounce_each_frame_has_its_own_verdict(bus: InMemoryBus, model: SubnodeGWR, clock: Clock,
                                                         monkeypatch: pytest.MonkeyPatch, guarded: bool) -> None:
    """With the spike guard, the one frame 30 px off is a spike: the wrist missing there, not red."""
    if not guarded:
        _open_spike_gate(monkeypatch)
    svc = FeedbackService(bus, model, ["r3"], clock=clock, threaded=False, red_window=1).start()
    try:
        r3 = Robot(bus, "r3", clock)
        r3.control(cmd="start")
        r3.send(_spiked(_standing_still(), "LWrist", [85]))
        assert sum(f["joint_red"][JOINTS.index("LWrist")] for f in r3.feedback) == (0 if guarded else 1)
        assert (r3.feedback[85]["joint_error_px"][JOINTS.index("LWrist")] is None) is guarded
    finally:
        svc.close()


@pytest.mark.parametrize("jitter_px, most_red_frames", [(0.0, 0), (1.0, 3)])
def test_correct_reps_stay_green_against_a_trajectory_learnt_from_a_noisy_recording(
        bus: InMemoryBus, clock: Clock, jitter_px: float, most_red_frames: int) -> None:
    """The live view of a correct squat stays green (jittered: a joint past 5 px in 1% of frames).

    Needs the timing slack in a rep (its detected start differs from the reference's by a frame
    or two), the way-up steps after it, and the distance tolerance near standing (the learnt
    trajectory is itself a pixel or two from its step 0): without them the wrists flash red at
    every rep, in a quarter of the frames.
    """
    noisy = SubnodeGWR(random_state=0).fit(generate("01", "correct", jitter_px=1.0, seed=1))
    with FeedbackService(bus, noisy, ["r5"], clock=clock, threaded=False):
        r5 = Robot(bus, "r5", clock)
        r5.control(cmd="start")
        r5.send(np.concatenate([generate("01", "correct", jitter_px=jitter_px, seed=10 + i) for i in range(3)]))
        assert [e["rep"] for e in r5.named("rep_done")] == [1, 2, 3]
        assert all(e["flagged"] == [] for e in r5.named("rep_done"))
        assert red_frames(r5.feedback) <= most_red_frames


def test_a_camera_with_fewer_frames_a_second_is_followed_by_time(r1: Robot) -> None:
    """15 poses a second of a correct squat at normal speed: tempo 1, nothing flagged.

    The rep's frame is its elapsed time in trajectory steps (the stamps), not the count of
    poses, which would call the rep twice too fast and compare its poses with steps it has not
    reached.
    """
    r1.control(cmd="start")
    frames = performance("01", "correct", 2)[::2]
    for kp in frames:
        r1.seq += 1
        r1.clock.now += 2.0 / FPS
        r1.bus.publish(key(r1.robot, "pose"), {"seq": r1.seq, "stamp": r1.clock.now, "width": 480,
                                               "height": 320, "keypoints": np.asarray(kp).tolist()})
    done = r1.named("rep_done")
    assert [e["rep"] for e in done] == [1, 2]
    for e in done:
        assert 0.9 <= e["tempo"] <= 1.1 and e["flagged"] == [] and e["dominant_issue"] is None, e


def test_poses_whose_stamps_do_not_advance_count_one_frame_of_the_trajectory_s_rate(r1: Robot) -> None:
    """A stamp that repeats or jumps back is no clock: each such pose is one step at 30 fps."""
    r1.control(cmd="start")
    for kp in performance("01", "correct", 1):
        r1.seq += 1
        r1.bus.publish(key(r1.robot, "pose"), {"seq": r1.seq, "stamp": 5.0, "width": 480, "height": 320,
                                               "keypoints": np.asarray(kp).tolist()})
    (done,) = r1.named("rep_done")
    assert done["tempo"] == pytest.approx(1.0, abs=0.1) and done["flagged"] == []


def test_robots_scored_in_one_batch_get_what_each_gets_alone(model_file: Path, clock: Clock) -> None:
    """A batch of many robots' poses (filtered, gated, tracked and scored round by round, all at
    once) gives every robot the feedback and rep verdicts it gets when its poses are handled
    one at a time, alone: the same feedback and the same events, in order, to the bit."""
    from gwr.store import load_model
    from sim.lifelike import perform
    perfs = [perform("01", "correct", "three_reps", seed=1), perform(OTHER, "arms", "everything", seed=2),
             perform("01", "speed", "wobble", seed=3), perform("01", "legs", "fps_10", seed=4)]
    robots = [f"b{i}" for i in range(len(perfs))]

    def poses(j: int) -> list[dict[str, Any]]:
        p = perfs[j]
        return [{"seq": i, "stamp": float(s), "width": 480, "height": 320, "keypoints": k.tolist()}
                for i, (k, s) in enumerate(zip(p.keypoints, p.stamps))]

    def run(batched: bool) -> dict[str, list[tuple[str, dict[str, Any]]]]:
        bus = InMemoryBus()
        out: dict[str, list[tuple[str, dict[str, Any]]]] = {r: [] for r in robots}
        for r in robots:
            bus.subscribe(f"coach/{r}/*", lambda k, p, r=r: out[r].append((k.rsplit("/", 1)[1], p)))
        svc = FeedbackService(bus, load_model(model_file), robots, clock=clock, threaded=False).start()
        try:
            for r in robots:
                svc._control(r, {"cmd": "start"})
            streams = [poses(j) for j in range(len(perfs))]
            if batched:  # every robot's poses, interleaved, in one batch
                items = [("pose", robots[j], streams[j][i], clock.now) for i in range(max(map(len, streams)))
                         for j in range(len(perfs)) if i < len(streams[j])]
                svc._process(items)
            else:
                for j, r in enumerate(robots):
                    for payload in streams[j]:
                        svc._process([("pose", r, payload, clock.now)])
        finally:
            svc.close()
            bus.close()
        return out

    alone, together = run(False), run(True)
    for r in robots:  # each kind in order (a batch parses all its poses before it publishes)
        for kind in ("feedback", "events"):
            assert [p for k, p in together[r] if k == kind] == [p for k, p in alone[r] if k == kind], (r, kind)
    assert sum(p.get("event") == "rep_done" for r in robots for _, p in together[r]) >= 6
    assert all(sum(kind == "feedback" for kind, _ in together[r]) > 0 for r in robots)
