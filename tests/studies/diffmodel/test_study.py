"""Difference models (Ch. 5): the MLP learns a known difference, the augmented model f_idl + D
reproduces the true plant, and Algorithm 1 with its baselines runs end to end."""

import numpy as np
import pytest

import ocrl.learning  # noqa: F401 - registers the environments
from ocrl.learning.diffmodel import DiffModelConfig


def test_thesis_ddpg_preset_and_collection_noise_memory():
    """The thesis preset configures DDPG with its own critic rate, OU (AR1) noise of rho 0.85 for
    warm start and a wider one for cold start; the collection noise has the recursion's memory."""
    from ocrl.benchmarks.studies.diffmodel.study import THESIS_DDPG
    from ocrl.learning.diffmodel import _collect, _make, _rl_config
    from ocrl.learning.sb3 import make_algorithm

    cfg = DiffModelConfig(**THESIS_DDPG, pretrain_steps=10, budget=10)
    warm, cold = _rl_config(cfg, 0, 10), _rl_config(cfg, 0, 10, cold=True)
    assert warm.algo == "ddpg" and warm.hyperparams["critic_learning_rate"] == 1e-3
    assert warm.hyperparams["ar1_noise"] == {"sigma": 0.12, "rho": 0.85}
    assert cold.hyperparams["ar1_noise"] == {"sigma": 0.15, "rho": 0.8} and cold.hyperparams["tau"] == 0.001
    model = make_algorithm(warm)
    assert model.actor.optimizer.param_groups[0]["lr"] == 1e-4
    # with a zero policy the applied voltage is the noise (u_max = 3 V): AR1 spread and memory
    class Zero:
        def predict(self, obs, deterministic=True):
            return np.zeros(1), None

    rho, sigma = 0.85, 0.05  # stationary std 0.095: (almost) never clipped at |a| = 1
    _, U, _ = _collect(Zero(), _make(cfg, "true"), _make(cfg, "ideal"), 4000, sigma, np.random.default_rng(0), rho=rho)
    m = U[:, 0] / 3.0
    assert np.corrcoef(m[:-1], m[1:])[0, 1] == pytest.approx(rho, abs=0.03)
    assert m.std() == pytest.approx(sigma / np.sqrt(1 - rho**2), rel=0.1)
    with pytest.raises(ValueError, match="noise_rho"):
        DiffModelConfig(noise_rho=1.0)
