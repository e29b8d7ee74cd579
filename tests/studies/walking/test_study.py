"""The Ch. 2 exploration study: a cell's measures, resuming, the Table 2.2 summary."""

import json

import numpy as np
import pytest
from scipy import stats

from ocrl.benchmarks.studies.walking.study import ExploreConfig, exploration_study, run_cell, summarize


def test_cell_measures_are_consistent():
    cfg = ExploreConfig(steps=600, test_every=3, final_tests=2)
    r = run_cell("pada", 0, cfg)
    assert r["steps"] == 600
    assert 0 < r["falls"] <= r["episodes"]  # an untrained walker falls
    assert r["learn_minutes"] == pytest.approx(600 * 0.033 / 60)
    assert r["fatigue"] <= r["fatigue_sum"] + 1e-12
    assert r["fatigue"] == pytest.approx(max(r["fatigue_per_motor"].values()))
    tests = r["tests"]
    assert len(tests) >= 2 and tests[-1]["learn_steps"] == 600
    assert r["return"] == pytest.approx(np.mean([t["return"] for t in tests[-2:]]))


def test_summary_means_and_t_confidence_intervals():
    rows = [
        {"strategy": "ou", "fatigue": f, "mtbf_start_min": m, "final_mtbf_min": 1.0, "falls": 3, "return": 1.0}
        for f, m in ((1.0, None), (2.0, 4.0), (4.0, 6.0))
    ]
    s = summarize(rows)["ou"]
    v = np.array([1.0, 2.0, 4.0])
    assert s["fatigue"][0] == pytest.approx(v.mean())
    assert s["fatigue"][1] == pytest.approx(stats.t.ppf(0.975, 2) * v.std(ddof=1) / np.sqrt(3))
    assert s["mtbf_start_min"][0] == pytest.approx(5.0) and s["reached_fatigue_1"] == 2
    assert s["thesis"]["return"] == (3501, 110)


def test_study_resumes_and_refuses_another_configuration(tmp_path):
    cfg = ExploreConfig(steps=200, test_every=2, final_tests=1)
    logs = []
    res = exploration_study(tmp_path, strategies=["greedy", "egreedy"], seeds=1, cfg=cfg, log=logs.append)
    assert set(res["table"]) == {"greedy", "egreedy"} and not res["failures"]
    files = sorted((tmp_path / "cells").glob("*.json"))
    assert [f.name for f in files] == ["egreedy_seed0.json", "greedy_seed0.json"]
    stamps = [f.stat().st_mtime_ns for f in files]
    for name in ("explore.csv", "explore.json", "explore.png"):
        assert (tmp_path / name).exists()
    logs.clear()
    exploration_study(tmp_path, strategies=["greedy", "egreedy"], seeds=1, cfg=cfg, log=logs.append)
    assert any(m.startswith("explore: 2 cells done, 0 to run") for m in logs)
    assert [f.stat().st_mtime_ns for f in files] == stamps
    assert json.loads((tmp_path / "explore.json").read_text())["config"]["steps"] == 200
    with pytest.raises(ValueError, match="another configuration"):
        exploration_study(tmp_path, strategies=["greedy"], seeds=1, cfg=ExploreConfig(steps=300), log=logs.append)
    with pytest.raises(ValueError, match="unknown strategies"):
        exploration_study(tmp_path, strategies=["softmax"], seeds=1, cfg=cfg)


def test_ordering_checks_hold_on_the_thesis_table_and_fail_when_reversed():
    """The thesis's qualitative findings, checked on Table 2.2's own means, all hold; swapping PADA
    and greedy breaks the PADA ones."""
    from ocrl.benchmarks.studies.walking.study import THESIS_TABLE_2_2, _orderings

    summary = {s: {c: (v[0], v[1]) for c, v in row.items()} for s, row in THESIS_TABLE_2_2.items()}
    checks = _orderings(summary)
    assert checks and all(checks.values()), checks
    assert {"pada_family_lowest_fatigue", "pada_lowest_fatigue", "pada_more_falls_than_greedy",
            "ou_highest_return", "eou_fewer_falls_than_egreedy"} <= set(checks)  # fmt: skip
    swapped = dict(summary, pada=summary["greedy"], greedy=summary["pada"])
    bad = _orderings(swapped)
    assert not bad["pada_lowest_fatigue"] and not bad["pada_more_falls_than_greedy"]
