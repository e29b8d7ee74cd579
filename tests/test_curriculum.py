"""Ch. 6 curriculum learning: Leo's task family, Algorithm 3's transfer options, Table 6.4's summary."""

import json
import math

import numpy as np
import pytest

from ocrl.benchmarks.studies.curriculum.study import TARGET_FRACTION, reach, summarize
from ocrl.learning.curriculum.runner import CurriculumConfig, _rebuffer, parse_options, run_curriculum
from ocrl.learning.curriculum.tasks import make_task, reward_difference
from ocrl.learning.envs.leo_walk import LOWER_BODY


@pytest.fixture(scope="module")
def leo_tasks():
    return {t: make_task("leo", t, seed=3) for t in ("upper", "balance", "walk")}


def test_leo_tasks_share_spaces(leo_tasks):
    spaces = {(e.observation_space.shape, e.action_space.shape) for e in leo_tasks.values()}
    assert spaces == {((15,), (6,))}
    for e in leo_tasks.values():
        obs, _ = e.reset(seed=1)
        assert obs.shape == (15,) and np.all(np.isfinite(obs))


def test_leo_rewards_follow_table_6_2(leo_tasks):
    """Walking and balancing rewards recomputed from the transition (u in volts, the hip's
    forward velocity at the end of the step); their difference is reward_difference's."""
    rng = np.random.default_rng(0)
    for name in ("balance", "walk"):
        env = leo_tasks[name]
        obs, _ = env.reset(seed=2)
        for _ in range(40):
            a = rng.uniform(-1, 1, 6)
            nxt, r, term, trunc, info = env.step(a)
            u = info["u"]
            np.testing.assert_allclose(u[:6], np.clip(a, -1, 1) * env.u_max)
            r_b = -0.014 * float(u[:6] @ u[:6]) - 75.0 * info["fell"]
            dr = 10.0 * info["x"][10] - 1.5
            expected = r_b + (dr if name == "walk" else 0.0)
            assert r == pytest.approx(expected, rel=1e-9, abs=1e-9)
            assert reward_difference("leo", obs[None], a[None], nxt[None])[0] == pytest.approx(dr, rel=1e-6, abs=1e-5)
            obs = nxt
            if term or trunc:
                obs, _ = env.reset()


def test_balancing_starts_standing_walking_with_a_leg_forward(leo_tasks):
    """Lowest point of each foot: both on the ground (within the 5-degree pose noise, < 1 cm)
    when standing; the swing foot clear of the ground (> 1.5 cm) in the walking pose."""
    for name, both_down in (("balance", True), ("walk", False)):
        env = leo_tasks[name]
        for seed in range(4):
            env.reset(seed=seed)
            z = env.sim.contact_points(env.x[:10])[:, 1]
            feet = sorted([min(z[0], z[1]), min(z[2], z[3])])
            assert abs(feet[0]) < 1e-9, feet  # lowered onto the ground
            assert bool(feet[1] < 0.01) is both_down and bool(feet[1] > 0.015) is not both_down, (name, feet)


def test_upper_body_task_locks_knees_and_ankles(leo_tasks):
    env = leo_tasks["upper"]
    assert set(env.sim.params.locked) == set(LOWER_BODY)
    env.reset(seed=0)
    q0 = env.x[3:9].copy()
    for _ in range(60):  # 1.8 s of full-voltage bang-bang on every leg joint
        _, _, term, _, _ = env.step(np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0]))
        if term:
            break
    dq = np.abs(env.x[3:9] - q0)
    locked = dq[[1, 2, 4, 5]]
    assert locked.max() < 1e-3, dq
    assert max(dq[0], dq[3]) > 0.1, dq  # the hips still move


def test_lock_rejects_unknown_joint():
    from ocrl.models.leo_walk import LeoWalkParams

    with pytest.raises(ValueError, match="unknown joints"):
        LeoWalkParams(locked=("elbow",))


def test_parse_options():
    assert parse_options("pv,rb", 1) == (("pv", "rb"),)
    assert parse_options("pv,rb", 2) == (("pv", "rb"), ("pv", "rb"))
    assert parse_options("pv+rb", 2) == (("pv",), ("rb",))
    assert parse_options("none", 1) == ((),)
    with pytest.raises(ValueError, match="unknown transfer"):
        parse_options("pv,xx", 1)
    with pytest.raises(ValueError, match="exclude"):
        parse_options("rb,rr", 1)
    with pytest.raises(ValueError, match="sets for"):
        parse_options("pv+rb+rr", 2)


def _filled_buffer(env, n, capacity):
    from stable_baselines3.common.buffers import ReplayBuffer

    buf = ReplayBuffer(capacity, env.observation_space, env.action_space, device="cpu", n_envs=1)
    rng = np.random.default_rng(1)
    for k in range(n):
        o = rng.normal(size=(1, 15)).astype(np.float32)
        buf.add(o, o + 1, rng.uniform(-1, 1, (1, 6)), np.array([float(k)]), np.array([False]), [{}])
    return buf


class _Spaces:
    def __init__(self, env):
        self.observation_space, self.action_space = env.observation_space, env.action_space


def test_rebuffer_keeps_newest_in_order_and_relabels(leo_tasks):
    env = leo_tasks["walk"]
    old = _filled_buffer(env, 13, capacity=10)  # wrapped around: holds rewards 3..12
    new = _rebuffer(_Spaces(env), old, capacity=6, reward_offset=None, system="leo")
    np.testing.assert_array_equal(new.rewards[:6, 0], np.arange(7, 13, dtype=np.float32))
    assert new.full and new.pos == 0
    big = _rebuffer(_Spaces(env), old, capacity=20, reward_offset=1.0, system="leo")
    assert big.pos == 10 and not big.full
    dr = 10.0 * big.next_observations[:10, 0, 14] - 1.5
    np.testing.assert_allclose(big.rewards[:10, 0], np.arange(3, 13) + dr, rtol=1e-6, atol=1e-5)
    assert _rebuffer(_Spaces(env), None, capacity=5, reward_offset=None, system="leo").pos == 0


def test_config_validation():
    with pytest.raises(ValueError, match="unknown system"):
        CurriculumConfig(system="cassie")
    with pytest.raises(ValueError, match="lacks"):
        CurriculumConfig(system="hopper", curriculum="3task")
    with pytest.raises(ValueError, match="rnn_model"):
        CurriculumConfig(switch="rnn")
    with pytest.raises(ValueError, match="tim_steps"):
        CurriculumConfig(tim_steps=(10, 10))
    with pytest.raises(ValueError, match="no steps"):
        CurriculumConfig(total_steps=100, tim_steps=(100,))
    with pytest.raises(ValueError, match="hyper"):
        CurriculumConfig(hyper={"lr": 1})


_SMALL = {"net_arch": [16, 16], "learning_starts": 50, "batch_size": 16}


def test_two_task_run_switches_on_time_and_counts_falls():
    cfg = CurriculumConfig(
        system="leo", curriculum="2task", options="pv,rb", total_steps=500, tim_steps=(200,), test_every=3,
        hyper=_SMALL, seed=1,
    )  # fmt: skip
    res = run_curriculum(cfg)
    assert res["switches"] == [[200, 0, 1]]
    assert res["steps"] == 500
    ep = np.array(res["episodes"])
    assert res["falls"] == int(ep[:, 4].sum()) > 0
    assert set(ep[ep[:, 0] <= 200, 1]) == {0} and set(ep[ep[:, 0] > 200, 1]) == {1}
    assert len(res["tests"]) >= 1
    assert all(len(t) == 9 for t in res["tests"])  # step, task, return, length, fell, 3 indicators, distance


def test_balancing_switch_moves_on_after_successful_tests():
    """BAL1 with a success threshold every testing episode meets (one 30 ms step) switches at the first test."""
    cfg = CurriculumConfig(
        system="leo", curriculum="2task", options="pv,rb", switch="bal1", success_seconds=0.03, total_steps=400,
        test_every=2, hyper=_SMALL, seed=2,
    )  # fmt: skip
    res = run_curriculum(cfg)
    assert len(res["switches"]) == 1
    first_test = res["tests"][0]
    assert first_test[1] == 0 and res["switches"][0][0] == first_test[0]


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


@pytest.mark.parametrize("system", ["hopper", "halfcheetah"])
def test_mujoco_two_task_run_with_reevaluated_buffer(system):
    cfg = CurriculumConfig(
        system=system, curriculum="2task", options="pv,rr", total_steps=300, tim_steps=(120,), test_every=3,
        hyper=_SMALL,
    )  # fmt: skip
    res = run_curriculum(cfg)
    assert res["switches"] == [[120, 0, 1]]
    assert res["dt"] == pytest.approx(0.0165)  # Roboschool's control period
    assert res["falls"] == sum(e[4] for e in res["episodes"])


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


def test_policy_transfer_without_buffer_waits_for_new_samples(monkeypatch):
    """PV alone: the new task's buffer starts empty and no update happens before learning_starts
    new samples; PV with RB keeps updating at once."""
    import ocrl.learning.curriculum.runner as runner

    seen = {}
    real = runner._callback

    def spy(run, task_index, ref, test_env, max_len):
        m = ref["model"]
        seen[(task_index, run.cfg.options)] = (m.learning_starts - m.num_timesteps, m.replay_buffer.size())
        return real(run, task_index, ref, test_env, max_len)

    monkeypatch.setattr(runner, "_callback", spy)
    for opts in ("pv", "pv,rb"):
        cfg = CurriculumConfig(system="leo", curriculum="2task", options=opts, total_steps=300, tim_steps=(150,),
                               test_every=3, hyper=_SMALL)  # fmt: skip
        run_curriculum(cfg)
    assert seen[(1, "pv")] == (50, 0)  # waits learning_starts (50) samples, empty buffer
    wait, size = seen[(1, "pv,rb")]
    assert wait < 0 and size == 150  # keeps updating, the 150 balancing samples kept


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


def test_thesis_ddpg_critic_rate_and_l2_reach_only_the_critic(leo_tasks):
    from ocrl.learning.curriculum.runner import _new_model

    cfg = CurriculumConfig(system="leo", curriculum="direct", hyper={**_SMALL, "learning_starts": 20})
    model = _new_model(cfg, leo_tasks["walk"], 1000, seed=0)
    model.learn(60)
    critic = model.critic.optimizer.param_groups
    assert all(g["lr"] == 1e-3 and g["weight_decay"] == pytest.approx(2e-3) for g in critic)
    assert all(g["lr"] == 1e-4 and g["weight_decay"] == 0 for g in model.actor.optimizer.param_groups)


def test_fused_and_single_tensor_adam_make_the_same_updates():
    """The default fused Adam is an implementation choice, not another algorithm: 40 updates of
    both on the same seed stay within float32 rounding of each other, far below how far the
    updates moved the networks; the run records which one it used."""
    import torch

    from ocrl.learning.curriculum.runner import _adam_of, _new_model

    cfg = CurriculumConfig(system="leo", curriculum="direct", hyper={**_SMALL, "learning_starts": 20})

    def flat(model):
        return torch.cat([p.detach().flatten().clone() for p in model.policy.parameters()])

    start, end = {}, {}
    for impl in ("single", "fused"):
        model = _new_model(cfg, make_task("leo", "walk", seed=3), 1000, seed=0, adam=impl)
        start[impl] = flat(model)
        model.learn(60)
        end[impl] = flat(model)
        assert _adam_of(model) == impl
        assert bool(model.critic.optimizer.defaults.get("fused")) == (impl == "fused")
    assert torch.equal(start["single"], start["fused"])
    moved = (end["single"] - start["single"]).abs().max().item()
    gap = (end["fused"] - end["single"]).abs().max().item()
    assert moved > 1e-3 and gap < 1e-5, (moved, gap)
    with pytest.raises(ValueError, match="unknown Adam implementation 'sgd'"):
        run_curriculum(CurriculumConfig(system="leo", curriculum="direct", total_steps=10), adam="sgd")
