"""Mid-run checkpoints of a curriculum run: a killed and resumed run equals the uninterrupted one."""

import json

import pytest

from ocrl.learning.curriculum.runner import CurriculumConfig, run_curriculum

_SMALL = {"net_arch": [16, 16], "learning_starts": 50, "batch_size": 16}


class _Killed(Exception):
    pass


def _kill_after(step: int):
    """A log function that kills the run right after the checkpoint at ``step`` was written."""

    def log(msg: str) -> None:
        if msg == f"checkpoint at step {step}":
            raise _Killed(msg)

    return log


def _records(res) -> str:
    """The run's records as JSON text (so NaN distances compare equal)."""
    return json.dumps({k: res[k] for k in ("episodes", "tests", "switches", "falls", "steps")})


@pytest.mark.parametrize(
    ("system", "kill_at"),
    [("leo", 200), ("leo", 400), ("hopper", 200)],  # kill in the first task, and in the second after its switch
)
def test_killed_and_resumed_run_equals_uninterrupted(tmp_path, system, kill_at):
    cfg = CurriculumConfig(
        system=system, curriculum="2task", options="pv,rb", total_steps=600, tim_steps=(250,), test_every=3,
        hyper=_SMALL, seed=3,
    )  # fmt: skip
    plain = run_curriculum(cfg)  # one learn() per task, no checkpoint
    chunked = run_curriculum(cfg, checkpoint=tmp_path / "a.ckpt", checkpoint_every=100)
    assert _records(chunked) == _records(plain)  # learning in chunks changes nothing
    ckpt = tmp_path / "b.ckpt"
    with pytest.raises(_Killed):
        run_curriculum(cfg, log=_kill_after(kill_at), checkpoint=ckpt, checkpoint_every=100)
    assert ckpt.exists()
    resumed = run_curriculum(cfg, checkpoint=ckpt, checkpoint_every=100)
    assert resumed["resumed_at"] == [kill_at] and plain["resumed_at"] == []
    assert len(resumed["provenance"]) == 2 and len(plain["provenance"]) == 1  # start + resumption
    assert resumed["provenance"][0]["versions"]["stable-baselines3"]
    assert _records(resumed) == _records(plain)
    assert len(plain["tests"]) >= 2 and plain["switches"] == [[250, 0, 1]]


def test_checkpoint_of_another_run_is_refused(tmp_path):
    cfg = CurriculumConfig(system="leo", curriculum="direct", total_steps=150, hyper=_SMALL, seed=0)
    ckpt = tmp_path / "c.ckpt"
    with pytest.raises(_Killed):
        run_curriculum(cfg, log=_kill_after(100), checkpoint=ckpt, checkpoint_every=100)
    other = CurriculumConfig(system="leo", curriculum="direct", total_steps=150, hyper=_SMALL, seed=1)
    with pytest.raises(ValueError, match="checkpoint of another run"):
        run_curriculum(other, checkpoint=ckpt)
    with pytest.raises(ValueError, match="checkpoint_every"):
        run_curriculum(cfg, checkpoint=ckpt, checkpoint_every=0)


def test_study_resumes_a_killed_cell_from_its_checkpoint_and_removes_it(tmp_path):
    from ocrl.benchmarks.studies.curriculum.study import cell_name, curriculum_study

    base = CurriculumConfig(system="leo", total_steps=300, test_every=3, hyper=_SMALL)
    cfg = CurriculumConfig(system="leo", curriculum="direct", options="", total_steps=300, test_every=3, hyper=_SMALL)
    ckpt = tmp_path / "cells" / f"{cell_name('direct', '', 'tim', 0)}.ckpt"
    with pytest.raises(_Killed):  # the study's run of this cell, killed after its checkpoint at 200
        run_curriculum(cfg, log=_kill_after(200), checkpoint=ckpt, checkpoint_every=100)
    res = curriculum_study(tmp_path, base, [("direct", "", "tim")], seeds=1, checkpoint_every=100, log=lambda m: None)
    assert not res["failures"]
    row = json.loads((tmp_path / "cells" / "direct_seed0.json").read_text())
    assert row["resumed_at"] == [200]
    assert _records(row) == _records(run_curriculum(cfg))
    assert not list((tmp_path / "cells").glob("*.ckpt*"))  # the checkpoint and its sidecar


def test_status_lists_finished_and_checkpointed_cells(tmp_path, capsys):
    from ocrl.benchmarks.cli import main
    from ocrl.benchmarks.studies.curriculum.study import curriculum_study, study_status

    base = CurriculumConfig(system="leo", total_steps=150, test_every=3, hyper=_SMALL)
    curriculum_study(tmp_path, base, [("direct", "", "tim")], seeds=1, log=lambda m: None)
    cfg = CurriculumConfig(system="leo", curriculum="direct", options="", total_steps=300, test_every=3, hyper=_SMALL)
    with pytest.raises(_Killed):
        run_curriculum(cfg, log=_kill_after(200), checkpoint=tmp_path / "cells" / "other.ckpt", checkpoint_every=100)
    rows = {r["cell"]: r for r in study_status(tmp_path)}
    assert rows["direct_seed0"]["state"] == "done" and rows["direct_seed0"]["step"] == 150
    assert rows["other"]["state"] == "checkpoint" and rows["other"]["step"] == 200
    assert rows["other"]["falls"] == json.loads((tmp_path / "cells" / "other.ckpt.json").read_text())["falls"]
    assert main(["curriculum-status", str(tmp_path)]) == 0
    assert "200/300" in capsys.readouterr().out
    assert main(["curriculum-status", str(tmp_path / "none")]) == 2
