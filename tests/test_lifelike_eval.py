"""The lifelike table and the scoring adapter: time handed to a scorer that takes it, per-rep verdicts read."""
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


class TimedSubnodeGWR(SubnodeGWR):
    """A scorer that takes time stamps and reports reps (as a phase tracker does): a unit-test stand-in."""

    def score(self, X_attempt, exercise="squat", user=None, *, flag_fraction=0.1, stamps=None, fps=30.0):
        self.seen = (None if stamps is None else np.asarray(stamps), fps)
        result = super().score(X_attempt, exercise, user, flag_fraction=flag_fraction)
        result.reps = [{"index": 0, "too_fast": True}]
        for joint in result.joints.values():
            joint.flagged = False
        return result


def test_the_frame_locked_scorer_gets_no_time_and_reports_no_reps():
    model = SubnodeGWR().fit(generate("01", "correct"))
    verdict = judge(model, generate("01", "arms"), fps=10.0, stamps=np.arange(100) / 10.0)
    assert not follows_time(model) and verdict.too_fast is None and verdict.n_reps is None
    assert verdict.flagged.shape == (25,) and verdict.flagged.any()


def test_a_scorer_that_follows_time_gets_the_stamps_and_its_per_rep_verdicts_are_read():
    model = TimedSubnodeGWR().fit(generate("01", "correct"))
    perf = perform("01", "speed", "fps_10")
    verdict = judge(model, perf.keypoints, fps=perf.fps, stamps=perf.stamps)
    assert follows_time(model) and model.seen[1] == 10.0 and np.array_equal(model.seen[0], perf.stamps)
    assert verdict.too_fast is True and verdict.n_reps == 1
    # Table 3's speed execution: a coach that says "too fast" is right with every joint green
    obs = Observations(Protocol(avatars=("01",), views=("centered",), variants=()).check())
    tempo = []
    assert accuracy(model, obs, "01", "speed", "centered", None, tempo) == (1.0, None)
    assert accuracy(model, obs, "01", "arms", "centered", None, tempo)[0] < 1.0  # arms stay an error
    assert tempo == [("speed", True), ("arms", True)]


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
    assert table["scorer_follows_time"] is False and lead_in["subnode"]["too_fast_right"] is None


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
