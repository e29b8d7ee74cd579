"""The break-even regret study (``ocrl regret``): profiles, statistics, its store, its runner,
resuming, the Dask path and the command line."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import InlineBackend as _Inline

from ocrl.benchmarks.cli import main
from ocrl.benchmarks.studies.swingup import methods as M
from ocrl.benchmarks.studies.swingup import runner as R
from ocrl.benchmarks.studies.swingup.profiles import PROFILES, Profile, get_profile, parse_mu_range
from ocrl.benchmarks.studies.swingup.store import CellStore, ConfigMismatch
from ocrl.benchmarks.studies.swingup.study import prepare_study, run_study
from ocrl.benchmarks.studies.swingup.summary import (
    below_up_to,
    energy_consumed,
    energy_difference_pct,
    first_below,
    first_violation,
    r2_at_zero,
    regret_table,
)

# --- profiles and input checks ----------------------------------------------------------------


def test_mu_range_parsing():
    assert parse_mu_range("0:0.2:0.01") == tuple(round(0.01 * i, 6) for i in range(21))
    assert parse_mu_range("0:0.2:0.02")[-1] == 0.2
    assert parse_mu_range("0.1,0,0.05") == (0.0, 0.05, 0.1)
    assert parse_mu_range("0.04") == (0.04,)
    for bad, msg in (("0.2:0.1:0.01", "empty mu range"), ("0:0.2:0", "STEP must be > 0"),
                     ("a:b:c", "invalid mu range"), ("0:1", "invalid mu range"), ("-0.1,0", ">= 0")):
        with pytest.raises(ValueError, match=msg):
            parse_mu_range(bad)


def test_profiles_and_cell_plan():
    smoke, quick, paper = PROFILES["smoke"], PROFILES["quick"], PROFILES["paper"]
    assert smoke.methods == quick.methods == M.DEFAULT_METHODS == (
        "OC", "iNMPC", "NMPC", "iNMPC-adapt", "NMPC-adapt", "RL", "RL-adapt")
    assert M.METHODS == (*M.DEFAULT_METHODS, "NMPC-learned", "NMPC-learned-adapt") and paper.methods == M.METHODS
    assert paper.mu == tuple(round(0.01 * i, 6) for i in range(21)) and paper.seeds == 50
    assert quick.mu[0] == 0.0 and quick.mu[-1] == 0.2
    for p in (smoke, quick, paper):
        p.validate()
    cells = R.plan_cells(M.DEFAULT_METHODS, (0.0, 0.1), seeds=3)
    # deterministic methods get seed 0 only; RL methods every seed
    assert [c for c in cells if c.method == "iNMPC"] == [R.Cell("iNMPC", 0.0, 0), R.Cell("iNMPC", 0.1, 0)]
    assert sorted({c.seed for c in cells if c.method == "RL-adapt"}) == [0, 1, 2]
    assert len(cells) == 5 * 2 + 2 * 2 * 3


def test_profile_validation_messages():
    with pytest.raises(ValueError, match="valid methods: OC, iNMPC, NMPC, iNMPC-adapt, NMPC-adapt, RL, RL-adapt"):
        Profile(name="x", mu=(0.0,), methods=("OC", "MPC")).validate()
    with pytest.raises(ValueError, match="empty mu range"):
        Profile(name="x", mu=()).validate()
    with pytest.raises(ValueError, match="seeds must be an integer >= 1"):
        Profile(name="x", mu=(0.0,), seeds=0, rl_steps=10).validate()
    with pytest.raises(ValueError, match="no RL budget"):
        Profile(name="x", mu=(0.0,), methods=("RL",)).validate()
    with pytest.raises(ValueError, match=r"unknown RL training variant 'gpu'; choose one of \['sb3', "):
        Profile(name="x", mu=(0.0,), rl_steps=10, rl_variant="gpu").validate()


def test_training_variant_reaches_the_learner_and_the_cell_keys():
    """A variant changes the learner's configuration (so cached policies and cells of another
    variant are not reused); the default variant leaves the keys of earlier runs as they were."""
    from ocrl.benchmarks.studies.swingup.rl import swingup_config

    base = M.CellContext(out_dir="/tmp/x", rl_steps=1000)
    sbx = M.CellContext(out_dir="/tmp/x", rl_steps=1000, rl_variant="sbx-4-envs")
    learner = M.rl_config(sbx)["learner"]
    assert learner["backend"] == "sbx" and learner["n_envs"] == 4 and learner["algo_kwargs"]["gradient_steps"] == 2
    assert "backend" not in M.rl_config(base)["learner"] and "n_envs" not in M.rl_config(base)["learner"]
    assert M.method_config("RL-adapt", base) != M.method_config("RL-adapt", sbx)
    assert M.method_config("iNMPC", base) == M.method_config("iNMPC", sbx)  # the NMPC cells are shared
    # the swing-up's own hyper-parameters stay under the variant's
    cfg = swingup_config(variant="sbx-4-envs")
    assert cfg.hyperparams["mirror_buffer"] and cfg.hyperparams["target_entropy"] == -4.0
    # a variant's environment options join the study's (a compiled plant step: same starts, same task)
    compiled = swingup_config(mu=0.1, variant="sbx-compiled-plant")
    plain = swingup_config(mu=0.1, variant="sbx")
    assert compiled.env_kwargs == {**plain.env_kwargs, "compiled_plant": True}
    assert "compiled_plant" not in plain.env_kwargs


def test_schedule_of_a_longer_run_reaches_the_learner_cell_keys_and_command_line():
    """quick stops the 100 000-step learner at 70 000 steps: its learning-rate decay and curriculum
    are those of the longer run (in the cell keys); a budget given on the command line takes the
    schedules along unless they are given too; the default (no schedule) leaves earlier keys."""
    import argparse

    from ocrl.benchmarks.studies.swingup.regret_cli import profile_from_args
    from ocrl.benchmarks.studies.swingup.rl import CURRICULUM_STEPS, swingup_config

    quick = get_profile("quick")
    assert quick.rl_steps < quick.rl_schedule_steps
    ctx = M.CellContext(out_dir="/tmp/x", rl_steps=quick.rl_steps, rl_schedule_steps=quick.rl_schedule_steps)
    learner = M.rl_config(ctx)["learner"]
    assert learner["hyperparams"]["learning_rate"] == {"linear": [3e-4, 3e-5], "steps": quick.rl_schedule_steps}
    assert learner["start_curriculum"]["steps"] == min(CURRICULUM_STEPS, quick.rl_schedule_steps // 2)
    own = M.CellContext(out_dir="/tmp/x", rl_steps=quick.rl_steps)
    assert M.method_config("RL", ctx) != M.method_config("RL", own)
    # no schedule, or one equal to the budget: the plain config (keys of earlier runs unchanged)
    plain = swingup_config(steps=5000).to_dict()
    assert swingup_config(steps=5000, schedule_steps=5000).to_dict() == plain
    assert "steps" not in plain["hyperparams"]["learning_rate"]

    def args(*argv):
        ns = dict(profile="quick", methods=None, mu=None, seeds=None, rl_steps=None, rl_schedule_steps=None,
                  rl_variant=None, workers=None, dask_timeout=10.0)
        for k, v in zip(argv[::2], argv[1::2], strict=True):
            ns[k] = v
        return argparse.Namespace(**ns)

    assert profile_from_args(args()).rl_schedule_steps == quick.rl_schedule_steps
    assert profile_from_args(args("rl_steps", 5000)).rl_schedule_steps is None
    assert profile_from_args(args("rl_steps", 5000, "rl_schedule_steps", 8000)).rl_schedule_steps == 8000
    with pytest.raises(ValueError, match="--rl-schedule-steps must be >= 1"):
        profile_from_args(args("rl_schedule_steps", 0))
    with pytest.raises(ValueError, match="rl_schedule_steps must be an integer >= 1"):
        Profile(name="x", mu=(0.0,), rl_steps=10, rl_schedule_steps=2.5).validate()
    with pytest.raises(ValueError, match="schedule_steps must be an integer >= 1"):
        swingup_config(steps=10, schedule_steps=0)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--methods", "OC", "DDPG"], "unknown method(s) 'DDPG'; valid methods: OC, iNMPC, NMPC"),
        (["--mu", "0.2:0.1:0.01"], "empty mu range"),
        (["--seeds", "0"], "--seeds must be >= 1"),
        (["--rl-variant", "gpu"], "unknown RL training variant 'gpu'"),
        (["--methods", "OC", "--dask", "tcp://127.0.0.1:9", "--dask-timeout", "1"],
         "cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'"),
    ],
)


def test_bad_input_fails_before_any_work(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    t0 = time.perf_counter()
    assert main(["regret", "--profile", "smoke", "--out", str(out), "--no-progress", *argv]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()  # nothing was written
    assert time.perf_counter() - t0 < 10


def test_sbx_variant_without_sbx_says_what_to_do_before_any_work(tmp_path, capsys, monkeypatch):
    """The quick profile trains with SBX: without it installed the command stops at once, naming
    the extra and the torch alternative (not in the first RL cell after the NMPC ones)."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "sbx" else real(name, *a))
    out = tmp_path / "out"
    assert get_profile("quick").rl_variant.startswith("sbx")
    assert main(["regret", "--profile", "quick", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "pip install -e '.[sbx]'" in err and "--rl-variant sb3" in err
    assert not out.exists()
    # without RL methods, or with the torch variant, nothing is needed
    from ocrl.benchmarks.studies.swingup.regret_cli import check_rl_backend

    check_rl_backend(get_profile("quick").with_overrides(methods=("OC", "iNMPC")))
    check_rl_backend(get_profile("quick").with_overrides(rl_variant="sb3"))


# --- statistics --------------------------------------------------------------------------------


def test_regret_table_leaves_out_violating_cells():
    rows = [
        {"method": "RL", "mu": 0.1, "seed": 0, "regret": 1.0, "violated": False},
        {"method": "RL", "mu": 0.1, "seed": 1, "regret": 3.0, "violated": False},
        {"method": "RL", "mu": 0.1, "seed": 2, "regret": 500.0, "violated": True},
        {"method": "RL", "mu": 0.2, "seed": 0, "regret": 9.0, "violated": True},
        {"method": "iNMPC", "mu": 0.2, "seed": 0, "regret": 4.0, "violated": False},
    ]
    t = regret_table(rows, ["RL", "iNMPC"], [0.1, 0.2])
    assert t["RL"]["mean"] == [2.0, None] and t["RL"]["n"] == [2, 0]
    assert t["RL"]["n_violated"] == [1, 1] and t["RL"]["n_cells"] == [3, 1]
    assert t["iNMPC"]["mean"] == [None, 4.0] and t["iNMPC"]["ci_low"] == [None, None]
    assert first_violation(rows, "RL") == 0.1
    assert first_violation(rows, "iNMPC") is None


def test_crossings_on_synthetic_curves():
    mus = [0.0, 0.02, 0.04, 0.06, 0.08]
    inmpc = [0.0, 0.5, 2.0, 4.5, 8.0]  # 1250 mu^2
    rl_adapt = [3.0, 3.0, 3.0, 3.0, 3.0]
    be = first_below(mus, rl_adapt, inmpc)
    assert be["mu"] == 0.06 and not be["below_at_start"]
    # a - b = 1.0 at 0.04 and -1.5 at 0.06: zero at 0.04 + 0.02 * 1.0 / 2.5
    assert be["mu_interp"] == pytest.approx(0.048)
    assert first_below(mus, [9.0] * 5, inmpc) is None
    assert first_below(mus, [-1.0] * 5, inmpc)["below_at_start"] is True
    # missing points (violated, not drawn) are skipped
    assert first_below(mus, [3.0, None, None, 3.0, 3.0], inmpc)["mu"] == 0.06
    # "better up to": RL-adapt below NMPC-adapt at small mu, above from 0.06
    nmpc_adapt = [4.0, 4.0, 4.0, 2.0, 2.0]
    assert below_up_to(mus, rl_adapt, nmpc_adapt) == {"mu": 0.04, "throughout": False}
    assert below_up_to(mus, rl_adapt, [5.0] * 5) == {"mu": 0.08, "throughout": True}
    assert below_up_to(mus, rl_adapt, [1.0] * 5) is None


def test_energy_measure_by_hand():
    x = np.zeros((4, 4))
    x[:, 2] = [1.0, -2.0, 0.5, 9.0]  # cart velocity; the last sample has no force
    u = np.array([[10.0], [3.0], [-4.0]])
    assert energy_consumed(x, u, 0.05) == pytest.approx((10 * 1 + 3 * 2 + 4 * 0.5) * 0.05)
    assert energy_difference_pct(1.061, 1.0) == pytest.approx(6.1)


def test_r2_at_zero_mean_trajectory_and_mean_r2():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 21)
    oc_x = np.column_stack([np.sin(3 * t), np.cos(2 * t), t**2, np.sin(t)])
    oc_u = np.sin(5 * t[:-1])[:, None]
    noise = [rng.normal(0, 0.05, oc_x.shape) for _ in range(3)]
    trajs = {("OC", 0): (oc_x, oc_u), ("iNMPC", 0): (oc_x, oc_u)}
    for s in range(3):
        trajs[("RL", s)] = (oc_x + noise[s], oc_u + noise[s][:-1, :1])
    rows = [{"method": m, "mu": 0.0, "seed": s, "violated": False} for m, s in trajs]
    rows.append({"method": "RL", "mu": 0.0, "seed": 3, "violated": True})  # not used

    def load(m, mu, s):
        x, u = trajs[(m, s)]
        return {"x": x, "u": u, "dt": 0.05}

    from ocrl.ocp.closed_loop import r_squared

    r2 = r2_at_zero(rows, ["OC", "iNMPC", "RL"], load)
    assert r2["iNMPC"]["r2"] == dict.fromkeys(M.R2_KEYS, 1.0)
    mean_x = np.mean([oc_x + n for n in noise], axis=0)
    assert r2["RL"]["mean_trajectory"]["s"] == pytest.approx(r_squared(mean_x[:, 0], oc_x[:, 0]))
    per = [r_squared(oc_x[:, 1] + n[:, 1], oc_x[:, 1]) for n in noise]
    assert r2["RL"]["mean_r2"]["phi"] == pytest.approx(np.mean(per))
    assert r2["RL"]["n"] == 3
    # the mean trajectory averages noise out: closer to OC than the single runs
    assert r2["RL"]["mean_trajectory"]["s"] > r2["RL"]["mean_r2"]["s"]


# --- store ----------------------------------------------------------------------------------


def _row(method="OC", mu=0.0, seed=0, h="h1", **kw):
    return {"method": method, "mu": mu, "seed": seed, "status": "ok", "cost": 1.5, "oc_cost": 1.0,
            "regret": 0.5, "violated": False, "violation_samples": 0, "failures": 0, "wall_s": 1.0,
            "config_hash": h, **kw}


def test_store_drops_a_row_cut_by_a_kill(tmp_path):
    store = CellStore(tmp_path).open()
    store.append(_row(mu=0.0), {"x": np.zeros((3, 4)), "u": np.zeros((2, 1))})
    store.append(_row(mu=0.1, regret=0.1 + 0.2))
    with open(store.csv_path, "a") as fh:
        fh.write("OC,0.2,0,ok,1.2")  # partial row, no newline
    again = CellStore(tmp_path)
    rows = again.rows()
    assert [r["mu"] for r in rows] == [0.0, 0.1]
    assert rows[1]["regret"] == 0.1 + 0.2  # floats round-trip exactly
    assert store.csv_path.read_text().endswith("\n")
    assert again.load_trajectory("OC", 0.0, 0)["x"].shape == (3, 4)
    assert set(again.finished({"OC": "h1"})) == {("OC", 0.0, 0), ("OC", 0.1, 0)}
    assert again.finished({"OC": "other"}) == {}


def test_store_refuses_another_configuration(tmp_path):
    ctx_a = M.CellContext(out_dir=str(tmp_path), rl_steps=2000)
    ctx_b = M.CellContext(out_dir=str(tmp_path), rl_steps=5000)
    ca, ha = R.method_hashes(["OC", "RL"], ctx_a)
    cb, hb = R.method_hashes(["OC", "RL"], ctx_b)
    assert ha["OC"] == hb["OC"] and ha["RL"] != hb["RL"]  # the RL budget only affects the RL cells
    store = CellStore(tmp_path).open()
    store.record_configs(ca, ha, {})
    store.append(_row("RL", h=ha["RL"]))
    store.check_config(ca, ha)  # same configuration: fine
    store.check_config({"OC": cb["OC"]}, {"OC": hb["OC"]})  # RL not selected: fine
    with pytest.raises(ConfigMismatch, match="rl_steps: stored 2000, requested 5000"):
        store.check_config(cb, hb)


# --- runner logic on fake methods (in-process) -----------------------------------------------


class InlineBackend(_Inline):
    """The shared in-process backend on the runner's task function (looked up at each call, so
    that fakes can be monkeypatched)."""

    def __init__(self) -> None:
        super().__init__(lambda task: R.execute(task))


FAIL = set()


def _fake(method):
    def run(mu, seed, ctx):
        if (method, mu, seed) in FAIL:
            raise RuntimeError(f"boom at {method} {mu}")
        regret = {"iNMPC": 100 * mu**2, "RL": 1.0 + 10 * mu**2, "RL-adapt": 0.5 + 0.1 * seed}.get(method, 0.01)
        x = np.column_stack([np.linspace(0, 1, 5) * (1 + mu), np.linspace(np.pi, 0, 5), np.ones(5), np.zeros(5)])
        return {"cost": 10 + regret, "oc_cost": 10.0, "regret": 0.0 if method == "OC" else regret,
                "violated": method == "RL" and mu >= 0.2, "violation_samples": 0, "failures": 0,
                "x": x.tolist(), "u": np.linspace(-1, 1, 4)[:, None].tolist(), "r2": dict.fromkeys(M.R2_KEYS, 0.9)}

    return run


@pytest.fixture
def fakes(monkeypatch):
    for m in M.METHODS:
        monkeypatch.setitem(M.REGISTRY, m, _fake(m))
    trained = []
    monkeypatch.setattr(R, "train_policy", lambda seed, ctx: trained.append(seed) or f"policy{seed}")
    FAIL.clear()
    yield trained
    FAIL.clear()


def _csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]


def _same_rows(a: list[dict], b: list[dict]) -> None:
    """Row for row equal; numbers to 1e-9 relative (BLAS/torch may differ in the last bits)."""
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        for k in ra:
            try:
                fa, fb = float(ra[k]), float(rb[k])
            except ValueError:
                assert ra[k] == rb[k], (k, ra, rb)
                continue
            assert fa == pytest.approx(fb, rel=1e-9, abs=1e-12) or (math.isnan(fa) and math.isnan(fb)), (k, ra, rb)


FAKE = Profile(name="fake", mu=(0.0, 0.1, 0.2), seeds=2, rl_steps=100)


def test_runner_fake_resume_failures_and_outputs(tmp_path, fakes):
    ref = prepare_study(FAKE, tmp_path / "ref")
    rep, summary = run_study(ref, InlineBackend(), progress=False)
    assert rep.done == rep.planned == 3 * 5 + 3 * 2 * 2 and summary["complete"]
    assert sorted(fakes) == [0, 1]  # one training task per seed
    assert summary["break_even"]["mu"] == 0.1  # RL-adapt (0.55) below iNMPC (1.0) from 0.1
    assert summary["first_violation_mu"]["RL"] == 0.2
    assert summary["energy"]["mu"] == 0.1 and summary["energy"]["pct"] == pytest.approx(0.0)  # same fake OC force

    # interrupted after 4 cells, one cell failing; then resumed twice
    FAIL.add(("NMPC", 0.1, 0))
    part = prepare_study(FAKE, tmp_path / "part")
    rep1, s1 = run_study(part, InlineBackend(), max_cells=4, progress=False)
    assert rep1.stopped_early and rep1.done + rep1.failed == 4 and not s1["complete"]
    ok1 = sum(r["status"] == "ok" for r in _csv(tmp_path / "part" / "cells.csv"))
    assert ok1 in (3, 4)  # which 4 cells come back first is up to the executor
    rep2, s2 = run_study(prepare_study(FAKE, tmp_path / "part"), InlineBackend(), progress=False)
    assert rep2.skipped == ok1 and rep2.failed == 1 and not s2["complete"]
    failed = [r for r in _csv(tmp_path / "part" / "cells.csv") if r["status"] == "failed"]
    assert len(failed) == 1 and "boom at NMPC 0.1" in failed[0]["error"]
    assert "RuntimeError" in (tmp_path / "part" / "errors.log").read_text()
    FAIL.clear()
    rep3, s3 = run_study(prepare_study(FAKE, tmp_path / "part"), InlineBackend(), progress=False)
    assert rep3.done == 1 and rep3.skipped == rep3.planned - 1 and s3["complete"]  # the failed cell is retried
    assert _csv(tmp_path / "part" / "cells.csv") == _csv(tmp_path / "ref" / "cells.csv")
    assert s3["wall_s"]["invocations"] == 3 and s3["wall_s"]["all_runs"] >= s3["wall_s"]["run"]
    for name in ("summary.json", "regret.png", "trajectories.png", "report.md"):
        assert (tmp_path / "part" / name).stat().st_size > 0


def test_failed_training_fails_its_cells(tmp_path, fakes, monkeypatch):
    def bad_train(seed, ctx):
        raise RuntimeError("no GPU today")

    monkeypatch.setattr(R, "train_policy", bad_train)
    prof = Profile(name="fake", mu=(0.0,), methods=("OC", "RL", "RL-adapt"), seeds=2, rl_steps=100)
    rep, summary = run_study(prepare_study(prof, tmp_path), InlineBackend(), progress=False)
    assert rep.done == 1 and rep.failed == 4 and summary["cells"]["failed"] == 4
    rows = _csv(tmp_path / "cells.csv")
    assert all("training of seed" in r["error"] and "no GPU today" in r["error"]
               for r in rows if r["method"] != "OC")


# --- the real methods (slow) -------------------------------------------------------------------

# every kind of method on a tiny budget: OC, frozen RTI NMPC, RTI + MHE, RL (frozen, adapted)
SUBSET = ["--profile", "smoke", "--methods", "OC", "NMPC", "NMPC-adapt", "RL", "RL-adapt", "--mu", "0,0.1",
          "--seeds", "1", "--rl-steps", "1100", "--no-progress"]


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("regret_ref")
    code = main(["regret", *SUBSET, "--out", str(out), "--workers", "2"])
    return code, out


@pytest.mark.slow
def test_cli_end_to_end_writes_the_contract(reference_run):
    code, out = reference_run
    assert code == 0
    rows = _csv(out / "cells.csv")
    assert len(rows) == 4 * 2 + 2 and all(r["status"] == "ok" for r in rows)
    assert {"method", "mu", "seed", "cost", "regret", "violated", "wall_s"} <= set(csv.DictReader(
        open(out / "cells.csv")).fieldnames)
    s = json.loads((out / "summary.json").read_text())
    assert s["methods"] == ["OC", "NMPC", "NMPC-adapt", "RL", "RL-adapt"] and s["mu"] == [0.0, 0.1]
    assert s["complete"] and s["wall_s"]["run"] > 0 and s["provenance"]["versions"]["casadi"]
    assert s["config"]["rl_steps"] == 1100
    oc = {r["mu"]: r for r in rows if r["method"] == "OC"}
    assert float(oc["0.0"]["regret"]) == 0.0
    # the frozen NMPC loses at mu = 0.1, the adaptive one hardly
    reg = s["regret"]
    assert reg["NMPC"]["mean"][1] > 10 * max(reg["NMPC-adapt"]["mean"][1], 1e-4)
    assert s["r2"]["NMPC"]["r2"]["phi"] > 0.999
    rl0 = [r for r in rows if r["method"] == "RL" and r["mu"] == "0.0"][0]
    if rl0["violated"] == "false":  # a tiny budget may not keep the cart inside: then not drawn
        assert set(s["r2"]["RL"]) == {"mean_trajectory", "mean_r2", "n"}
    else:
        assert "RL" not in s["r2"] and s["first_violation_mu"]["RL"] == 0.0
    assert set(s["first_violation_mu"]) == {"NMPC", "RL"}
    assert "energy" in s and "break_even" in s and "crossings" in s["break_even"]
    for png in ("regret.png", "trajectories.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (out / "report.md").read_text()
    assert "Table 3.2" in report and "Table 3.3" in report and "0.04" in report
    assert "W = diag(2, 1, 0.2, 0.5), V = 0.0005" in report  # the weights the cells were scored with
    assert "OC did not reach the goal" not in report  # OC swings up at every mu of the smoke grid
    assert len(list((out / "trajectories").glob("*.npz"))) == len(rows)


@pytest.mark.slow
def test_resume_after_kill_matches_uninterrupted_run(reference_run, tmp_path):
    _, ref = reference_run
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "ocrl.benchmarks.cli", "regret", *SUBSET, "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if (out / "cells.csv").exists() and len(_csv(out / "cells.csv")) >= 2:
                break
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the run and its worker processes
        proc.wait()
    done_before = len(_csv(out / "cells.csv"))
    assert 2 <= done_before < 10, "the run was not interrupted in the middle"
    assert main(["regret", *SUBSET, "--out", str(out), "--workers", "2"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["cells"]["skipped_this_run"] == done_before
    _same_rows(_csv(out / "cells.csv"), _csv(ref / "cells.csv"))


@pytest.mark.slow
def test_dask_cluster_gives_the_local_results(reference_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, ref = reference_run
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        assert main(["regret", *SUBSET, "--out", str(out), "--dask", cl.scheduler_address]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["config"]["backend"].startswith("Dask cluster at tcp://")
    _same_rows(_csv(out / "cells.csv"), _csv(ref / "cells.csv"))


def test_swing_up_rate_counts_runs_ending_upright():
    """Upright is the angle wrapped near 0 (a full turn counts too); hanging and violating-free
    runs that end down do not count; a method without cells gives None."""
    from ocrl.benchmarks.studies.swingup.summary import swing_up_rate

    trajs = {
        ("RL", 0.0, 0): [[0, np.pi, 0, 0], [0.1, 0.05, 0, 0]],  # swung up
        ("RL", 0.0, 1): [[0, np.pi, 0, 0], [0.0, 2 * np.pi - 0.1, 0, 0]],  # swung up the other way round
        ("RL", 0.0, 2): [[0, np.pi, 0, 0], [0.0, np.pi - 0.3, 0, 0]],  # still down
        ("RL", 0.0, 3): [[0, np.pi, 0, 0], [0.0, 0.5, 0, 0]],  # not upright enough
    }
    rows = [{"method": m, "mu": mu, "seed": s} for (m, mu, s) in trajs]

    def load(method, mu, seed):
        return {"x": np.array(trajs[(method, mu, seed)]), "u": np.zeros((1, 1)), "dt": 0.05}

    assert swing_up_rate(rows, "RL", 0.0, load) == 0.5
    assert swing_up_rate(rows, "NMPC", 0.0, load) is None


def test_the_report_warns_where_oc_or_a_controller_did_not_swing_up():
    """Solver status is not task outcome: where OC's own trajectory does not end upright its regrets
    are flagged as meaningless, and a controller that did not swing up is named."""
    from ocrl.benchmarks.studies.swingup.report import _regret_table, _task_warnings

    summary = {"methods": ["OC", "NMPC", "RL"], "mu": [0.0, 0.1],
               "swing_up_rate": {"OC": [1.0, 0.0], "NMPC": [0.5, 1.0], "RL": [0.0, 0.0]},
               "regret": {m: {"mean": [1.0, 2.0], "ci_low": [None, None], "ci_high": [None, None],
                              "n_cells": [1, 1], "n_violated": [0, 0]} for m in ("NMPC", "RL")}}
    text = "\n".join(_task_warnings(summary))
    assert "OC did not reach the goal (the pendulum upright) at μ = 0.1: regrets against it are not meaningful" in text
    assert "“NMPC” did not swing up at μ = 0" in text and "RL" not in text  # RL's budget is discussed elsewhere
    table = "\n".join(_regret_table(summary))
    assert "| 0 | 1 (50% not upright) | 1 (not upright) |" in table
    assert _task_warnings({**summary, "swing_up_rate": {"OC": [1.0, 1.0], "NMPC": [1.0, 1.0]}}) == []


def test_cells_without_rl_run_before_the_trainings_and_each_group_rewrites_the_outputs(tmp_path, fakes, monkeypatch):
    order = []
    submit = InlineBackend.submit

    def recording(self, task):
        order.append(task[0] if task[0] == "train" else task[1].method)
        return submit(self, task)

    monkeypatch.setattr(InlineBackend, "submit", recording)
    lines = []
    study = prepare_study(FAKE, tmp_path)
    rep, summary = run_study(study, InlineBackend(), progress=False, log=lines.append)
    first_train = order.index("train")
    assert set(order[:first_train]) == {"OC", "iNMPC", "NMPC", "iNMPC-adapt", "NMPC-adapt"}
    assert "RL" not in order[:first_train] and order[first_train:first_train + 1] == ["train"]
    groups = [ln for ln in lines if "results so far" in ln]
    assert len(groups) == 5 + 2  # one per method without RL, one per RL seed
    assert groups[0].startswith("regret: ") and "regret.png" in groups[0]
    assert any("cell NMPC mu=0.1 seed=0 done, regret 0.01" in ln for ln in lines)  # plain lines without a bar
    assert summary["complete"] and not summary["in_progress"]
    assert json.loads((tmp_path / "summary.json").read_text())["in_progress"] is False
    runs = json.loads((tmp_path / "cells.meta.json").read_text())["runs"]
    assert len(runs) == 1  # the partial writes record no run


def test_training_progress_is_relayed_from_the_worker(tmp_path, fakes, monkeypatch):
    """A training in another thread writes its progress file; the waiting runner logs it."""
    import threading
    import time as _time
    from concurrent.futures import ThreadPoolExecutor

    from ocrl.learning.callbacks import read_progress

    release = threading.Event()

    def slow_train(seed, ctx):
        path = M.progress_path(ctx, seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"steps": 50, "total": 100, "steps_per_s": 25.0, "eta_s": 2.0,
                                    "best": -11.5, "done": False, "time": 0.0}))
        release.wait(10)
        return f"policy{seed}"

    monkeypatch.setattr(R, "train_policy", slow_train)

    class ThreadBackend(InlineBackend):
        # one thread: the OC cell (submitted first) is done before the training reports; until the
        # runner has collected it, the best score is shown as a cost, then as a regret
        pool = ThreadPoolExecutor(1)

        def submit(self, task):
            return self.pool.submit(R.execute, task)

    lines = []

    def log(msg):
        lines.append(msg)
        if "training seed 0: 50/100 steps" in msg and "best regret" in msg:
            release.set()

    prof = Profile(name="fake", mu=(0.0,), seeds=1, rl_steps=100, methods=("OC", "RL"))
    study = prepare_study(prof, tmp_path)
    t0 = _time.perf_counter()
    R.run_cells(study.cells, study.store.open(), study.ctx, ThreadBackend(), progress=False, log=log,
                poll_s=0.05, log_every_s=0.0)
    assert _time.perf_counter() - t0 < 10
    relayed = [ln for ln in lines if "training seed 0" in ln]
    # before the OC cell at mu = 0 (fake cost 10.01) is collected, the best cost 11.5 itself ...
    early = "regret: training seed 0: 50/100 steps, 25/s, ETA 2 s, best cost 11.50"
    # ... and once it is, as the regret against it
    assert relayed[-1] == "regret: training seed 0: 50/100 steps, 25/s, ETA 2 s, best regret 1.49"
    assert all(ln in (early, relayed[-1]) for ln in relayed)
    assert read_progress(tmp_path / "nothing.json") is None
