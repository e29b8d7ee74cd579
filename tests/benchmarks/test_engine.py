"""The study engine: statistics, resumable JSON cells, the CSV cell store, the process pool."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy import stats

from ocrl.benchmarks.engine import CellSchema, CellStore, ConfigMismatch, config_hash, run_json_cells
from ocrl.benchmarks.engine.cells import square_cell
from ocrl.benchmarks.engine.stats import mean_ci, mean_ci95

# --- statistics --------------------------------------------------------------------------------


def test_mean_ci_matches_scipy():
    x = [1.0, 2.0, 4.0, 7.0, 11.0]
    lo, hi = stats.t.interval(0.95, len(x) - 1, loc=np.mean(x), scale=stats.sem(x))
    st = mean_ci(x)
    assert st["n"] == 5 and st["mean"] == pytest.approx(5.0)
    assert st["ci_low"] == pytest.approx(lo) and st["ci_high"] == pytest.approx(hi)
    # by hand: t_{0.975, 4} = 2.776445, s^2 = 66 / 4
    assert st["ci_high"] - 5.0 == pytest.approx(2.776445 * math.sqrt(66 / 4) / math.sqrt(5), rel=1e-6)
    assert mean_ci([3.0]) == {"mean": 3.0, "ci_low": None, "ci_high": None, "n": 1}
    assert mean_ci([])["mean"] is None
    assert mean_ci([1.0, float("nan"), 3.0])["mean"] == 2.0


def test_mean_ci95_skips_missing_values():
    c = mean_ci95([1.0, None, 2.0, 4.0])
    ref = mean_ci([1.0, 2.0, 4.0])
    assert c["n"] == 3 and c["of"] == 4 and c["mean"] == pytest.approx(ref["mean"])
    assert c["ci95"] == pytest.approx(ref["ci_high"] - ref["mean"])
    assert mean_ci95([None]) == {"mean": None, "ci95": None, "n": 0, "of": 1}
    assert mean_ci95([3.0])["ci95"] is None

# --- resumable JSON cells -------------------------------------------------------------------------


def failing_cell(x: float) -> dict:
    """A cell function that reports a failure (as cell functions must: never raise)."""
    return {"status": "failed", "error": f"no result for {x}"}


def test_json_cells_are_saved_resumed_and_refuse_another_configuration(tmp_path):
    logs: list[str] = []
    done, failed = run_json_cells({"a": 2.0, "b": 3.0}, square_cell, tmp_path, {"k": 1}, log=logs.append)
    assert {k: v["value"] for k, v in done.items()} == {"a": 4.0, "b": 9.0} and failed == []
    saved = json.loads((tmp_path / "a.json").read_text())
    assert saved["value"] == 4.0 and saved["config"] == {"k": 1}
    # a second run with one more cell computes only that one (the others are read back)
    (tmp_path / "b.json").write_text(json.dumps({**saved, "value": -1.0}))  # marks what is read, not recomputed
    done, _ = run_json_cells({"a": 2.0, "b": 3.0, "c": 4.0}, square_cell, tmp_path, {"k": 1}, log=logs.append)
    assert done["b"]["value"] == -1.0 and done["c"]["value"] == 16.0
    assert "2 cells done, 1 to run" in logs
    with pytest.raises(ValueError, match="another configuration"):
        run_json_cells({"a": 2.0}, square_cell, tmp_path, {"k": 2}, log=logs.append)


def test_a_failed_json_cell_is_reported_and_not_saved(tmp_path):
    done, failed = run_json_cells({"x": 1.0}, failing_cell, tmp_path, {}, log=lambda m: None)
    assert done == {} and failed[0]["cell"] == "x" and "no result" in failed[0]["error"]
    assert not (tmp_path / "x.json").exists()


# --- the CSV cell store ---------------------------------------------------------------------------

SCHEMA = CellSchema(columns=("method", "mu", "seed", "status", "value", "config_hash", "error"),
                    floats=("mu", "value"), ints=("seed",))


def test_store_keys_round_mu_and_compact_keeps_the_finished_row(tmp_path):
    store = CellStore(tmp_path, SCHEMA).open()
    store.append({"method": "B", "mu": 0.1 + 0.2, "seed": 0, "status": "failed", "config_hash": "h", "error": "x\ny"})
    store.append({"method": "B", "mu": 0.3, "seed": 0, "status": "ok", "value": 1.5, "config_hash": "h"})
    store.append({"method": "A", "mu": 0.3, "seed": 1, "status": "ok", "value": float("nan"), "config_hash": "h"})
    assert set(store.finished({"A": "h", "B": "h"})) == {("B", 0.3, 0), ("A", 0.3, 1)}
    assert store.rows()[0]["error"] == "x | y"  # one line per row
    store.compact(order=("A", "B"))
    rows = store.rows()
    assert [(r["method"], r["status"]) for r in rows] == [("A", "ok"), ("B", "ok")]
    assert math.isnan(rows[0]["value"])


def test_store_drops_a_cut_row_and_refuses_mixed_configurations(tmp_path):
    store = CellStore(tmp_path, SCHEMA).open()
    h1 = config_hash({"n": 1})
    store.append({"method": "A", "mu": 0.0, "seed": 0, "status": "ok", "value": 1.0, "config_hash": h1})
    store.record_configs({"A": {"n": 1}}, {"A": h1}, provenance={})
    with open(store.csv_path, "a") as fh:
        fh.write("A,0.1,0,ok,2.0")  # a kill in the middle of a write: no newline
    again = CellStore(tmp_path, SCHEMA)
    assert len(again.rows()) == 1
    with pytest.raises(ConfigMismatch, match="n: stored 1, requested 2"):
        again.check_config({"A": {"n": 2}}, {"A": config_hash({"n": 2})})
    again.check_config({"A": {"n": 1}}, {"A": h1})  # the same one is fine


def test_store_trajectories_round_trip(tmp_path):
    store = CellStore(tmp_path, SCHEMA).open()
    x, u = np.arange(6.0).reshape(3, 2), np.ones(2)
    row = {"method": "A", "mu": 0.0, "seed": 0, "status": "ok", "value": 0.0, "config_hash": "h"}
    store.append(row, {"x": x, "u": u, "dt": 0.1})
    back = store.load_trajectory(row)
    assert np.array_equal(back["x"], x) and back["u"].shape == (2, 1) and back["dt"] == 0.1
    assert store.load_trajectory({**row, "seed": 5}) is None


def test_schema_needs_the_bookkeeping_columns():
    with pytest.raises(ValueError, match="config_hash"):
        CellSchema(columns=("method", "mu", "seed", "status", "error"))


# --- the process pool -----------------------------------------------------------------------------


_ORPHAN_SCRIPT = """
import os, signal, time
from ocrl.benchmarks.engine.backends import LocalBackend

b = LocalBackend(1, fn=os.getpid)
pid = b._pool.submit(os.getpid).result()
b._pool.submit(time.sleep, 600)  # the worker is busy for ten minutes
time.sleep(1.0)
print(pid, flush=True)
os.kill(os.getpid(), signal.SIGKILL)  # the study process is killed, no clean-up runs
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has exited
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_pool_workers_end_with_a_killed_study_process():
    """``kill`` of a study used to leave its pool's busy worker training on as an orphan."""
    proc = subprocess.Popen([sys.executable, "-c", _ORPHAN_SCRIPT], stdout=subprocess.PIPE, text=True)
    worker = int(proc.stdout.readline())  # not communicate(): an orphan would hold the pipe open
    proc.wait(timeout=60)
    deadline = time.monotonic() + 30.0  # generous: the check is that it ends, not how fast
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.2)
    alive = _alive(worker)
    if alive:
        os.kill(worker, 9)
    assert not alive, "the pool's worker outlived the killed study process"
