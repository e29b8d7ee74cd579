"""The curriculum study and its checkpoints: a killed cell resumes from its checkpoint; the status lists both kinds."""

import json

import pytest
from support import SMALL_CURRICULUM as _SMALL
from support import RunKilled as _Killed
from support import kill_after as _kill_after
from support import run_records as _records

from ocrl.learning.curriculum.runner import CurriculumConfig, run_curriculum


@pytest.mark.slow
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
