"""``coach demo`` end to end: simulated Pepper over qi, feedback service and controller over loopback
Zenoh, the tablet server fetched while the session runs, and the report it writes."""
from __future__ import annotations

import asyncio
import json
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from adapters.robot import ARM_JOINTS
from behaviours.loader import load_behaviour
from controller.cli import main
from controller.simulation import run_simulation
from gwr.body25 import GROUPS
from sim.scenario import load_scenario, parse_scenario

SCRIPTED_GROUP = {"arms": "arms", "legs": "legs", "head": "head", "side": "upper body", "speed": "tempo"}


def fetch(url: str, limit: int = 4096) -> tuple[int, str, bytes]:
    with urllib.request.urlopen(url, timeout=5) as reply:
        return reply.status, reply.headers.get("Content-Type", ""), reply.read(limit)


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One run of the demo's default script, observed while it runs."""
    out = tmp_path_factory.mktemp("demo")
    seen: dict[str, Any] = {}

    async def observe(world: dict[str, Any]) -> None:
        session = world["session"]
        while not session.record.tablet:  # the session points the tablet at the live view first
            await asyncio.sleep(0.02)
        url = session.record.tablet[0]
        seen["page"] = await asyncio.to_thread(fetch, url)
        while json.loads((status := await asyncio.to_thread(fetch, url + "status"))[2])["frames"] == 0:
            await asyncio.sleep(0.02)  # until the live view has drawn its first frame
        seen["status"] = status
        seen["stream"] = await asyncio.to_thread(fetch, url + "stream.mjpg", 2048)

    started = time.monotonic()
    result = run_simulation(load_scenario(), load_behaviour(), out, observer=observe)
    result["elapsed"] = time.monotonic() - started
    result["seen"], result["out"] = seen, out
    return result


def test_demo_ends_in_idle_without_problems_within_30_s(demo):
    assert demo["ok"], demo["report"]["errors"]
    assert demo["elapsed"] < 30
    assert demo["report"]["states"][-1] == "idle"


def test_report_json_has_the_documented_schema(demo):
    report = json.loads((demo["out"] / "report.json").read_text())
    for name, kind in (("states", list), ("said", list), ("gestures", list), ("tablet", list), ("reps", list),
                       ("user", str), ("profile_saved", bool)):
        assert isinstance(report[name], kind), name
    for rep in report["reps"]:
        assert set(rep) >= {"index", "flagged", "tempo", "feedback"}
        assert isinstance(rep["flagged"], list) and isinstance(rep["tempo"], float) and isinstance(rep["feedback"], str)


def test_new_user_is_enrolled_and_the_profile_saved(demo):
    report = demo["report"]
    assert report["user"] == "alex" and report["profile_saved"] is True
    assert (demo["out"] / "profiles" / "alex.npz").is_file()
    states = report["states"]
    assert states.index("session_positioning") < states.index("session_enrollment") < states.index("session_exercise")
    assert "session_farewell" in states


def test_five_reps_only_the_scripted_ones_flagged_with_their_issue(demo):
    scenario = load_scenario()
    reps = demo["report"]["reps"]
    assert [r["index"] for r in reps] == [1, 2, 3, 4, 5]
    for rep, execution in zip(reps, scenario.reps):
        if execution == "correct":
            assert rep["flagged"] == [], rep
            assert "your" not in rep["feedback"]
        else:
            group = SCRIPTED_GROUP[execution]
            assert set(GROUPS[group]) <= set(rep["flagged"]), rep
            assert rep["dominant"] == group
            assert f"your {group}" in rep["feedback"]
    assert sum(1 for r in reps if r["flagged"]) == 2


def test_what_pepper_said_reached_the_simulated_robot_over_qi(demo):
    pepper = demo["world"]["pepper"]
    said = demo["report"]["said"]
    spoken = [c.args[0] for c in pepper.calls_to("ALTextToSpeech", "say")]
    assert said and spoken == said
    assert said[0].startswith("Hello alex") and "alex" in said[-1]


def test_gestures_moved_only_arm_joints(demo):
    pepper = demo["world"]["pepper"]
    moves = pepper.calls_to("ALMotion", "angleInterpolation")
    assert len(moves) == len(demo["report"]["gestures"]) >= 5
    for call in moves:
        assert set(call.args[0]) <= set(ARM_JOINTS), call.args[0]
    for g in demo["report"]["gestures"]:
        assert set(g["joints"]) <= set(ARM_JOINTS)


def test_the_tablet_showed_the_live_view_and_it_served(demo):
    pepper = demo["world"]["pepper"]
    shown = [c.args[0] for c in pepper.calls_to("ALTabletService", "showWebview")]
    assert demo["report"]["tablet"] == shown and len(shown) == 1
    status, ctype, body = demo["seen"]["page"]
    assert status == 200 and ctype.startswith("text/html") and b"stream.mjpg" in body
    status, _, body = demo["seen"]["status"]
    assert status == 200 and json.loads(body)["frames"] > 0
    status, ctype, body = demo["seen"]["stream"]
    assert status == 200 and ctype.startswith("multipart/x-mixed-replace") and b"\xff\xd8" in body  # a JPEG


def test_report_html_summarises_with_plots_and_snapshots(demo):
    page = (demo["out"] / "report.html").read_text()
    assert "alex" in page and "main issue" in page
    assert page.count("data:image/png;base64,") >= 1 + 2  # the per-rep plot and the flagged reps' snapshots


def test_coach_demo_command_exits_0_and_prints_the_report_path(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert str(tmp_path / "report.json") in out
    assert json.loads((tmp_path / "report.json").read_text())["profile_saved"] is True


@pytest.mark.parametrize(("change", "message"), [
    ({"reps": ["correct", "squats"]}, "reps[1]: expected one of"),
    ({"avatar": "99"}, "avatar: expected one of"),
    ({"time_scale": 0}, "time_scale: must be > 0"),
    ({"faults": [{"kind": "fire", "after_rep": 1, "seconds": 1}]}, "faults[0]: kind"),
    ({"colour": "red"}, "colour: unknown field"),
])
def test_broken_scripts_fail_with_one_line_naming_the_field(change, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse_scenario(change, "script.yaml")


def test_coach_simulate_reports_a_broken_script_in_one_line(tmp_path: Path, capsys):
    script = tmp_path / "broken.yaml"
    script.write_text("user: alex\nreps: [correct, sideways]\n")
    assert main(["simulate", str(script), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "reps[1]" in err and "broken.yaml" in err


def test_a_person_stepping_out_and_a_service_outage_are_survived(tmp_path: Path):
    scenario = parse_scenario({
        "user": "kim", "avatar": "07", "time_scale": 5, "timeout_s": 20,
        "coaching": {"reps": 3, "correct_after": 1}, "reps": ["correct", "head", "correct"],
        "step_out": [{"after_rep": 1, "frames": 60}],
        "faults": [{"kind": "service_down", "after_rep": 2, "seconds": 1.5}]}, "faults.yaml")
    result = run_simulation(scenario, load_behaviour(), tmp_path)
    report = result["report"]
    assert result["ok"], report["errors"]
    states = report["states"]
    assert "session_waiting" in states and "paused" in states and states[-1] == "idle"
    assert [r["dominant"] for r in report["reps"]] == [None, "head", None]
