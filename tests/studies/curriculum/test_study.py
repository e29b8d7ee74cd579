"""Ch. 6 curriculum learning: Leo's task family, Algorithm 3's transfer options, Table 6.4's summary."""

import json
import math

import numpy as np
import pytest

from ocrl.benchmarks.studies.curriculum.study import TARGET_FRACTION, reach, summarize
from ocrl.learning.curriculum.runner import CurriculumConfig, run_curriculum

_SMALL = {"net_arch": [16, 16], "learning_starts": 50, "batch_size": 16}


def _fake_run(curriculum, seed, returns, fall_steps, steps=1000, dt=0.03):
    tests = [[100 * (k + 1), 0, float(r), 10, 0, 0.5, 1.0, 1.0, 0.0] for k, r in enumerate(returns)]
    episodes = [[s, 0, -1.0, 5, 1] for s in fall_steps]
    cfg = {"curriculum": curriculum, "options": "pv,rb", "switch": "tim", "seed": seed}
    return {"run_config": cfg, "tasks": ["walk"], "tests": tests, "episodes": episodes, "steps": steps, "dt": dt,
            "falls": len(fall_steps), "switches": []}  # fmt: skip


def test_summary_target_time_and_falls_match_hand_computation():
    # direct final returns (last 10 % of 1000 steps = tests at steps >= 900: the last two)
    d0 = _fake_run("direct", 0, [0, 10, 50, 90, 100, 100, 100, 100, 100, 100], [50, 150, 250, 350, 450])
    d1 = _fake_run("direct", 1, [0, 20, 40, 60, 80, 100, 100, 100, 100, 100], [50, 150, 250, 350, 450, 550])
    c0 = _fake_run("2task", 0, [0, 0, 0, 60, 70, 80, 100, 100, 100, 100], [50, 150])
    c1 = _fake_run("2task", 1, [0, 0, 0, 0, 0, 0, 0, 0, 0, 0], [50])
    s = summarize([d0, d1, c0, c1], "leo")
    assert s["target_rule"] == "fraction"
    target = TARGET_FRACTION * 100.0
    assert s["target_return"] == pytest.approx(target)
    # d0: 3-test means 0, 5, 20, 50, 80 -> reached at the 5th test (step 500): falls at <= 500: 5
    assert reach(d0, target) == {"step": 500, "time_h": 500 * 0.03 / 3600, "falls": 5}
    assert reach(d1, target)["step"] == 600  # means ..., 60 (step 500), 80 (600)
    assert reach(c0, target)["step"] == 600  # (60 + 70 + 80) / 3 = 70
    assert reach(c1, target) is None
    t = s["table"]
    assert t["direct"]["success_pct"] == 100.0 and t["2task pv,rb tim"]["success_pct"] == 50.0
    assert t["direct"]["falls_to_target"]["mean"] == pytest.approx((5 + 6) / 2)
    assert t["2task pv,rb tim"]["falls_to_target"]["mean"] == 2
    assert "vs_direct" not in t["2task pv,rb tim"]  # one successful curriculum run: no test
    # the thesis's own threshold (Leo: 526) is beyond every fake return
    assert s["thesis_target_return"] == 526 and s["at_thesis_target"]["direct"]["success_pct"] == 0.0


def test_given_target_replaces_the_63_percent_target(tmp_path, capsys):
    """Curriculum runs without direct runs beside them, against an earlier study's target."""
    from ocrl.benchmarks.cli import main

    c0 = _fake_run("2task", 0, [0, 0, 0, 60, 70, 80, 100, 100, 100, 100], [50, 150, 650])
    c1 = _fake_run("2task", 1, [0, 10, 20, 30, 40, 40, 40, 40, 40, 40], [50])
    s = summarize([c0, c1], "leo", target=50.0)
    assert s["target_rule"] == "given" and s["target_return"] == 50.0
    e = s["table"]["2task pv,rb tim"]
    # c0: 3-test means 0, 20, 43.3, 70 -> reached at step 600 after the falls at 50 and 150; c1 peaks at 40
    assert e["falls_to_target_per_seed"] == {0: 2, 1: None} and e["success_pct"] == 50.0
    assert "success_vs_direct" not in e  # no direct learning to compare with
    assert summarize([c0, c1], "leo")["target_return"] is None  # without it, no direct runs: no target
    with pytest.raises(ValueError, match="finite"):
        summarize([c0], "leo", target=float("nan"))
    cells = tmp_path / "cells"
    cells.mkdir()
    for r in (c0, c1):
        r.update(status="ok", config={"system": "leo"}, wall_s=1.0)
        r["run_config"]["system"] = "leo"
        (cells / f"2task_pv-rb_tim_seed{r['run_config']['seed']}.json").write_text(json.dumps(r))
    assert main(["curriculum-status", str(tmp_path), "--summary", "--target", "50"]) == 0
    out = capsys.readouterr().out
    assert "target return: 50.0 (given)" in out


def test_testing_windows_match_hand_counts(tmp_path, capsys):
    """Per-window falls and testing means of a hand-built 2-task run (switch at step 300)."""
    from ocrl.benchmarks.cli import main
    from ocrl.benchmarks.studies.curriculum.study import testing_windows

    # tests: [step, task, return, length, fell, 3 indicators, distance]
    tests = [[100, 0, -10.0, 20, 1, 0, 0, 0, 0.0], [250, 0, -30.0, 40, 0, 0, 0, 0, 0.5],
             [400, 1, 100.0, 100, 0, 0, 0, 0, 2.0], [500, 1, 300.0, 60, 1, 0, 0, 0, 4.0]]  # fmt: skip
    episodes = [[50, 0, -1.0, 5, 1], [150, 0, -1.0, 5, 0], [200, 0, -1.0, 5, 1], [300, 0, -1.0, 5, 1],
                [450, 1, -1.0, 5, 1], [590, 1, -1.0, 5, 0]]  # fmt: skip
    run = {"run_config": {"curriculum": "2task", "options": "pv,rb", "switch": "tim", "seed": 0, "system": "leo"},
           "tasks": ["balance", "walk"], "tests": tests, "episodes": episodes, "steps": 600, "dt": 0.5,
           "falls": 4, "switches": [[300, 0, 1]]}  # fmt: skip
    w = testing_windows(run, 300)
    assert [(r["start"], r["end"], r["task"]) for r in w] == [(0, 300, "balance"), (300, 600, "walk")]
    # falls at 50, 200, 300 (episode ends <= 300) then 450
    assert [r["falls"] for r in w] == [3, 1] and sum(r["falls"] for r in w) == run["falls"]
    assert w[0]["tests"] == 2 and w[0]["return"] == -20.0 and w[0]["seconds"] == 15.0
    assert w[0]["fell_pct"] == 50.0 and w[0]["distance"] == 0.25
    assert w[1]["return"] == 200.0 and w[1]["seconds"] == 40.0 and w[1]["distance"] == 3.0
    # windows 0-250 (tests at 100, 250; falls 50, 200), 250-500 (400, 500; 300, 450), 500-600 (none)
    w = testing_windows(run, 250)
    assert [r["tests"] for r in w] == [2, 2, 0] and [r["falls"] for r in w] == [2, 2, 0] and w[2]["end"] == 600
    assert w[2]["task"] == "walk" and np.isnan(w[2]["return"])  # no tests: task from the switches
    with pytest.raises(ValueError, match="positive"):
        testing_windows(run, 0)
    run["tests"] = [t[:8] for t in tests]  # an old record without distances
    assert np.isnan(testing_windows(run, 300)[1]["distance"])
    cells = tmp_path / "cells"
    cells.mkdir()
    (cells / "2task_pv-rb_tim_seed0.json").write_text(json.dumps(dict(run, tests=tests, status="ok", wall_s=1.0)))
    assert main(["curriculum-status", str(tmp_path), "--windows", "300"]) == 0
    out = capsys.readouterr().out
    assert "2task_pv-rb_tim_seed0: per 300 learning steps" in out
    assert "300-600     walk" in out


def test_direct_return_is_the_best_window_not_the_collapsed_end():
    from ocrl.benchmarks.studies.curriculum.study import final_return, peak_return

    # learns, then collapses: the final 10 % say -50, the best 20 % window (two tests) 100
    r = _fake_run("direct", 0, [0, 50, 100, 100, 100, 100, -50, -50, -50, -50], [10])
    assert final_return(r) == -50.0
    assert peak_return(r, 0.2) == 100.0 and peak_return(r, 0.1) == 100.0
    # windows must end within the run: the last test (step 1000) starts no 10 % window
    assert peak_return(_fake_run("direct", 0, [0] * 9 + [500], [10]), 0.1) == 0.0
    s = summarize([r], "leo")
    assert s["target_rule"] == "fraction" and s["target_return"] == pytest.approx(TARGET_FRACTION * 100.0)


def test_summary_significance_is_scipys():
    from scipy import stats

    rng = np.random.default_rng(4)
    runs, falls = [], {"direct": [], "2task": []}
    for cur, n_falls in (("direct", 40), ("2task", 20)):
        for k in range(6):
            nf = int(n_falls + rng.integers(-5, 6))
            falls[cur].append(nf)
            runs.append(_fake_run(cur, k, [100.0] * 10, list(range(1, nf + 1))))
    s = summarize(runs, "leo")
    v = s["table"]["2task pv,rb tim"]["vs_direct"]
    assert v["welch_p"] == pytest.approx(stats.ttest_ind(falls["2task"], falls["direct"], equal_var=False).pvalue)
    assert v["falls_reduction_pct"] == pytest.approx(100 * (1 - np.mean(falls["2task"]) / np.mean(falls["direct"])))
    assert v["significant_5pct"] and not math.isnan(v["mannwhitney_p"])


def test_falls_per_phase_and_success_match_hand_counts():
    from scipy import stats

    # direct: falls at steps 100, 200, ... ; 2-task switches at 500 (episodes end at the fall step)
    d = [_fake_run("direct", k, [100.0] * 10, list(range(100, 1001, 100))[: 8 + k]) for k in range(3)]
    c = [_fake_run("2task", k, [0.0] * 10, f) for k, f in enumerate([[100], [100, 200, 600], [100, 600, 700]])]
    for r in c:
        r["switches"] = [[500, 0, 1]]
    s = summarize(d + c, "leo")
    fb = s["falls_budget"]["2task pv,rb tim"]
    assert fb["boundaries"] == [500]
    p0, p1 = fb["phases"]
    assert p0["steps"] == [0, 500] and p1["steps"] == [500, 1000]
    # direct: 5 falls at <= 500 in every run; after: 3, 4, 5; 2-task: 1, 2, 1 before and 0, 1, 2 after
    assert p0["direct"]["mean"] == 5 and p0["curriculum"]["mean"] == pytest.approx(4 / 3)
    assert p0["change_pct"] == pytest.approx(100 * (4 / 15 - 1))
    assert p1["direct"]["mean"] == 4 and p1["curriculum"]["mean"] == 1
    assert p1["welch_p"] == pytest.approx(stats.ttest_ind([0, 1, 2], [3, 4, 5], equal_var=False).pvalue)
    assert fb["total"]["curriculum"]["mean"] == pytest.approx(7 / 3) and fb["total"]["direct"]["mean"] == 9
    # the 2-task runs never reach 63 % of 100: 0 of 3 against 3 of 3
    sv = s["table"]["2task pv,rb tim"]["success_vs_direct"]
    assert sv["reached"] == [0, 3] and sv["of"] == [3, 3]
    assert sv["fisher_p"] == pytest.approx(stats.fisher_exact([[0, 3], [3, 0]]).pvalue)


def test_status_summary_over_finished_cells_and_mixed_folders(tmp_path, capsys):
    from ocrl.benchmarks.cli import main
    from ocrl.benchmarks.studies.curriculum.study import finished_summary

    cells = tmp_path / "cells"
    cells.mkdir()
    runs = [_fake_run("direct", k, [0, 50, 100, 100, 100, 100, 100, 100, 100, 100], [10 * (k + 1)]) for k in range(2)]
    runs.append(_fake_run("2task", 0, [0] * 10, [5]))
    runs[-1]["switches"] = [[300, 0, 1]]
    for r in runs:
        r.update(status="ok", config={"system": "leo", "total_steps": 1000}, wall_s=1.0)
        r["run_config"]["system"] = "leo"
        name = "direct" if r["run_config"]["curriculum"] == "direct" else "2task_pv-rb_tim"
        (cells / f"{name}_seed{r['run_config']['seed']}.json").write_text(json.dumps(r))
    sidecar = {"step": 50, "budget": 1000, "falls": 3, "wall_s": 2.0}
    (cells / "2task_pv-rb_tim_seed1.ckpt.json").write_text(json.dumps(sidecar))
    res = finished_summary(tmp_path)
    assert res["runs"] == 3 and res == {"runs": 3, **summarize(runs, "leo")}  # the sidecar is no run
    assert main(["curriculum-status", str(tmp_path), "--summary"]) == 0
    out = capsys.readouterr().out
    assert "summary of the 3 finished runs" in out and "reached by 0/1 runs against direct's 2/2" in out
    bad = dict(runs[0], config={"system": "leo", "total_steps": 2000})
    (cells / "direct_seed7.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="mixes configurations: direct_seed7"):
        finished_summary(tmp_path)


@pytest.mark.slow
def test_study_writes_results_and_resumes(tmp_path):
    from ocrl.benchmarks.studies.curriculum.study import curriculum_study

    base = CurriculumConfig(system="leo", total_steps=300, tim_steps=(100,), test_every=3, hyper=_SMALL)
    variants = [("direct", "", "tim"), ("2task", "pv,rb", "tim")]
    res = curriculum_study(tmp_path, base, variants, seeds=1, log=lambda m: None)
    assert not res["failures"]
    assert set(res["table"]) == {"direct", "2task pv,rb tim"}
    for f in ("curriculum.json", "curriculum.csv", "curriculum.png"):
        assert (tmp_path / f).stat().st_size > 0
    cells = sorted(p.name for p in (tmp_path / "cells").iterdir())
    assert cells == ["2task_pv-rb_tim_seed0.json", "direct_seed0.json"]
    logs = []
    again = curriculum_study(tmp_path, base, variants, seeds=1, log=logs.append)
    assert any("2 cells done, 0 to run" in m for m in logs)
    assert again["table"]["direct"]["falls_total"] == res["table"]["direct"]["falls_total"]
    # a second process's seed range in the same folder: each summary covers every finished seed
    other = curriculum_study(tmp_path, base, variants, seeds=1, first_seed=1, log=lambda m: None)
    assert other["table"]["direct"]["seeds"] == [0, 1] and other["table"]["2task pv,rb tim"]["runs"] == 2


def test_cli_rejects_bad_curriculum_arguments(tmp_path):
    from ocrl.benchmarks.cli import main

    assert main(["curriculum", "--system", "hopper", "--curriculum", "3task", "--out", str(tmp_path)]) == 2
    assert main(["curriculum", "--options", "pv,zz", "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert main(["curriculum", "--system", "hopper", "--torso-mass-scale", "1.6", "--out", str(tmp_path)]) == 2
    assert main(["curriculum", "--checkpoint-every", "0", "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert not (tmp_path / "cells").exists()  # refused before any run started


def test_switch_dataset_search_trains_a_usable_rnn_switch(tmp_path):
    """CE over TIM durations with real (tiny) runs, resumable; the GRU trained on its dataset
    drives an RNN-switched run."""
    from ocrl.benchmarks.studies.curriculum.dataset import switch_dataset, train_switch_model
    from ocrl.learning.curriculum.cem import CEConfig

    base = CurriculumConfig(system="leo", curriculum="2task", total_steps=240, test_every=2, hyper=_SMALL)
    ce = CEConfig(iterations=1, n_runs=3, elite=0.5, quantum=60, seed=0)
    res = switch_dataset(base, target=-1e9, max_steps=[180], out=tmp_path, ce=ce, log=lambda m: None)
    assert len(res["ce"]["runs"]) == 3 and all(r["score"] is not None for r in res["ce"]["runs"])
    saved = sorted((tmp_path / "runs").iterdir())
    assert 1 <= len(saved) <= 3 and res["dataset"]
    for ind, tasks in res["dataset"]:
        assert np.asarray(ind).shape[1] == 3 and set(tasks) <= {0, 1}
    best = max(r["score"] for r in res["ce"]["runs"])
    assert res["chosen_durations"][0] in [r["durations"] for r in res["ce"]["runs"] if r["score"] == best]
    logs = []
    switch_dataset(base, target=-1e9, max_steps=[180], out=tmp_path, ce=ce, log=logs.append)  # resumes
    assert len(sorted((tmp_path / "runs").iterdir())) == len(saved)
    info = train_switch_model(res, tmp_path / "gru.pt", epochs=5)
    assert "train_loss" in info
    rnn = CurriculumConfig(system="leo", curriculum="2task", switch="rnn", rnn_model=str(tmp_path / "gru.pt"),
                           total_steps=120, test_every=2, hyper=_SMALL)  # fmt: skip
    out = run_curriculum(rnn)
    assert out["steps"] == 120
    with pytest.raises(ValueError, match="no steps"):
        switch_dataset(base, target=0.0, max_steps=[240], out=tmp_path, ce=ce)


def test_cli_curriculum_rnn_rejects_bad_durations(tmp_path):
    from ocrl.benchmarks.cli import main

    args = ["curriculum-rnn", "--target", "0", "--steps", "1000", "--out", str(tmp_path)]
    assert main(args + ["--max-steps", "500"]) == 2  # 3task needs two durations
    assert main(args + ["--max-steps", "600", "600"]) == 2  # nothing left for walking


@pytest.mark.slow
def test_cli_curriculum_prints_both_tables(tmp_path, capsys):
    from ocrl.benchmarks.cli import main

    args = ["curriculum", "--steps", "150", "--tim-steps", "60", "--seeds", "1", "--out", str(tmp_path)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "63 % of direct learning's best 10 % window" in out and "the thesis's Table 6.4 threshold" in out
    lines = out.splitlines()
    assert sum(ln.startswith("2task pv,rb tim ") for ln in lines) == 2  # a row in each table
    assert "falls per phase, 2task pv,rb tim against direct learning between the same steps:" in lines
    res = json.loads((tmp_path / "curriculum.json").read_text())
    ph = res["falls_budget"]["2task pv,rb tim"]
    assert ph["boundaries"] == [60] and any(ln.startswith("  steps 0-60: ") for ln in lines)
    total = f"  whole budget: {ph['total']['curriculum']['mean']:.3g} vs {ph['total']['direct']['mean']:.3g} "
    assert any(ln.startswith(total) for ln in lines)
