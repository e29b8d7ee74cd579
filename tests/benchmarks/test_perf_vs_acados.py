"""The side-by-side benchmark with acados: it skips cleanly without acados, and with acados (when
``ACADOS_SOURCE_DIR`` points at an install) both controllers run the same swing-up to the same cost."""

from __future__ import annotations

import json
import os

import pytest

from ocrl.benchmarks import perf_vs_acados


def test_without_acados_it_says_why_and_exits_0(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("ACADOS_SOURCE_DIR", raising=False)
    assert perf_vs_acados.main(["--out", str(tmp_path / "r.json")]) == 0
    res = json.loads((tmp_path / "r.json").read_text())
    assert "no acados given" in res["skipped"] and "--acados-dir" in capsys.readouterr().err
    assert perf_vs_acados.main(["--acados-dir", str(tmp_path), "--out", str(tmp_path / "r.json")]) == 0
    assert "not an acados install" in json.loads((tmp_path / "r.json").read_text())["skipped"]


def test_background_load_starts_and_stops_its_processes():
    with perf_vs_acados.background_load(2) as n:
        assert n == 2
    with perf_vs_acados.background_load(0) as n:
        assert n == 0


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("ACADOS_SOURCE_DIR"), reason="acados is not installed (ACADOS_SOURCE_DIR)")
def test_the_same_swingup_in_both_gives_the_same_closed_loop(tmp_path):
    out = tmp_path / "r.json"
    assert perf_vs_acados.main(["--problems", "swingup", "--repeats", "1", "--build-dir", str(tmp_path / "b"),
                                "--out", str(out)]) == 0
    res = json.loads(out.read_text())["problems"]["swingup"]
    assert res["costs_agree"] and res["controllers"]["ocrl"]["failures"] == 0
    assert abs(res["controllers"]["ocrl"]["cost"] - 19.489133) < 1e-5  # the thesis swing-up's RTI closed loop
