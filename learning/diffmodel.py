"""Difference models: sample-efficient RL across the reality gap (thesis Ch. 5, Algorithm 1).

A model ``f_idl`` exists but is wrong. Learn the difference ``D(x, u) = x'_true - x'_idl`` from a
few thousand true-system samples and train the policy on the augmented model ``f_idl + D``:

1. pre-train an off-policy learner (DDPG / TD3 / SAC) on the idealised model;
2. iterate: collect ``N`` samples on the true system with the current policy plus
   autoregressive ("OU") noise; fit :class:`DifferenceModel` on all samples so far; retrain the
   policy warm-started (its weights and the pre-training replay buffer) on the augmented model.

Baselines through the same code: **cold start** (learn on the true system from scratch) and
**warm start** (the same pre-trained policy and buffer, continued on the true system). Returns
are measured with the deterministic policy on the true system; the evaluation episodes are not
counted as learning samples. Systems (``SYSTEMS``): the Ch. 5 pendulum (mass 0.055 -> 0.090 kg)
and walking Leo (torso 0.942 -> 1.250 kg, viscous friction 0 -> 0.03).
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["SYSTEMS", "METHODS", "DifferenceModel", "DiffModelConfig", "run_seed"]

METHODS = ("diffmodel", "warm", "cold")

#: Environment id, idealised and true keyword arguments per system (Ch. 5, Table 5.1).
SYSTEMS: dict[str, dict[str, Any]] = {
    "inverted_pendulum": {
        "env": "ocrl/InvertedPendulum-v0",
        "ideal": {},
        "true": {"added_mass": 0.035},  # 0.055 -> 0.090 kg
        "target_return": -1000.0,
    },
    "leo_walk": {
        "env": "ocrl/LeoWalk-v0",
        "ideal": {"state": "full"},
        "true": {"state": "full", "torso_mass_scale": 1.250 / 0.942, "viscous": 0.03},
        "target_return": 0.0,
    },
}


class DifferenceModel:
    """``D(x, u)``: a torch MLP (ReLU, dropout) fitted with AdaGrad on standardised data.

    Parameters
    ----------
    nx, nu : int
        State and control sizes.
    hidden : tuple of int
        Hidden layer widths (thesis: 3 x 400).
    dropout : float
        Dropout after every hidden layer while training (thesis: 0.3).
    lr : float
        AdaGrad learning rate.
    epochs, batch_size : int
        Passes over the data per :meth:`fit` and minibatch size.
    seed : int
    """

    def __init__(
        self,
        nx: int,
        nu: int,
        hidden: tuple[int, ...] = (400, 400, 400),
        dropout: float = 0.3,
        lr: float = 0.01,
        epochs: int = 60,
        batch_size: int = 256,
        seed: int = 0,
    ) -> None:
        import torch

        if not (0.0 <= dropout < 1.0):
            raise ValueError(f"dropout must be in [0, 1), got {dropout!r}")
        if int(epochs) < 1 or int(batch_size) < 1 or not hidden:
            raise ValueError("need epochs >= 1, batch_size >= 1 and at least one hidden layer")
        self.nx, self.nu = int(nx), int(nu)
        self.epochs, self.batch_size = int(epochs), int(batch_size)
        self._gen = torch.Generator().manual_seed(int(seed))
        torch.manual_seed(int(seed))
        layers: list[Any] = []
        width = self.nx + self.nu
        for h in hidden:
            layers += [torch.nn.Linear(width, int(h)), torch.nn.ReLU(), torch.nn.Dropout(dropout)]
            width = int(h)
        layers.append(torch.nn.Linear(width, self.nx))
        self.net = torch.nn.Sequential(*layers).double()
        self.opt = torch.optim.Adagrad(self.net.parameters(), lr=lr)
        self._in_mean = np.zeros(self.nx + self.nu)
        self._in_std = np.ones(self.nx + self.nu)
        self._out_mean = np.zeros(self.nx)
        self._out_std = np.ones(self.nx)
        self.fitted = False

    def _inputs(self, x, u) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, float))
        u = np.atleast_2d(np.asarray(u, float))
        if x.shape[1] != self.nx or u.shape[1] != self.nu or len(x) != len(u):
            raise ValueError(f"need x (n, {self.nx}) and u (n, {self.nu}), got {x.shape} and {u.shape}")
        return np.hstack([x, u])

    def fit(self, x, u, d) -> dict[str, float]:
        """Fit on transitions ``(x, u)`` with differences ``d``; returns the final training MSE."""
        import torch

        z = self._inputs(x, u)
        d = np.atleast_2d(np.asarray(d, float))
        if d.shape != (len(z), self.nx) or not (np.all(np.isfinite(z)) and np.all(np.isfinite(d))):
            raise ValueError(f"need finite d of shape ({len(z)}, {self.nx}), got {d.shape}")
        self._in_mean, self._in_std = z.mean(0), z.std(0) + 1e-8
        self._out_mean, self._out_std = d.mean(0), d.std(0) + 1e-12
        Z = torch.as_tensor((z - self._in_mean) / self._in_std)
        Y = torch.as_tensor((d - self._out_mean) / self._out_std)
        self.net.train()
        loss_fn = torch.nn.MSELoss()
        for _ in range(self.epochs):
            perm = torch.randperm(len(Z), generator=self._gen)
            for i in range(0, len(Z), self.batch_size):
                b = perm[i : i + self.batch_size]
                self.opt.zero_grad()
                loss = loss_fn(self.net(Z[b]), Y[b])
                loss.backward()
                self.opt.step()
        self.fitted = True
        return {"train_mse": float(np.mean((self.predict(x, u) - d) ** 2)), "samples": len(z)}

    def predict(self, x, u) -> np.ndarray:
        """``D(x, u)`` for a batch (evaluation mode: no dropout)."""
        import torch

        z = (self._inputs(x, u) - self._in_mean) / self._in_std
        self.net.eval()
        with torch.no_grad():
            y = self.net(torch.as_tensor(z)).numpy()
        return y * self._out_std + self._out_mean

    def __call__(self, x, u) -> np.ndarray:
        return self.predict(x, u)[0]


@dataclass(frozen=True)
class DiffModelConfig:
    """Configuration of the comparison (everything that affects the results)."""

    system: str = "inverted_pendulum"
    # SAC: TD3 pre-trained a saturated spinning policy on the idealised pendulum in 2 of 3 seeds
    # (60k steps; 30k: 1 of 1), SAC learned the idealised swing-up in 40k steps in 3 of 3 (the study's README)
    algo: str = "sac"
    pretrain_steps: int = 40_000
    samples_per_iteration: int = 3750  # Table 5.2
    iterations: int = 3
    retrain_steps: int = 10_000
    budget: int = 90_000  # true samples of the warm and cold baselines
    eval_every: int = 3750
    eval_episodes: int = 1
    noise_sigma: float = 0.1  # collection noise m <- rho m + sigma n (normalised action units)
    noise_rho: float = 0.5
    hidden: tuple[int, ...] = (400, 400, 400)
    dropout: float = 0.3
    lr: float = 0.01
    epochs: int = 60
    hyperparams: dict[str, Any] = field(default_factory=dict)
    # overrides of hyperparams for cold start only (the thesis explores a little more there)
    cold_hyperparams: dict[str, Any] = field(default_factory=dict)
    target_return: float | None = None
    # Pre-training restarts: until the policy's return on the *idealised* model reaches
    # pretrain_target (no true-system sample is used), at most pretrain_attempts pre-trainings
    # (seeds seed, seed + 7919, ...); None: one pre-training, whatever it learned.
    pretrain_target: float | None = None
    pretrain_attempts: int = 1

    def __post_init__(self) -> None:
        if self.system not in SYSTEMS:
            raise ValueError(f"unknown system {self.system!r}; known: {sorted(SYSTEMS)}")
        for name in (
            "pretrain_steps", "samples_per_iteration", "iterations", "retrain_steps", "budget", "eval_every",
            "pretrain_attempts",
        ):  # fmt: skip
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if not 0.0 <= float(self.noise_rho) < 1.0:
            raise ValueError(f"noise_rho must be in [0, 1), got {self.noise_rho!r}")
        if not float(self.noise_sigma) >= 0.0:
            raise ValueError(f"noise_sigma must be >= 0, got {self.noise_sigma!r}")

    @property
    def target(self) -> float:
        return SYSTEMS[self.system]["target_return"] if self.target_return is None else float(self.target_return)


def _make(cfg: DiffModelConfig, which: str, correction=None, seed: int = 0) -> gym.Env:
    import ocrl.learning  # noqa: F401 - registers the environments

    spec = SYSTEMS[cfg.system]
    kwargs = dict(spec[which])
    if correction is not None:
        kwargs["correction"] = correction
    env = gym.make(spec["env"], **kwargs)
    env.reset(seed=seed)
    return env


def _policy_return(model, env: gym.Env, episodes: int) -> float:
    total = 0.0
    for k in range(episodes):
        obs, _ = env.reset(seed=10_000 + k)
        done = False
        while not done:
            a, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(a)
            total += r
            done = term or trunc
    return total / episodes


def _collect(
    model, true_env: gym.Env, ideal_env: gym.Env, n: int, sigma: float, rng, rho: float = 0.5
) -> tuple[np.ndarray, ...]:
    """``n`` true transitions with the policy plus AR1 noise ``m <- rho m + sigma n`` (OU with
    ``theta = 1 - rho``): ``x, u, D = x'_true - x'_idl``."""
    base_true, base_ideal = true_env.unwrapped, ideal_env.unwrapped
    X, U, D = [], [], []
    obs, _ = true_env.reset(seed=int(rng.integers(2**31)))
    noise = np.zeros(true_env.action_space.shape)
    while len(X) < n:
        a, _ = model.predict(obs, deterministic=True)
        noise = rho * noise + rng.normal(0.0, sigma, noise.shape)
        x = base_true.x.copy()
        obs, _, term, trunc, info = true_env.step(np.clip(a + noise, -1.0, 1.0))
        x_idl = base_ideal.transition(x, info["u"])
        X.append(x)
        U.append(np.asarray(info["u"], float))
        D.append(base_true.state_difference(info["x"], x_idl))
        if term or trunc:
            obs, _ = true_env.reset(seed=int(rng.integers(2**31)))
            noise[:] = 0.0
    return np.array(X), np.array(U), np.array(D)


def _rl_config(cfg: DiffModelConfig, seed: int, steps: int, cold: bool = False):
    from ocrl.learning.sb3 import RLConfig

    spec = SYSTEMS[cfg.system]
    hyper = {**cfg.hyperparams, **(cfg.cold_hyperparams if cold else {})}
    return RLConfig(env=spec["env"], env_kwargs=dict(spec["ideal"]), algo=cfg.algo, steps=steps, seed=seed,
                    hyperparams=hyper)  # fmt: skip


def _learn_on(model, env: gym.Env, steps: int, first: bool = True) -> None:
    """``steps`` more learning steps on ``env`` (``first``: switch to it, its episode starts anew)."""
    from stable_baselines3.common.monitor import Monitor

    if first:
        model.set_env(Monitor(env))
    model.learn(steps, reset_num_timesteps=False)


def _plant_system(env):
    """The ``models.System`` of an environment (pendulum: ``system``; walking Leo: ``sim.system``)."""
    return env.system if hasattr(env, "system") else env.sim.system


def _first_reaching(curve: list[tuple[int, float]], target: float) -> int | None:
    for n, r in curve:
        if r >= target:
            return int(n)
    return None


def run_seed(cfg: DiffModelConfig, seed: int, methods=METHODS, log=None) -> dict[str, Any]:
    """All methods for one seed (they share the pre-trained policy). Returns curves
    ``[(true samples, return), ...]``, the samples each needs to reach the target return, and the
    difference model's MSE with and without correction on held-out true transitions."""
    from ocrl.learning.sb3 import make_algorithm
    from ocrl.learning.torch_cpu import configure_torch_cpu

    configure_torch_cpu(1)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; known: {METHODS}")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    say = log or (lambda *_: None)
    out: dict[str, Any] = {"seed": int(seed), "config": asdict(cfg), "target_return": cfg.target}
    ideal = _make(cfg, "ideal", seed=seed)
    true_eval = _make(cfg, "true", seed=seed)
    attempts, pre = [], None
    for k in range(int(cfg.pretrain_attempts)):
        cand = make_algorithm(_rl_config(cfg, seed + 7919 * k, cfg.pretrain_steps), env=None)
        cand.learn(cfg.pretrain_steps)
        ret = _policy_return(cand, _make(cfg, "ideal", seed=seed), cfg.eval_episodes)
        attempts.append(ret)
        if pre is None or ret > max(attempts[:-1]):
            pre = cand
        say(f"seed {seed}: pre-training {k + 1}: return on the idealised model {ret:.0f}")
        if cfg.pretrain_target is None or ret >= cfg.pretrain_target:
            break
    out["pretrain_attempts"] = attempts  # idealised-model returns, one per pre-training
    out["pretrain_reached"] = None if cfg.pretrain_target is None else bool(max(attempts) >= cfg.pretrain_target)
    buffer0 = copy.deepcopy(pre.replay_buffer)
    params0 = copy.deepcopy(pre.get_parameters())
    out["pretrained_return_true"] = _policy_return(pre, true_eval, cfg.eval_episodes)
    out["pretrained_return_ideal"] = max(attempts)
    say(f"seed {seed}: pre-trained {cfg.pretrain_steps} steps, return ideal {out['pretrained_return_ideal']:.0f}, "
        f"true {out['pretrained_return_true']:.0f}")  # fmt: skip

    def fresh(from_pretrained: bool):
        m = make_algorithm(_rl_config(cfg, seed, cfg.budget, cold=not from_pretrained), env=None)
        if from_pretrained:
            m.set_parameters(copy.deepcopy(params0))
            m.replay_buffer = copy.deepcopy(buffer0)
        return m

    curves: dict[str, list[tuple[int, float]]] = {}
    if "diffmodel" in methods:
        model = fresh(True)
        true_collect = _make(cfg, "true", seed=seed + 1)
        plant = _plant_system(true_eval.unwrapped)
        dm = DifferenceModel(plant.nx, plant.nu, cfg.hidden, cfg.dropout, cfg.lr, cfg.epochs, seed=seed)
        data: list[tuple[np.ndarray, ...]] = []
        curve = [(0, out["pretrained_return_true"])]
        fits = []
        for it in range(cfg.iterations):
            n_it = cfg.samples_per_iteration
            data.append(_collect(model, true_collect, ideal, n_it, cfg.noise_sigma, rng, cfg.noise_rho))
            X, U, D = (np.concatenate(c) for c in zip(*data, strict=True))
            fits.append(dm.fit(X, U, D))
            model.replay_buffer = copy.deepcopy(buffer0)
            _learn_on(model, _make(cfg, "ideal", correction=dm, seed=seed + 2 + it), cfg.retrain_steps)
            curve.append(((it + 1) * cfg.samples_per_iteration, _policy_return(model, true_eval, cfg.eval_episodes)))
            say(f"seed {seed}: diffmodel iteration {it + 1}: {curve[-1][0]} true samples, return {curve[-1][1]:.0f}")
        held = _collect(model, _make(cfg, "true", seed=seed + 99), ideal, 2000, cfg.noise_sigma, rng, cfg.noise_rho)
        mse_ideal = float(np.mean(np.sum(held[2] ** 2, axis=1)))
        mse_corr = float(np.mean(np.sum((held[2] - dm.predict(held[0], held[1])) ** 2, axis=1)))
        out["mse"] = {"ideal": mse_ideal, "corrected": mse_corr, "reduction": 1.0 - mse_corr / mse_ideal, "fits": fits}
        curves["diffmodel"] = curve
    for name, warm in (("warm", True), ("cold", False)):
        if name not in methods:
            continue
        model = fresh(warm)
        env = _make(cfg, "true", seed=seed + 3)
        curve = [(0, out["pretrained_return_true"] if warm else _policy_return(model, true_eval, cfg.eval_episodes))]
        n = 0
        while n < cfg.budget:
            step = min(cfg.eval_every, cfg.budget - n)
            _learn_on(model, env, step, first=n == 0)
            n += step
            curve.append((n, _policy_return(model, true_eval, cfg.eval_episodes)))
            if curve[-1][1] >= cfg.target and n >= 2 * cfg.eval_every:
                # reached and confirmed by the next assessment -> stop spending samples
                if curve[-2][1] >= cfg.target:
                    break
        say(f"seed {seed}: {name}: {curve[-1][0]} true samples, return {curve[-1][1]:.0f}")
        curves[name] = curve
    out["curves"] = {k: [list(p) for p in v] for k, v in curves.items()}
    out["samples_to_target"] = {k: _first_reaching(v, cfg.target) for k, v in curves.items()}
    out["wall_s"] = time.perf_counter() - t0
    return out
