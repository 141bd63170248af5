"""Each user's session history: append-only records, a corrupt one set aside, private files, the
``coach history`` command (users, sessions, the progress page) and ``--forget``."""
from __future__ import annotations

import base64
import json
import logging
import os
import re
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from controller.records import RepRecord, SessionRecord, rep_verdict
from controller.userdata import history_entry
from gwr.body25 import GROUPS, JOINTS
from gwr.history import HISTORY_VERSION, History, RecordError, SessionEntry
from gwr.store import load_model, load_profile, save_model, save_profile
from gwr.subnode import SubnodeGWR, SubnodeSet
from sim.dataset import generate

REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def coach(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "controller.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def entry(user: str = "ana", reps: int = 3, flagged: int = 1, **changes) -> SessionEntry:
    fields = dict(user=user, date="2025-03-01T09:30:00Z", exercise="squat", reps=reps, flagged_reps=flagged,
                  dominant_issue="arms" if flagged else None,
                  group_error_px={g: 1.0 + i for i, g in enumerate(GROUPS)}, tempo=[1.0, 0.9, 1.2][:reps],
                  source="simulate")
    fields.update(changes)
    return SessionEntry(**fields)


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def names_or_holds(root: Path, user: str) -> list[Path]:
    """The test's own grep: every path under root whose name or bytes contain ``user``."""
    found = []
    for path in root.rglob("*"):
        if user in path.relative_to(root).as_posix() or (path.is_file() and user.encode() in path.read_bytes()):
            found.append(path)
    return found


# ----------------------------------------------------------------------------- the records
def test_a_session_appended_is_read_back_as_written(tmp_path: Path) -> None:
    history = History(tmp_path)
    written = entry(per_rep=[{"rep": 1, "flagged": True}])
    history.append(written)
    (read,) = history.sessions("ana").sessions
    assert read == written and history.users() == ["ana"]


def test_appending_never_rewrites_an_earlier_record(tmp_path: Path) -> None:
    history = History(tmp_path)
    first = history.append(entry(reps=1, flagged=0))
    before = (first.read_bytes(), first.stat().st_ino, first.stat().st_mtime_ns)
    second = history.append(entry(reps=2, flagged=2, date="2025-03-02T09:30:00Z"))
    assert second != first and (first.read_bytes(), first.stat().st_ino, first.stat().st_mtime_ns) == before
    assert [s.reps for s in history.sessions("ana").sessions] == [1, 2]
    assert sorted(p.name for p in first.parent.iterdir()) == sorted([first.name, second.name])


def test_records_and_their_folders_are_private_whatever_the_umask(tmp_path: Path) -> None:
    old = os.umask(0)
    try:
        path = History(tmp_path / "data").append(entry())
    finally:
        os.umask(old)
    assert mode(path) == 0o600 and mode(path.parent) == 0o700 and mode(path.parent.parent) == 0o700


def test_profiles_are_private_even_in_a_folder_made_before(tmp_path: Path) -> None:
    folder = tmp_path / "profiles"
    folder.mkdir(mode=0o755)
    os.chmod(folder, 0o755)
    sets = [SubnodeSet("ana", "squat", np.zeros((3, 50)), np.zeros((3, 1, 50)))]
    old = os.umask(0)
    try:
        path = save_profile(folder / "ana.npz", "ana", sets)
    finally:
        os.umask(old)
    assert mode(path) == 0o600 and mode(folder) == 0o700


@pytest.mark.parametrize("content", [b'{"format": "pepper-coach/session-record", "version": 1, "user"',
                                     b"\xff\xfe not utf-8", b"[1, 2]",
                                     b'{"format": "pepper-coach/session-record", "version": 1, "user": "ana",'
                                     b' "date": "x", "exercise": "squat", "reps": 2, "flagged_reps": 3,'
                                     b' "dominant_issue": null, "group_error_px": {}, "tempo": [1, 1]}',
                                     "bob"])
def test_a_corrupt_record_is_set_aside_counted_and_logged(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                                          content: bytes | str) -> None:
    history = History(tmp_path)
    good = history.append(entry())
    bad = good.parent / "20250101T000000.000000Z-00000000.json"
    if content == "bob":  # a valid record of another user, in ana's folder
        content = json.dumps(entry(user="bob").to_dict()).encode()
    bad.write_bytes(content)
    with caplog.at_level(logging.WARNING, logger="gwr.store"):
        read = history.sessions("ana")
    assert len(read.sessions) == 1 and read.set_aside == 1 and not bad.exists()
    (kept,) = good.parent.glob(f"{bad.name}.corrupt-*")
    assert kept.read_bytes() == content and bad.name in caplog.text
    again = history.sessions("ana")  # counted again, nothing more moved
    assert again.set_aside == 1 and len(again.sessions) == 1 and len(list(good.parent.iterdir())) == 2


def test_a_record_of_a_newer_format_is_skipped_and_left_in_place(tmp_path: Path) -> None:
    history = History(tmp_path)
    path = history.append(entry())
    data = json.loads(path.read_bytes())
    data["version"] = HISTORY_VERSION + 1
    newer = path.parent / "20990101T000000.000000Z-00000000.json"
    newer.write_text(json.dumps(data))
    read = history.sessions("ana")
    assert len(read.sessions) == 1 and read.newer == 1 and read.set_aside == 0 and newer.exists()


@pytest.mark.parametrize("changes", [{"flagged": 4}, {"tempo": [1.0]}, {"user": "../x"}, {"date": ""},
                                     {"group_error_px": {"arms": float("nan")}}, {"reps": -1, "flagged": 0}])
def test_an_entry_that_would_not_read_back_is_refused_and_nothing_written(tmp_path: Path, changes: dict) -> None:
    with pytest.raises(RecordError):
        History(tmp_path).append(entry(**changes))
    assert list(tmp_path.rglob("*.json")) == []


def test_the_history_entry_is_built_from_the_reps_rep_done_events() -> None:
    def event(rep: int, errors: dict[str, float], red: dict[str, float], tempo: float, dominant=None) -> dict:
        joints = {n: {"mean_error_px": errors.get(n, 1.0), "red_fraction": red.get(n, 0.0)} for n in JOINTS}
        return {"event": "rep_done", "rep": rep, "tempo": tempo, "joints": joints, "flagged": list(red),
                "dominant_issue": dominant, "frames": 50, "duration_s": 1.5 + rep}

    arms = {j: 9.0 for j in GROUPS["arms"]}
    record = SessionRecord(user="ana", exercise="half_squat")
    record.reps = [rep_verdict(event(1, {}, {}, 1.0), 1, 0.3),
                   rep_verdict(event(2, arms, {j: 0.8 for j in GROUPS["arms"]}, 1.0, "arms"), 2, 0.3),
                   rep_verdict(event(3, {}, {}, 1.6, "tempo"), 3, 0.3)]
    made = history_entry(record, "demo")
    assert (made.user, made.exercise, made.source, made.reps, made.flagged_reps) == ("ana", "half_squat", "demo", 3, 2)
    assert made.tempo == [1.0, 1.0, 1.6] and made.dominant_issue == "arms"
    assert made.group_error_px["arms"] == pytest.approx((1.0 + 9.0 + 1.0) / 3, abs=5e-4)  # rounded to 0.001 px
    assert made.group_error_px["legs"] == pytest.approx(1.0)
    assert [r["duration_s"] for r in made.per_rep] == [2.5, 3.5, 4.5]
    assert [r["issues"] for r in made.per_rep] == [[], ["arms"], ["tempo"]]
    assert SessionEntry.from_dict(made.to_dict()) == made
    assert isinstance(record.reps[0], RepRecord) and record.reps[1].group_error_px["arms"] == 9.0


# ----------------------------------------------------------------------- coach history (CLI)
@pytest.fixture(scope="module")
def two_demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two ``coach demo`` runs into one data directory (their reports elsewhere)."""
    root = tmp_path_factory.mktemp("demos")
    for run in ("1", "2"):
        done = coach("demo", "--out", str(root / f"out{run}"), "--data-dir", str(root / "data"))
        assert done.returncode == 0, done.stderr
    return root / "data"


def test_two_demo_runs_show_the_user_with_two_sessions(two_demos: Path) -> None:
    done = coach("history", "--data-dir", str(two_demos), "--json")
    assert done.returncode == 0, done.stderr
    (alex,) = json.loads(done.stdout)["users"]
    assert alex["user"] == "alex" and alex["sessions"] == 2 and alex["exercises"] == ["squat"]
    assert alex["profile"] is True and alex["first"] < alex["last"]
    table = coach("history", "--data-dir", str(two_demos))
    assert table.returncode == 0 and re.search(r"^alex\s+2\s", table.stdout, re.M), table.stdout


def test_a_users_sessions_hold_what_each_session_judged(two_demos: Path) -> None:
    """Each record says what its session's report says of every rep (the demo's own verdicts are
    test_demo's business: here, that the history keeps them)."""
    done = coach("history", "alex", "--data-dir", str(two_demos), "--json")
    assert done.returncode == 0, done.stderr
    sessions = json.loads(done.stdout)["sessions"]
    reports = [json.loads((two_demos.parent / f"out{run}" / "report.json").read_text()) for run in ("1", "2")]
    assert len(sessions) == 2
    for s, report in zip(sessions, reports):
        reps = report["reps"]
        assert s["source"] == "demo" and s["exercise"] == report["exercise"] == "squat"
        assert s["reps"] == len(reps) == 5 and report["history"].endswith(".json")
        assert [r["flagged"] for r in s["per_rep"]] == [bool(r["issues"]) for r in reps]
        assert s["flagged_reps"] == sum(bool(r["issues"]) for r in reps) == 5 - report["summary"]["clean_reps"]
        assert s["tempo"] == [round(r["tempo"], 4) for r in reps]
        assert s["dominant_issue"] == report["summary"]["main_issue"]
        for group in GROUPS:
            values = [r["group_error_px"][group] for r in reps if r["group_error_px"][group] is not None]
            assert s["group_error_px"][group] == pytest.approx(sum(values) / len(values), abs=5e-4)
        assert s["group_error_px"]["arms"] > s["group_error_px"]["feet"]  # the scripted arms rep


def test_the_progress_page_holds_a_valid_png_plot(two_demos: Path, tmp_path: Path) -> None:
    page = tmp_path / "h.html"
    done = coach("history", "alex", "--data-dir", str(two_demos), "--out", str(page))
    assert done.returncode == 0, done.stderr
    text = page.read_text()
    assert mode(page) == 0o600  # a page of health data, like the files it is made from
    assert "<h1>Progress: alex</h1>" in text and text.count("<tr>") == 3  # header and two sessions
    (encoded,) = re.findall(r'<img alt="progress in squat" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    png = base64.b64decode(encoded, validate=True)
    assert png.startswith(PNG_MAGIC)
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[0] > 200 and image.shape[1] > 300 and image.std() > 10


def test_every_file_about_the_user_is_0600_in_0700_folders(two_demos: Path) -> None:
    private = [two_demos / "profiles", two_demos / "history"]
    files = [p for folder in private for p in folder.rglob("*") if p.is_file()]
    folders = private + [p for folder in private for p in folder.rglob("*") if p.is_dir()]
    assert len(files) == 3  # the profile and two records
    assert all(mode(p) == 0o600 for p in files) and all(mode(p) == 0o700 for p in folders)


def test_forget_deletes_everything_about_the_user_and_keeps_the_others(two_demos: Path, tmp_path: Path) -> None:
    data = tmp_path / "data"
    shutil.copytree(two_demos, data)
    model = SubnodeGWR(random_state=0).fit(generate("01", "correct"))
    model.learn_user("alex", generate("04", "correct"), force=True)
    model.learn_user("bo", generate("03", "correct"), force=True)
    save_model(model, data / "models" / "clinic.npz")
    save_profile(data / "profiles" / "bo.npz", "bo", [model.subnodes_["squat"]["bo"]])
    (data / "profiles" / "alex.npz.corrupt-20250101T000000.000000Z").write_bytes(b"an old bad profile of alex")
    (data / "report.json").write_text(json.dumps({"user": "alex", "reps": []}))
    (data / "report.html").write_text("<h1>Coaching session: alex</h1>")
    bo_profile = (data / "profiles" / "bo.npz").read_bytes()
    assert len(names_or_holds(data, "alex")) >= 7
    done = coach("history", "alex", "--forget", "--data-dir", str(data))
    assert done.returncode == 0, done.stdout + done.stderr
    for what in ("profiles/alex.npz", "history/alex", "report.json", "report.html", "models/clinic.npz"):
        assert what in done.stdout
    assert names_or_holds(data, "alex") == []
    kept = load_model(data / "models" / "clinic.npz")
    assert kept.users_ == ["bo"] and all(h.get("user") != "alex" for h in kept.history_)
    assert (data / "profiles" / "bo.npz").read_bytes() == bo_profile and load_profile(data / "profiles" / "bo.npz")[0] == "bo"
    listed = json.loads(coach("history", "--data-dir", str(data), "--json").stdout)["users"]
    assert [u["user"] for u in listed] == ["bo"]


def test_forget_says_which_file_still_names_the_user(tmp_path: Path) -> None:
    History(tmp_path).append(entry(user="alex"))
    (tmp_path / "serve.log").write_text("INFO gwr.profiles: profile of alex saved\n")
    (tmp_path / "other.log").write_text("alexander and alexa are other people\n")
    done = coach("history", "alex", "--forget", "--data-dir", str(tmp_path), "--json")
    assert done.returncode == 1
    report = json.loads(done.stdout)
    assert report["still_mentioned"] == [str(tmp_path / "serve.log")] and report["removed"]
    assert not (tmp_path / "history" / "alex").exists()


def test_forgetting_a_user_nobody_stored_says_so(tmp_path: Path) -> None:
    History(tmp_path).append(entry(user="ana"))
    done = coach("history", "zoe", "--forget", "--data-dir", str(tmp_path))
    assert done.returncode == 0 and "nothing stored about zoe" in done.stdout
    assert History(tmp_path).users() == ["ana"]


@pytest.mark.parametrize("args, says", [
    (["--data-dir", "{tmp}/missing"], "no such directory"),
    (["../ana", "--data-dir", "{tmp}"], "USER: user id"),
    (["zoe", "--data-dir", "{tmp}"], "nothing stored about 'zoe' (users: ana)"),
    (["--data-dir", "{tmp}", "--out", "{tmp}/h.html"], "--out needs a USER"),
    (["--data-dir", "{tmp}", "--forget"], "--forget needs a USER"),
    (["ana", "--data-dir", "{tmp}", "--out", "{tmp}/h.png"], "must end in .html"),
    (["ana", "--data-dir", "{tmp}", "--forget", "--out", "{tmp}/h.html"], "one or the other"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, args: list[str], says: str) -> None:
    History(tmp_path).append(entry(user="ana"))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    done = coach("history", *[a.replace("{tmp}", str(tmp_path)) for a in args])
    assert done.returncode == 2 and done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("coach history: error: ") and says in lines[0], done.stderr
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
