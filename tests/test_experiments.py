"""The paper's experiments on a reduced run (3 avatars, 2 views): orderings, targets, outputs."""
from __future__ import annotations

import json

import numpy as np
import pytest

from controller.cli import main
from gwr.body25 import JOINTS
from sim.experiments import IMPROVED, PAPER, Observations, Protocol, run_experiments

REDUCED = dict(avatars=("01", "04", "09"), views=("centered", "rotated"), variants=("lead_in", "tempo_1.25"))


@pytest.fixture(scope="module")
def results():
    return run_experiments(Protocol(**REDUCED))


def test_subnode_replay_has_the_smallest_error_in_table2(results):
    t2 = results.tables["table2"]
    assert t2["Subnode-GWR"]["average"] < t2["Episodic-GWR"]["average"]
    assert t2["Subnode-GWR"]["average"] < t2["Gamma-GWR"]["average"]


def test_gamma_error_grows_with_the_horizon_until_the_chain_loops(results):
    t1 = results.tables["table1"]
    avg = dict(zip(t1["horizons"], t1["average"]))
    assert avg[1] < avg[5] < avg[10] < avg[25]
    # saturated: the long chains are stuck in a loop far from the moving avatar
    assert min(avg[50], avg[100]) > 2 * avg[10]
    assert t1["looping"]["period"] is not None and t1["looping"]["from_frame"] < 50


def test_improved_configuration_meets_the_accuracy_targets(results):
    imp = results.tables["configs"][IMPROVED]
    assert imp["table3"]["overall"] >= 0.95
    assert imp["table4_average"] >= 0.93


def test_paper_faithful_configuration_is_reported_beside_the_improved_one(results):
    t = results.tables
    assert t["table3_paper"] == t["configs"][PAPER]["table3"]
    assert t["table3"] == t["configs"][IMPROVED]["table3"]
    assert t["table3_paper"]["overall"] <= t["table3"]["overall"]


def test_earlier_avatars_are_not_forgotten_by_the_improved_configuration(results):
    assert results.tables["forgetting"][IMPROVED] == 0.0


def test_training_baseline_and_test_are_distinct_noise_draws_with_holds_frozen():
    obs = Observations(Protocol(**REDUCED))
    train, test = obs.train(), obs.test("01", "correct")
    assert not np.array_equal(train, test)
    assert not np.array_equal(obs.baseline("04"), obs.test("04", "correct"))
    assert np.array_equal(test[0], test[1])  # the first frames hold the standing pose


def test_eval_command_writes_tables_report_and_figures(tmp_path):
    out = tmp_path / "eval"
    assert main(["eval", "--out", str(out), "--avatars", "01,04,09", "--views", "centered,rotated",
                 "--variants", "lead_in"]) == 0
    tables = json.loads((out / "tables.json").read_text())
    t1, t2, t3, t4 = (tables[k] for k in ("table1", "table2", "table3", "table4"))
    assert t1["horizons"] == [1, 5, 10, 25, 50, 100]
    assert set(t1["joints"]) == set(JOINTS) and len(t1["average"]) == 6
    assert set(t2) == {"Gamma-GWR", "Episodic-GWR", "Subnode-GWR"}
    assert all(set(t2[a]["joints"]) == set(JOINTS) for a in t2)
    assert set(t3["avatars"]) == {"01", "04", "09"}
    assert set(t3["avatars"]["01"]) == {"correct", "arms", "head", "legs", "side", "speed"}
    assert set(t3["average"]) == set(t3["std"]) == set(t3["avatars"]["01"])
    assert set(t4) == {"centered", "rotated"} and {"average", "std", "speed"} <= set(t4["rotated"])
    assert "table3_paper" in tables and "table4_paper" in tables
    report = (out / "report.md").read_text()
    assert "0.899" in report and "paper-faithful" in report
    for name in ("gamma_looping.png", "comparison.png", "table3_heatmap.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_eval_command_rejects_a_run_without_the_expert(tmp_path, capsys):
    assert main(["eval", "--out", str(tmp_path / "x"), "--avatars", "04,09"]) == 2
    assert "expert 01" in capsys.readouterr().err
