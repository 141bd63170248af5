"""`coach dataset --estimator mediapipe` (rendered frames, MediaPipe for real, cached) and `coach eval --dataset`.

A tiny dataset: avatar 01, two executions, the centred view, a few frames, plus one lifelike variant;
rendered and estimated through a pool of two worker processes. The full run (240 sequences of 100
frames) is a command to time, not a test.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from adapters.openpose import read_sequence
from adapters.pose_estimator import mediapipe_available
from controller.cli import main
from gwr.body25 import JOINTS
from sim.dataset import GROUND_TRUTH_FILE, MANIFEST_FILE, generate, ground_truth, ground_truth_json
from sim.dataset_folder import write_dataset
from sim.estimated import PARTIAL_DIR, SEQUENCE_FILE
from sim.experiments import run_experiments
from sim.lifelike import perform
from sim.sources import DatasetObservations, Observations, Protocol

needs_mediapipe = pytest.mark.skipif(not mediapipe_available(), reason="mediapipe ([camera] extra) not installed")
TINY = ["--avatars", "01", "--executions", "correct,arms", "--views", "centered", "--frames", "12"]
LIFELIKE = ["--lifelike", "--variants", "fps_8"]
TESTS = ["01/correct/centered", "01/arms/centered"]
ALL = ["training/01/correct/centered", "enrolment/01/correct/centered", *TESTS,
       "lifelike/fps_8/01/correct/centered", "lifelike/fps_8/01/arms/centered"]


def _files(root: Path) -> dict[str, bytes]:
    """Every file's bytes but the run's own records (the manifest's last-run figures, the workers' log)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
            and p.name not in ("estimator.log", MANIFEST_FILE)}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("mp") / "ds"
    assert main(["dataset", "--estimator", "mediapipe", "--out", str(out), *TINY, *LIFELIKE, "--workers", "2"]) == 0
    return out


@needs_mediapipe
def test_every_recording_is_rendered_estimated_and_written_beside_its_exact_ground_truth(tiny):
    manifest = json.loads((tiny / MANIFEST_FILE).read_text())
    assert manifest["estimator"]["name"] == "mediapipe" and manifest["estimator"]["mode"] == "tracking"
    assert [s["path"] for s in manifest["sequences"]] == ALL[:4]
    assert [s["path"] for s in manifest["lifelike"]["sequences"]] == ALL[4:]
    for path, execution in zip(TESTS, ("correct", "arms")):
        seq = read_sequence(tiny / path)
        assert len(seq) == 12 and not seq.missing.any()
        truth = generate("01", execution, n_frames=12)
        error = np.linalg.norm(seq.keypoints[..., :2] - truth[..., :2], axis=-1)
        assert np.median(error) < 8.0  # MediaPipe found the rendered body where the skeleton is
        assert json.loads((tiny / path / GROUND_TRUTH_FILE).read_text()) == json.loads(json.dumps(
            ground_truth_json(ground_truth("01", execution, n_frames=12))))
        record = json.loads((tiny / path / SEQUENCE_FILE).read_text())
        assert len(record["key"]) == 64 and record["frames"] == 12 and record["take"] == "test"
    assert not (tiny / PARTIAL_DIR).exists()


@needs_mediapipe
def test_the_takes_are_distinct_recordings_and_the_lifelike_ones_keep_their_stamps(tiny):
    test = read_sequence(tiny / "01/correct/centered").keypoints
    training = read_sequence(tiny / "training/01/correct/centered").keypoints
    assert not np.array_equal(test, training)  # another draw of the camera's sensor noise
    assert np.abs(test[..., :2] - training[..., :2]).mean() < 2.0
    perf = perform("01", "arms", "fps_8", seed=2)
    truth = json.loads((tiny / "lifelike/fps_8/01/arms/centered" / GROUND_TRUTH_FILE).read_text())
    assert truth["fps"] == 8.0 and truth["too_fast"] is False and truth["red"] == [bool(r) for r in perf.truth_red]
    assert np.allclose(truth["stamps"], perf.stamps) and len(read_sequence(tiny / ALL[-1])) == len(perf.stamps)


@needs_mediapipe
def test_a_second_run_redoes_nothing_and_a_changed_input_redoes_its_sequences(tiny, capsys):
    before = _files(tiny)
    assert main(["dataset", "--estimator", "mediapipe", "--out", str(tiny), *TINY, *LIFELIKE]) == 0
    assert "(0 rendered and estimated" in capsys.readouterr().out
    assert _files(tiny) == before
    last = json.loads((tiny / MANIFEST_FILE).read_text())["estimation"]["last_run"]
    assert last["estimated"] == 0 and last["cached"] == len(ALL)
    # one sequence by hand, in this process: the pool's keypoints are MediaPipe's, bit for bit
    other = tiny.parent / "one"
    args = ["--avatars", "01", "--executions", "arms", "--views", "centered", "--frames", "12", "--workers", "1"]
    assert main(["dataset", "--estimator", "mediapipe", "--out", str(other), *args]) == 0
    assert (other / TESTS[1] / "frame_000000000005_keypoints.json").read_bytes() == \
        before[f"{TESTS[1]}/frame_000000000005_keypoints.json"]
    assert main(["dataset", "--estimator", "mediapipe", "--out", str(other), *args, "--sensor-noise", "4"]) == 0
    assert "(3 rendered and estimated" in capsys.readouterr().out.splitlines()[-1]


def finished(out: Path) -> list[Path]:
    """The sequence files of the sequences moved into place (not those still being written under
    the partial folder, which a kill leaves behind to be done again)."""
    return [p for p in out.rglob(SEQUENCE_FILE) if PARTIAL_DIR not in p.relative_to(out).parts]


@needs_mediapipe
def test_an_interrupted_run_keeps_its_whole_sequences_and_the_next_one_resumes(tmp_path, capsys):
    out = tmp_path / "ds"
    args = ["dataset", "--estimator", "mediapipe", "--out", str(out), "--avatars", "01",
            "--executions", "correct,arms", "--views", "centered", "--frames", "20", "--workers", "1"]
    proc = subprocess.Popen([sys.executable, "-m", "controller.cli", *args], cwd=Path(__file__).parents[1],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": "."})
    try:
        deadline = time.monotonic() + 120
        while not finished(out) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    done = {str(p.parent.relative_to(out)) for p in finished(out)}
    assert 1 <= len(done) < 4 and not (out / MANIFEST_FILE).exists()
    kept = {d: (out / d / SEQUENCE_FILE).stat().st_mtime_ns for d in done}
    assert main(args) == 0
    assert f"({4 - len(done)} rendered and estimated" in capsys.readouterr().out
    assert {d: (out / d / SEQUENCE_FILE).stat().st_mtime_ns for d in done} == kept
    assert len(list(out.rglob(SEQUENCE_FILE))) == 4 and not (out / PARTIAL_DIR).exists()
    assert all(len(read_sequence(p.parent)) == 20 for p in out.rglob(SEQUENCE_FILE))


@needs_mediapipe
def test_eval_on_the_mediapipe_dataset_writes_every_table_dtw_and_the_lifelike_table(tiny, tmp_path):
    out = tmp_path / "eval"
    assert main(["eval", "--dataset", str(tiny), "--out", str(out)]) == 0
    tables = json.loads((out / "tables.json").read_text())
    assert tables["source"]["estimator"]["name"] == "mediapipe" and tables["source"]["takes_missing"] == []
    assert set(tables["table2"]["Subnode-GWR"]["joints"]) == set(JOINTS)
    assert set(tables["table3"]["avatars"]) == {"01"} and set(tables["table4"]) == {"centered"}
    assert set(tables["dtw"]) == {"own", "expert"} and 0.0 <= tables["dtw"]["own"]["table3"]["overall"] <= 1.0
    life = tables["lifelike"]
    assert list(life["variants"]) == ["fps_8"] and life["overall"]["cases"] == 2
    assert {r["execution"] for r in life["cases"]} == {"correct", "arms"}
    report = (out / "report.md").read_text()
    assert "seen by mediapipe" in report and "## DTW baseline, same run" in report
    assert "Episodic below Gamma" in report and "## Lifelike performances" in report
    for name in ("views.png", "lifelike.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_eval_on_a_keypoint_dataset_folder_equals_eval_in_memory(tmp_path):
    names = dict(avatars=("01", "04"), executions=("correct", "arms", "speed"), views=("centered", "translated"))
    write_dataset(tmp_path, **names, jitter_px=1.0, variants=["tempo_1.4"])
    on_disk = run_experiments(source=DatasetObservations(tmp_path)).tables
    in_memory = run_experiments(source=Observations(Protocol(**names, variants=("tempo_1.4",)).check())).tables
    assert on_disk["source"]["kind"] == "dataset" and in_memory["source"]["kind"] == "simulated"
    for key in ("table1", "table2", "configs", "dtw", "lifelike"):
        assert json.dumps(on_disk[key], sort_keys=True) == json.dumps(in_memory[key], sort_keys=True), key


def test_eval_refuses_a_folder_that_is_not_a_dataset_in_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["eval", "--dataset", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "manifest.json: missing" in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    write_dataset(tmp_path / "ds", avatars=["01"], executions=["correct"], views=["centered"], n_frames=10)
    assert main(["eval", "--dataset", str(tmp_path / "ds"), "--avatars", "01,02", "--out", str(tmp_path / "o")]) == 2
    assert "no avatar 02" in capsys.readouterr().err
