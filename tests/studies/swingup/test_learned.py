"""NMPC-learned and NMPC-learned-adapt in the regret study: their configuration in the cell keys,
their learning curves stored beside the cells and summarised, and a real run on a tiny budget."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from support import InlineBackend as _Inline

from ocrl.benchmarks.studies.swingup import methods as M
from ocrl.benchmarks.studies.swingup import runner as R
from ocrl.benchmarks.studies.swingup.profiles import PROFILES, Profile
from ocrl.benchmarks.studies.swingup.study import prepare_study, run_study


class InlineBackend(_Inline):
    """The shared in-process backend on the runner's task function (looked up at each call, so
    that fakes can be monkeypatched)."""

    def __init__(self) -> None:
        super().__init__(lambda task: R.execute(task))


def test_learned_methods_are_stochastic_opt_in_and_keyed_by_their_configuration():
    assert set(M.LEARNED_METHODS) <= set(M.STOCHASTIC) and set(M.LEARNED_METHODS) <= set(M.METHODS)
    for name in ("smoke", "quick"):  # the main job and CI stay as they were
        assert not set(M.LEARNED_METHODS) & set(PROFILES[name].methods)
    assert set(M.LEARNED_METHODS) <= set(PROFILES["paper"].methods)
    cells = R.plan_cells(["NMPC", "NMPC-learned"], (0.0, 0.1), seeds=3)
    assert sorted({c.seed for c in cells if c.method == "NMPC-learned"}) == [0, 1, 2]
    assert [c.seed for c in cells if c.method == "NMPC"] == [0, 0]
    small, large = M.CellContext(out_dir="/x", learned_samples=200), M.CellContext(out_dir="/x", learned_samples=500)
    cfg = M.method_config("NMPC-learned", small)
    assert cfg["learned"]["samples"] == 200 and cfg["learned"]["inputs"] == ["phi", "phid"]
    assert M.config_hash(cfg) != M.config_hash(M.method_config("NMPC-learned", large))
    assert M.method_config("NMPC-adapt", small) == M.method_config("NMPC-adapt", large)  # other cells shared
    adapt = M.method_config("NMPC-learned-adapt", small)["learned"]
    assert adapt["estimator"] == "mhe" and "estimator" not in cfg["learned"]
    with pytest.raises(ValueError, match="learned_samples must be an integer >= 1"):
        Profile(name="x", mu=(0.0,), methods=("NMPC-learned",), learned_samples=0).validate()


def _fake_learned(method):
    def run(mu, seed, ctx):
        regret = {"NMPC": 1.0 + 10 * mu, "NMPC-adapt": 0.02}.get(method, 0.01 + mu + 0.001 * seed)
        x = np.column_stack([np.linspace(0, 1, 5), np.linspace(np.pi, 0, 5), np.ones(5), np.zeros(5)])
        out = {"cost": 10 + regret, "oc_cost": 10.0, "regret": 0.0 if method == "OC" else regret, "violated": False,
               "violation_samples": 0, "failures": 0, "x": x.tolist(), "u": np.linspace(-1, 1, 4)[:, None].tolist(),
               "r2": dict.fromkeys(M.R2_KEYS, 0.9)}
        if method in M.LEARNED_METHODS:
            out["learning"] = {"rounds": [{"samples": 100 * (k + 1), "regret": regret * (3 - k), "accepted": k > 0}
                                          for k in range(3)], "samples": 300, "fallbacks": 1, "seconds": 0.1}
        return out

    return run


def test_learning_curves_are_stored_resumed_and_summarised(tmp_path, monkeypatch):
    for m in M.METHODS:
        monkeypatch.setitem(M.REGISTRY, m, _fake_learned(m))
    prof = Profile(name="fake", mu=(0.0, 0.1), methods=("OC", "NMPC", "NMPC-adapt", "NMPC-learned"), seeds=2,
                   learned_samples=300)
    rep, summary = run_study(prepare_study(prof, tmp_path), InlineBackend(), progress=False, partial_outputs=False)
    assert rep.done == rep.planned == 2 * 3 + 2 * 2 and summary["complete"]
    doc = json.loads((tmp_path / "learning" / "NMPC-learned_mu0.1_seed1.json").read_text())
    assert doc["config_hash"] == summary["config_hashes"]["NMPC-learned"] and doc["fallbacks"] == 1
    cell = summary["learning"]["NMPC-learned"]["0.1"]
    assert cell["seeds"] == [0, 1] and cell["regret"] == pytest.approx([0.11, 0.111])
    assert cell["ratio_to_nmpc_adapt"] == pytest.approx(0.1105 / 0.02)
    assert cell["cut_vs_nmpc"] == pytest.approx(1 - 0.1105 / 2.0)
    assert cell["curve_samples"] == [100, 200, 300] and cell["curve_max"][0] == pytest.approx(3 * 0.111)
    assert (tmp_path / "learning.png").stat().st_size > 0
    assert "NMPC-learned" in (tmp_path / "report.md").read_text()
    # resumed: nothing to do, the same curves
    rep2, s2 = run_study(prepare_study(prof, tmp_path), InlineBackend(), progress=False, partial_outputs=False)
    assert rep2.done == 0 and rep2.skipped == rep2.planned and s2["learning"] == summary["learning"]


def test_learned_methods_run_on_a_tiny_budget(tmp_path, monkeypatch):
    """The real cells: one round of 20 plant samples (a 1 s episode), finite regret, the curve."""
    pytest.importorskip("torch")
    monkeypatch.setenv("OCRL_CODEGEN", "0")  # no C compilation in the test (CasADi's virtual machine)
    ctx = M.CellContext(out_dir=str(tmp_path), duration=1.0, learned_samples=20)
    for method in M.LEARNED_METHODS:
        out = M.run_method(method, 0.1, 0, ctx)
        assert math.isfinite(out["regret"]) and math.isfinite(out["cost"])
        assert len(out["u"]) == 20 and len(out["x"]) == 21
        rounds = out["learning"]["rounds"]
        assert [r["samples"] for r in rounds] == [20] and math.isfinite(rounds[0]["regret"])
        assert out["learning"]["fallbacks"] == int(not rounds[0]["accepted"])
    assert math.isfinite(out["mu_hat_final"])  # NMPC-learned-adapt's MHE
