"""The behaviour file and its validator: the shipped file is valid, broken ones get precise one-line problems."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from behaviours.loader import (
    check_behaviour,
    default_behaviour_path,
    load_behaviour,
    reachable_states,
)
from behaviours.schema import (
    ARM_JOINT_LIMITS,
    ISSUES,
    PLACEHOLDERS,
    BehaviourError,
    issue_phrase,
    placeholders_of,
)
from controller import cli

SHIPPED = default_behaviour_path().read_text(encoding="utf-8")


def broken(tmp_path: Path, old: str, new: str, marker: str | None = None) -> tuple[Path, int]:
    """A copy of the shipped behaviour with ``old`` replaced once; returns it and the line of ``marker``."""
    assert SHIPPED.count(old) == 1, f"test edit {old!r} must match exactly once"
    text = SHIPPED.replace(old, new)
    path = tmp_path / "edited_coach.yaml"
    path.write_text(text, encoding="utf-8")
    where = text.index(marker if marker is not None else new)
    return path, text[:where].count("\n") + 1


def only_problem_about(path: Path, line: int, *names: str) -> str:
    behaviour, problems = check_behaviour(path)
    assert behaviour is None
    text = [str(p) for p in problems]
    matching = [t for t in text if t.startswith(f"{path}:{line}: ") and all(n in t for n in names)]
    assert matching, f"no problem at line {line} naming {names}: {text}"
    return matching[0]


def test_shipped_behaviour_is_valid_with_the_papers_states():
    behaviour, problems = check_behaviour(default_behaviour_path())
    assert problems == []
    for state in ("idle", "session_greet", "session_positioning", "session_enrollment", "session_exercise_rep",
                  "session_exercise_feedback", "session_praise", "session_correct", "session_farewell", "paused"):
        assert state in behaviour.states
    assert set(behaviour.languages) == {"en", "de"}
    assert reachable_states(behaviour) == set(behaviour.states)


def test_every_phrase_has_several_phrasings_in_every_language_and_renders():
    behaviour = load_behaviour()
    values = {name: f"<{name}>" for name in PLACEHOLDERS}
    for phrase in behaviour.phrases.values():
        for language in behaviour.languages:
            assert phrase.texts[language]
            for choice in range(len(phrase.texts[language])):
                text = phrase.render(language, values, choice)
                assert "{" not in text
    # what Pepper says varies; the names of the issues ({joint}: joint_<issue>) are words, one each
    names = {issue_phrase(issue) for issue in ISSUES}
    said = [p for key, p in behaviour.phrases.items() if key not in names]
    assert names <= set(behaviour.phrases)
    assert sum(len(p.texts["en"]) > 1 for p in said) >= len(said) - 1


def test_gestures_are_arm_only_within_limits_and_ready_for_angle_interpolation():
    behaviour = load_behaviour()
    assert behaviour.gestures
    for gesture in behaviour.gestures.values():
        names, angles, times = gesture.interpolation_args()
        assert len(names) == len(angles) == len(times)
        for joint, joint_angles, joint_times in zip(names, angles, times):
            low, high, _ = ARM_JOINT_LIMITS[joint]
            assert all(low <= a <= high for a in joint_angles)
            assert all(b > a for a, b in zip([0.0] + joint_times, joint_times))
        assert gesture.duration > 0


def test_every_state_says_a_declared_phrase_and_shows_a_declared_gesture():
    behaviour = load_behaviour()
    for spec in behaviour.states.values():
        assert spec.say is None or spec.say in behaviour.phrases
        assert spec.gesture is None or spec.gesture in behaviour.gestures
        for name in placeholders_of(" ".join(behaviour.phrases[spec.say].texts["en"]) if spec.say else ""):
            assert name in PLACEHOLDERS


def test_transition_to_unknown_state_is_reported(tmp_path):
    path, line = broken(tmp_path, "rep_done: feedback", "rep_done: feedbak")
    only_problem_about(path, line, "feedbak", "rep_done", "session_exercise_rep", path.name)


def test_unreachable_state_is_reported(tmp_path):
    path, line = broken(tmp_path, "      farewell:\n        say: farewell",
                        "      stretch:\n        say: greet\n\n      farewell:\n        say: farewell",
                        marker="      stretch:")
    only_problem_about(path, line, "session_stretch", "unreachable")


def test_missing_phrase_is_reported(tmp_path):
    path, line = broken(tmp_path, "say: where", "say: whereabouts")
    only_problem_about(path, line, "whereabouts", "session_waiting")


def test_unknown_gesture_is_reported(tmp_path):
    path, line = broken(tmp_path, "gesture: cheer", "gesture: dance")
    only_problem_about(path, line, "dance", "session_praise")


def test_unknown_placeholder_is_reported(tmp_path):
    path, line = broken(tmp_path, "Watch your {joint}.", "Watch your {jiont}.")
    only_problem_about(path, line, "{jiont}", "correct")


def test_missing_language_is_reported(tmp_path):
    old = '    de: ["Ich brauche einen Moment.", "Einen Moment bitte."]\n'
    path, line = broken(tmp_path, old, "", marker="\n  pause:\n")
    only_problem_about(path, line + 1, "pause", "'de'")


def test_unknown_condition_is_reported(tmp_path):
    path, line = broken(tmp_path, "{to: correct, if: issue_found}", "{to: correct, if: issue_spotted}")
    only_problem_about(path, line, "issue_spotted", "feedback_done")


def test_unknown_trigger_is_reported(tmp_path):
    path, line = broken(tmp_path, "enrollment_done: exercise", "enrolment_done: exercise")
    only_problem_about(path, line, "enrolment_done", "session_enrollment")


@pytest.mark.parametrize("joint", ["HeadYaw", "HeadPitch", "HipPitch", "KneePitch"])
def test_gesture_moving_head_hip_or_knee_is_rejected(tmp_path, joint):
    old = "RWristYaw: {angles: [-1.0, -1.0, 0.0], times: [1.0, 2.5, 3.5]}"
    path, line = broken(tmp_path, old, f"{joint}: {{angles: [0.1], times: [1.0]}}")
    assert "camera" in only_problem_about(path, line, joint, "point")


def test_gesture_angle_outside_peppers_range_is_rejected(tmp_path):
    old = "RElbowRoll: {angles: [1.3, 1.3, 0.5], times: [1.0, 2.5, 3.5]}"
    path, line = broken(tmp_path, old, "RElbowRoll: {angles: [1.3, 1.8, 0.5], times: [1.0, 2.5, 3.5]}")
    only_problem_about(path, line, "RElbowRoll", "1.8", "point")


def test_gesture_times_must_increase(tmp_path):
    old = "RElbowRoll: {angles: [1.3, 1.3, 0.5], times: [1.0, 2.5, 3.5]}"
    path, line = broken(tmp_path, old, "RElbowRoll: {angles: [1.3, 1.3, 0.5], times: [1.0, 2.5, 2.5]}")
    only_problem_about(path, line, "RElbowRoll", "increasing")


def test_duplicate_key_is_reported_not_silently_overwritten(tmp_path):
    old = "              rep_done: feedback\n"
    path, line = broken(tmp_path, old, old + "              rep_done: rep\n", marker="rep_done: rep")
    only_problem_about(path, line, "duplicate", "rep_done")


def test_state_name_with_the_separator_is_rejected(tmp_path):
    path, line = broken(tmp_path, "      waiting:\n", "      wait_here:\n")
    only_problem_about(path, line, "wait_here")


def test_yaml_syntax_error_is_one_line_with_its_position(tmp_path):
    path = tmp_path / "syntax.yaml"
    path.write_text("states:\n  idle: [\n", encoding="utf-8")
    behaviour, problems = check_behaviour(path)
    assert behaviour is None and len(problems) == 1
    assert re.match(rf"^{re.escape(str(path))}:\d+: YAML syntax error", str(problems[0]))


def test_load_raises_a_value_error_naming_the_first_problem(tmp_path):
    path, line = broken(tmp_path, "gesture: cheer", "gesture: dance")
    with pytest.raises(BehaviourError, match=rf"{re.escape(path.name)}:{line}: .*dance"):
        load_behaviour(path)
    assert issubclass(BehaviourError, ValueError)


def test_cli_validate_prints_a_summary_and_exits_0(capsys):
    assert cli.main(["behaviour", "validate", str(default_behaviour_path())]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "valid" in out[0] and "squat_coach" in out[0]


def test_cli_validate_prints_one_line_per_problem_and_exits_2(tmp_path, capsys):
    text = SHIPPED.replace("gesture: cheer", "gesture: dance").replace("say: where", "say: whereabouts")
    path = tmp_path / "two_problems.yaml"
    path.write_text(text, encoding="utf-8")
    assert cli.main(["behaviour", "validate", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2
    assert all(re.match(rf"^{re.escape(str(path))}:\d+: ", line) for line in err)
    assert "Traceback" not in "\n".join(err)


def test_cli_diagram_prints_mermaid_state_diagram(capsys):
    assert cli.main(["behaviour", "diagram", str(default_behaviour_path())]) == 0
    out = capsys.readouterr().out
    assert out.startswith("stateDiagram")
    assert "session_exercise_rep" in out and "paused" in out


def test_cli_diagram_writes_a_file(tmp_path, capsys):
    target = tmp_path / "coach.mmd"
    assert cli.main(["behaviour", "diagram", str(default_behaviour_path()), "-o", str(target)]) == 0
    assert target.read_text(encoding="utf-8").startswith("stateDiagram")
    assert list(tmp_path.iterdir()) == [target]


def test_cli_diagram_of_a_broken_file_fails_in_one_line(tmp_path, capsys):
    path, line = broken(tmp_path, "gesture: cheer", "gesture: dance")
    assert cli.main(["behaviour", "diagram", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{path.name}:{line}:" in err[0]
