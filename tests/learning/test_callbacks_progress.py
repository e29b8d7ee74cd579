"""ProgressFile: what a training in another process reports, checked on a short SB3 run."""

from __future__ import annotations

from ocrl.learning.callbacks import ProgressFile, read_progress
from ocrl.learning.sb3 import RLConfig, train


def test_a_training_reports_its_steps_rate_and_best_assessed_score(tmp_path):
    cfg = RLConfig(env="inverted_pendulum", algo="sac", steps=300, seed=0,
                   hyperparams={"learning_starts": 100, "batch_size": 32},
                   keep_best={"every": 100, "env_kwargs": {}})
    path = tmp_path / "progress.json"
    model = train(cfg, callback=ProgressFile(path, every_s=0.01))
    p = read_progress(path)
    assert p["done"] and p["steps"] == p["total"] == 300 and p["steps_per_s"] > 0
    # the best score assessed so far (the run's final assessment comes after this last write)
    assert p["best"] is not None and p["best"] <= model.selection["best_return"] + 1e-12
