"""Several exercises in one model: an added exercise leaves the others' verdicts alone, users enrol per
exercise, the behaviour file names its exercise, and the session asks the service for it."""
from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from adapters.memory_bus import InMemoryBus
from adapters.robot import FakeRobot
from behaviours.loader import check_behaviour, default_behaviour_path, load_behaviour
from controller.simulation import run_simulation
from controller.session import CoachSession
from gwr.messages import key
from gwr.profiles import enrolled_in
from gwr.service import FeedbackService
from gwr.store import load_model, save_model
from gwr.subnode import SubnodeGWR, check_exercise
from sim.dataset import generate
from sim.scenario import parse_scenario

REPO = Path(__file__).resolve().parents[1]
EXPERT, SHORT, TALL = "01", "04", "03"


def squat(avatar: str, execution: str = "correct") -> np.ndarray:
    return generate(avatar, execution, "centered")


def verdicts(model: SubnodeGWR, user: str | None = None) -> list[tuple]:
    """Everything the squat's scoring says about a few attempts: errors, red joints, whose subnodes."""
    out = []
    for avatar, execution in ((SHORT, "correct"), (SHORT, "arms"), (TALL, "legs"), (EXPERT, "speed")):
        s = model.score(squat(avatar, execution), "squat", user)
        out.append((s.errors.copy(), s.red.copy(), s.selected_user, s.first_frame_d_pose_px))
    return out


def same(a: list[tuple], b: list[tuple]) -> bool:
    return all(np.array_equal(x[0], y[0], equal_nan=True) and np.array_equal(x[1], y[1]) and x[2:] == y[2:]
               for x, y in zip(a, b, strict=True))


@pytest.fixture(scope="module")
def two_exercise_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Squat with u04 enrolled, then a second exercise (the legs-not-bent motion) learnt into it."""
    model = SubnodeGWR(random_state=0).fit(squat(EXPERT))
    model.learn_user("u04", squat(SHORT), force=True)
    model.add_exercise(squat(EXPERT, "legs"), "half_squat", fps=25.0)
    return save_model(model, tmp_path_factory.mktemp("model") / "two.npz")


# ------------------------------------------------------------------------ the learning core
@pytest.mark.parametrize("user", [None, "u04"])
def test_adding_an_exercise_never_changes_the_verdicts_on_the_first(user: str | None) -> None:
    model = SubnodeGWR(random_state=0).fit(squat(EXPERT))
    model.learn_user("u04", squat(SHORT), force=True)
    before = verdicts(model, user)
    nodes = model.weights_[model.trajectories_["squat"]].copy()
    model.add_exercise(squat(EXPERT, "legs"), "half_squat")
    model.learn_user("u03", squat(TALL, "legs"), "half_squat", force=True)
    assert np.array_equal(model.weights_[model.trajectories_["squat"]], nodes)
    assert same(verdicts(model, user), before)
    assert not same(verdicts(model, user), [(e + 1, r, u, d) for e, r, u, d in before])  # the check can fail


def test_a_saved_two_exercise_model_scores_the_first_as_before_the_second(two_exercise_file: Path) -> None:
    one = SubnodeGWR(random_state=0).fit(squat(EXPERT))
    one.learn_user("u04", squat(SHORT), force=True)
    two = load_model(two_exercise_file)
    assert list(two.trajectories_) == ["squat", "half_squat"]
    assert same(verdicts(two, "u04"), verdicts(one, "u04"))


def test_users_enrol_per_exercise_and_profiles_say_which(tmp_path: Path, two_exercise_file: Path) -> None:
    model = load_model(two_exercise_file)
    service = FeedbackService(InMemoryBus(), model, ["r1"], data_dir=tmp_path, threaded=False)
    assert service.submit_control("r1", {"cmd": "start", "user": "u04", "exercise": "squat"})["enrolled"] is True
    assert service.submit_control("r1", {"cmd": "start", "user": "u04", "exercise": "half_squat"})["enrolled"] is False
    model.learn_user("ana", squat(TALL, "legs"), "half_squat", force=True)
    assert service.profiles.save("ana")
    assert enrolled_in(tmp_path, "ana", "half_squat") and not enrolled_in(tmp_path, "ana", "squat")
    assert not enrolled_in(tmp_path, "bob", "half_squat") and not enrolled_in(None, "ana", "half_squat")


@pytest.mark.parametrize("name", ["half squat", "", "1st", "squat/x", "a" * 65, "knie-beuge", "é"])
def test_an_exercise_name_that_is_not_a_plain_identifier_is_refused(name: str) -> None:
    with pytest.raises(ValueError, match="plain identifier"):
        check_exercise(name)
    model = SubnodeGWR(random_state=0).fit(squat(EXPERT))
    with pytest.raises(ValueError, match="plain identifier"):
        model.add_exercise(squat(EXPERT, "legs"), name)
    assert list(model.trajectories_) == ["squat"]
    with pytest.raises(ValueError, match="plain identifier"):
        SubnodeGWR().fit(squat(EXPERT), name)


# ------------------------------------------------------------------------ the behaviour file
def test_the_shipped_behaviour_names_its_exercise() -> None:
    assert load_behaviour().coaching.exercise == "squat"


@pytest.mark.parametrize("value", ['"half squat"', "7", "[squat]"])
def test_a_behaviour_exercise_that_is_not_a_plain_identifier_is_reported_at_its_line(tmp_path: Path,
                                                                                    value: str) -> None:
    text = default_behaviour_path().read_text()
    assert "  exercise: squat" in text
    path = tmp_path / "b.yaml"
    path.write_text(text.replace("  exercise: squat", f"  exercise: {value}", 1))
    line = 1 + text[: text.index("  exercise: squat")].count("\n")
    behaviour, problems = check_behaviour(path)
    assert behaviour is None and any(p.line == line and "exercise" in str(p) for p in problems), problems


def test_a_behaviour_names_another_exercise(tmp_path: Path) -> None:
    path = tmp_path / "b.yaml"
    path.write_text(default_behaviour_path().read_text().replace("  exercise: squat", "  exercise: half_squat", 1))
    assert load_behaviour(path).coaching.exercise == "half_squat"


# ------------------------------------------------------------------------ session and service
def test_the_sessions_controls_carry_its_exercise() -> None:
    requests: list[dict] = []

    async def main() -> None:
        bus = InMemoryBus()
        bus.declare_queryable(key("r1", "control"), lambda _k, req: requests.append(req) or {"ok": True})
        robot = FakeRobot()
        await robot.connect()
        session = CoachSession(load_behaviour(), robot, bus, robot_id="r1", user="ana", exercise="half_squat")
        for cmd in ("enroll", "start", "stop"):
            await session.control.send(cmd)
        bus.close()

    asyncio.run(main())
    assert [(r["cmd"], r["exercise"], r["user"]) for r in requests] == [
        ("enroll", "half_squat", "ana"), ("start", "half_squat", "ana"), ("stop", "half_squat", "ana")]


def test_a_simulated_session_coaches_the_exercise_asked_for(tmp_path: Path, two_exercise_file: Path) -> None:
    """Over loopback Zenoh: the service enrols the user in, follows and counts reps of --exercise."""
    scenario = parse_scenario({"user": "alex", "avatar": "04", "time_scale": 5, "timeout_s": 25,
                               "coaching": {"reps": 2}, "reps": ["correct", "correct"]}, "two_reps.yaml")
    result = run_simulation(scenario, load_behaviour(), tmp_path / "out", model_path=two_exercise_file,
                            data_dir=tmp_path / "data", exercise="half_squat")
    assert result["ok"], result["report"]["errors"]
    assert result["report"]["exercise"] == "half_squat"
    events = result["world"]["session"].record.events
    selected = [e for e in events if e["event"] in ("selected", "rep_done", "enrollment_done")]
    assert selected and {e["exercise"] for e in selected} == {"half_squat"}
    assert any(e["event"] == "rep_done" for e in selected)
    assert enrolled_in(tmp_path / "data", "alex", "half_squat") and not enrolled_in(tmp_path / "data", "alex", "squat")


def coach(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "controller.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("command", ["demo", "simulate"])
@pytest.mark.parametrize("exercise, says", [("half squat", "plain identifier"), ("lunge", "no exercise 'lunge'")])
def test_an_exercise_the_session_cannot_coach_is_one_line_and_exit_2(tmp_path: Path, two_exercise_file: Path,
                                                                     command: str, exercise: str, says: str) -> None:
    before = two_exercise_file.read_bytes()
    args = [command] + ([str(REPO / "sim" / "scenarios" / "default.yaml")] if command == "simulate" else [])
    done = coach(*args, "--model", str(two_exercise_file), "--exercise", exercise, "--out", str(tmp_path / "o"))
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"coach {command}: error: --exercise") and says in lines[0]
    assert "squat, half_squat" in lines[0] or says == "plain identifier"
    assert two_exercise_file.read_bytes() == before and not (tmp_path / "o").exists()


def test_a_behaviour_naming_an_exercise_the_model_lacks_is_one_line_and_exit_2(tmp_path: Path) -> None:
    path = tmp_path / "b.yaml"
    path.write_text(default_behaviour_path().read_text().replace("  exercise: squat", "  exercise: lunge", 1))
    done = coach("demo", "--behaviour", str(path), "--out", str(tmp_path / "o"))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{path}: coaching.exercise" in lines[0] and "lunge" in lines[0]
