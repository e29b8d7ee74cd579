"""Mid-run checkpoints of a curriculum run: a killed and resumed run equals the uninterrupted one."""


import pytest
from support import SMALL_CURRICULUM as _SMALL
from support import RunKilled as _Killed
from support import kill_after as _kill_after
from support import run_records as _records

from ocrl.learning.curriculum.runner import CurriculumConfig, run_curriculum


@pytest.mark.parametrize(
    ("system", "kill_at"),
    [("leo", 200), ("leo", 400), ("hopper", 200)],  # kill in the first task, and in the second after its switch
)


@pytest.mark.slow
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
