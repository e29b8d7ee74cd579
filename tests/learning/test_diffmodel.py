"""Difference models (Ch. 5): the MLP learns a known difference, the augmented model f_idl + D
reproduces the true plant, and Algorithm 1 with its baselines runs end to end."""

import gymnasium as gym
import numpy as np
import pytest

import ocrl.learning  # noqa: F401 - registers the environments
from ocrl.learning.diffmodel import DifferenceModel, DiffModelConfig, run_seed


def test_difference_model_learns_a_known_difference():
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, (2000, 2))
    u = rng.uniform(-3, 3, (2000, 1))
    d = np.column_stack([0.1 * np.sin(x[:, 0]), 0.05 * u[:, 0] - 0.02 * x[:, 1]])
    dm = DifferenceModel(2, 1, hidden=(64, 64), dropout=0.0, lr=0.05, epochs=60, seed=0)
    fit = dm.fit(x, u, d)
    xt = rng.uniform(-2, 2, (500, 2))
    ut = rng.uniform(-3, 3, (500, 1))
    dt = np.column_stack([0.1 * np.sin(xt[:, 0]), 0.05 * ut[:, 0] - 0.02 * xt[:, 1]])
    err = np.mean((dm.predict(xt, ut) - dt) ** 2, axis=0)
    assert np.all(err < 0.02 * dt.var(axis=0))  # R^2 > 98 % on held-out data
    assert fit["samples"] == 2000
    with pytest.raises(ValueError, match="need x"):
        dm.predict(np.zeros((3, 3)), np.zeros((3, 1)))


def test_augmented_model_with_the_exact_difference_is_the_true_plant():
    """f_idl + D with the oracle D = f_true - f_idl (angle difference wrapped) steps the idealised
    pendulum exactly like the heavier true one."""
    true = gym.make("ocrl/InvertedPendulum-v0", added_mass=0.035).unwrapped
    ideal = gym.make("ocrl/InvertedPendulum-v0").unwrapped

    def oracle(x, u):
        return ideal.state_difference(true.transition(x, u), ideal.transition(x, u))

    aug = gym.make("ocrl/InvertedPendulum-v0", correction=oracle).unwrapped
    for env in (true, aug, ideal):
        env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(120):
        a = rng.uniform(-1, 1, 1)
        o1, r1, *_ = true.step(a)
        o2, r2, *_ = aug.step(a)
        ideal.step(a)
        np.testing.assert_allclose(o2, o1, atol=1e-9)
        assert r2 == pytest.approx(r1, abs=1e-6)
    assert np.abs(ideal.x - true.x).max() > 0.1  # the models do differ


@pytest.mark.slow
def test_algorithm_1_and_baselines_run_end_to_end():
    cfg = DiffModelConfig(
        pretrain_steps=300, samples_per_iteration=200, iterations=1, retrain_steps=100, budget=400,
        eval_every=400, epochs=3, hidden=(32, 32), hyperparams={"learning_starts": 100},
    )  # fmt: skip
    r = run_seed(cfg, 0)
    assert set(r["curves"]) == {"diffmodel", "warm", "cold"}
    assert [n for n, _ in r["curves"]["diffmodel"]] == [0, 200]
    assert [n for n, _ in r["curves"]["cold"]] == [0, 400]
    assert r["curves"]["warm"][0][1] == r["pretrained_return_true"]
    assert r["mse"]["ideal"] > r["mse"]["corrected"] >= 0
    with pytest.raises(ValueError, match="unknown system"):
        DiffModelConfig(system="hopper")


@pytest.mark.slow
def test_pretraining_restarts_until_the_idealised_return_is_reached():
    small = dict(
        pretrain_steps=200, samples_per_iteration=100, iterations=1, retrain_steps=50, budget=100,
        eval_every=100, epochs=1, hidden=(8,), hyperparams={"learning_starts": 50},
    )  # fmt: skip
    never = run_seed(DiffModelConfig(**small, pretrain_target=1e9, pretrain_attempts=2), 0, methods=("warm",))
    assert len(never["pretrain_attempts"]) == 2 and never["pretrain_reached"] is False
    assert never["pretrained_return_ideal"] == max(never["pretrain_attempts"])
    first = run_seed(DiffModelConfig(**small, pretrain_target=-1e9, pretrain_attempts=3), 0, methods=("warm",))
    assert len(first["pretrain_attempts"]) == 1 and first["pretrain_reached"] is True
    # the first attempt is the plain pre-training of the same seed
    assert first["pretrain_attempts"][0] == pytest.approx(never["pretrain_attempts"][0])
