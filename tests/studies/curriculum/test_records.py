"""The committed study records (``benchmarks/records/<study>/cells/*.json``) are whole and consistent.

Finished cells of long studies are committed so that a later session (a fresh clone) resumes the
study and the README's tables can be recomputed. Each record must be a finished run of a valid
configuration whose own counts agree with each other: the falls with its per-episode records, the
steps with its budget, the switches with its task list; and each study folder must summarise.
"""

import json
from pathlib import Path

import pytest

from ocrl.benchmarks.studies.curriculum.study import _tuple, finished_summary
from ocrl.learning.curriculum.runner import CurriculumConfig

RECORDS = Path(__file__).resolve().parents[3] / "benchmarks" / "records"
CELLS = sorted(RECORDS.glob("*/cells/*.json"))
CELLS = [c for c in CELLS if not c.name.endswith(".ckpt.json")]


def test_there_are_records():
    assert CELLS, f"no committed study records under {RECORDS}"


@pytest.mark.parametrize("path", CELLS, ids=[f"{c.parents[1].name}/{c.stem}" for c in CELLS])
def test_record_is_a_consistent_finished_run(path):
    r = json.loads(path.read_text())
    assert r["status"] == "ok"
    rc = r["run_config"]
    cfg = CurriculumConfig(**{**rc, "tim_steps": _tuple(rc.get("tim_steps"))})
    common = {k: v for k, v in rc.items() if k not in ("curriculum", "options", "switch", "seed")}
    if rc["curriculum"] == "direct":
        common["tim_steps"] = r["config"].get("tim_steps")  # a direct run's own tim_steps is unset
    assert r["config"] == json.loads(json.dumps(common))
    assert r["steps"] == cfg.budget
    episodes = r["episodes"]
    assert r["falls"] == sum(e[4] for e in episodes)  # the count equals its per-episode records
    ends = [e[0] for e in episodes]
    assert ends == sorted(ends) and ends[-1] <= r["steps"]
    assert all(0 < t[0] <= r["steps"] for t in r["tests"])
    assert r["tasks"] == list(cfg.tasks) and len(r["switches"]) <= len(cfg.tasks) - 1
    if cfg.switch == "tim":
        bounds = [sum(cfg.tim_task_steps[: k + 1]) for k in range(len(r["switches"]))]
        assert [s[0] for s in r["switches"]] == bounds
    assert r.get("adam") in (None, "fused", "single")  # None: before the field existed (single)


@pytest.mark.parametrize("study", sorted({c.parents[1] for c in CELLS}), ids=lambda p: p.name)
def test_study_folder_summarises(study):
    res = finished_summary(study)
    assert res["runs"] == len([c for c in CELLS if c.parents[1] == study])
