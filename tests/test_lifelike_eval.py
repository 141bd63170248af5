"""The lifelike table and the scoring adapter: time handed to the phase tracker, per-rep verdicts read."""
from __future__ import annotations

import json

import numpy as np

from adapters.openpose import read_sequence
from gwr.subnode import SubnodeGWR
from sim.dataset import GROUND_TRUTH_FILE, MANIFEST_FILE, generate
from sim.dataset_folder import write_dataset
from sim.experiments import IMPROVED, accuracy, config
from sim.lifelike import perform
from sim.lifelike_eval import lifelike_table
from sim.scoring import follows_time, judge
from sim.sources import DatasetObservations, Observations, Protocol


def test_the_phase_tracker_gets_the_stamps_and_its_per_rep_verdicts_are_read():
    model = SubnodeGWR().fit(generate("01", "correct"))
    perf = perform("01", "speed", "lead_in")
    verdict = judge(model, perf.keypoints, fps=perf.fps, stamps=perf.stamps)
    assert follows_time(model) and verdict.n_reps == 1 and verdict.too_fast is True
    assert verdict.score.reps[0].tempo > 1.5
    # the same frames stamped twice as far apart: half the tempo, not too fast: the stamps got through
    slow = judge(model, perf.keypoints, fps=perf.fps, stamps=2 * perf.stamps)
    assert slow.n_reps == 1 and slow.too_fast is False and slow.score.reps[0].tempo < 1.0


def test_table3_counts_a_too_fast_verdict_for_the_joints_that_move_and_collects_the_verdicts():
    model = SubnodeGWR().fit(generate("01", "correct", jitter_px=1.0, seed=0))
    obs = Observations(Protocol(avatars=("01",), views=("centered",), variants=()).check())
    tempo = []
    right, _ = accuracy(model, obs, "01", "speed", "centered", None, tempo)
    assert tempo == [("speed", True)] and right >= 0.9
    assert accuracy(model, obs, "01", "correct", "centered", None, tempo)[0] >= 0.9
    assert tempo == [("speed", True), ("correct", False)]


def test_the_lifelike_table_scores_every_case_with_both_methods_and_dtw_keeps_a_lead_in_clean():
    obs = Observations(Protocol(avatars=("01", "04"), views=("centered",), variants=("lead_in", "tempo_1.4"),
                                executions=("correct", "arms", "speed")).check())
    table = lifelike_table(obs, config(IMPROVED).model)
    assert table["overall"]["cases"] == 2 * 2 * 3 and set(table["variants"]) == {"lead_in", "tempo_1.4"}
    assert {r["body"] for r in table["cases"]} == {"same_body", "new_body"}
    lead_in = table["variants"]["lead_in"]
    assert lead_in["dtw"]["correct_clean"] == 1.0 and lead_in["dtw"]["too_fast_right"] == 1.0
    arms = [r for r in table["cases"] if r["execution"] == "arms" and r["variant"] == "lead_in"]
    assert all(r["dtw"]["accuracy"] == 1.0 for r in arms)
    assert table["scorer_follows_time"] is True and lead_in["subnode"]["too_fast_right"] is not None
    assert {r["subnode"]["reps"] for r in table["cases"]} <= {0, 1, 2} and {r["subnode"]["reps_true"]
                                                                           for r in table["cases"]} == {1}


def test_lifelike_keypoints_are_written_for_the_chosen_avatars_and_read_back_as_the_same_cases(tmp_path):
    write_dataset(tmp_path, avatars=["01", "04"], executions=["correct", "speed"], views=["centered"],
                  n_frames=20, variants=["fps_10"], lifelike_avatars=["04"])
    entries = json.loads((tmp_path / MANIFEST_FILE).read_text())["lifelike"]["sequences"]
    assert [e["path"] for e in entries] == ["lifelike/fps_10/04/correct/centered", "lifelike/fps_10/04/speed/centered"]
    cases = DatasetObservations(tmp_path).lifelike()
    perf = perform("04", "speed", "fps_10", seed=2)
    assert [c.execution for c in cases] == ["correct", "speed"] and cases[1].too_fast and cases[1].fps == 10.0
    np.testing.assert_allclose(cases[1].keypoints, perf.keypoints, atol=1e-6)
    np.testing.assert_allclose(cases[1].stamps, perf.stamps)
    assert len(read_sequence(tmp_path / entries[1]["path"])) == len(perf.stamps)
    assert json.loads((tmp_path / entries[1]["path"] / GROUND_TRUTH_FILE).read_text())["tempos"] == [round(1 / 0.6, 4)]
