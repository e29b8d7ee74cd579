"""A small Stable-Baselines3 layer: algorithms from a config, training runs saved with provenance.

A :class:`RLConfig` says what to learn (environment id and keyword arguments), with which
algorithm (``"sac"``, ``"td3"``, ``"ddpg"``, ``"ppo"``) and hyper-parameters, for how many
environment steps and with which seed. :func:`train` runs it and saves a *run directory*:

* ``model.zip`` - the SB3 model (policy and value networks, optimiser states);
* ``replay_buffer.pkl`` - the replay buffer of off-policy algorithms (for continued training);
* ``run.json`` - the configuration, the steps done, wall time, seed and package versions.

:func:`load` gives the model back; :func:`continue_training` resumes it (weights and buffer) on
another environment for more steps - the thesis's "RL-adapt". :class:`PolicyController` turns a
policy into a controller of the toolbox's protocol, so it drops into
:func:`ocrl.ocp.closed_loop.simulate_closed_loop` beside NMPC.

>>> from ocrl.learning.sb3 import RLConfig
>>> RLConfig(algo="td3", steps=1000).algo_kwargs()["learning_rate"]
0.001
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ocrl.learning.torch_cpu import configure_torch_cpu

__all__ = [
    "ALGORITHMS",
    "BACKENDS",
    "DEFAULT_HYPERPARAMS",
    "RLConfig",
    "make_env",
    "make_training_env",
    "make_algorithm",
    "train",
    "load",
    "load_config",
    "continue_training",
    "learning_rate_schedule",
    "evaluate",
    "PolicyController",
]

#: Algorithms the layer knows, by name.
ALGORITHMS = ("sac", "td3", "ddpg", "ppo")

#: Implementations of the algorithms: ``"sb3"`` (Stable-Baselines3, torch) and ``"sbx"`` (SBX, the
#: Stable-Baselines3 API on JAX; ``pip install 'ocrl[sbx]'``). Same hyper-parameters, same run
#: directories; SBX compiles the whole update (``benchmarks/perf_rl_backends.py`` measures both).
BACKENDS = ("sb3", "sbx")

#: Per-algorithm defaults (merged under ``RLConfig.hyperparams``). Measured on these 2-core CPUs
#: (``benchmarks/perf_rl.py``, SB3 2.9, torch 2.13 on one thread): a SAC gradient step costs
#: ~6.5 ms with 64x64 networks and ~19 ms with 256x256 (batch 256), dominated by per-call
#: overhead, so the defaults use 64x64 networks and one update per environment step.
DEFAULT_HYPERPARAMS: dict[str, dict[str, Any]] = {
    "sac": {
        "learning_rate": 3e-4,
        "buffer_size": 300_000,
        "batch_size": 256,
        "gamma": 0.99,
        "tau": 0.005,
        "learning_starts": 1000,
        "train_freq": 1,
        "gradient_steps": 1,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
    "td3": {
        "learning_rate": 1e-3,
        "buffer_size": 300_000,
        "batch_size": 256,
        "gamma": 0.99,
        "learning_starts": 1000,
        "train_freq": 1,
        "gradient_steps": 1,
        "action_noise_std": 0.2,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
    "ppo": {
        "learning_rate": 3e-4,
        "n_steps": 2048,
        "batch_size": 64,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "n_epochs": 10,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
}

#: DDPG uses TD3's defaults (TD3 is DDPG plus twin critics and delayed actor updates).
DEFAULT_HYPERPARAMS["ddpg"] = dict(DEFAULT_HYPERPARAMS["td3"])

_OFF_POLICY = ("sac", "td3", "ddpg")


@dataclass
class RLConfig:
    """What to learn and how.

    Parameters
    ----------
    env : str
        A gymnasium id (``"ocrl/CartPendulumSwingUp-v0"``) or a short name of
        :data:`ocrl.learning.envs.ENV_IDS` (``"cart_pendulum"``, ``"inverted_pendulum"``).
    env_kwargs : dict
        Keyword arguments of the environment (e.g. ``{"mu": 0.1}``).
    algo : str
        One of :data:`ALGORITHMS`.
    steps : int
        Environment steps to train for.
    seed : int
        Seed of the algorithm (networks, exploration) and of the environment.
    hyperparams : dict
        Overrides of :data:`DEFAULT_HYPERPARAMS` (any SB3 constructor argument;
        ``action_noise_std`` gives TD3/DDPG Gaussian action noise of that standard deviation,
        ``ar1_noise = {"sigma": s, "rho": 0.5}`` the thesis's autoregressive ("OU") noise
        (:class:`ocrl.learning.exploration.AR1ActionNoise`) instead;
        ``critic_learning_rate`` (TD3/DDPG) gives the critic its own constant learning rate
        (``learning_rate`` then applies to the actor), as in the thesis's DDPG (1e-3 / 1e-4);
        ``warmup = "policy"`` makes the steps before ``learning_starts`` act with the untrained
        policy plus the action noise instead of uniformly random actions (off-policy only);
        ``learning_rate`` may be a schedule such as ``{"linear": [3e-4, 3e-5]}``, see
        :func:`learning_rate_schedule`).
    torch_threads : int
        Threads torch (or, with ``backend="sbx"``, XLA) may use (1: several runs share the
        machine's cores).
    reward_scale : float
        Factor on the rewards the *learner* sees (the environment and its ``Monitor`` keep the
        true rewards). Returns of order one suit SB3's defaults (network initialisation,
        learning rates, the entropy coefficient's start value): on the swing-up, whose returns
        are ~ -1000, SAC (with scaled observations) learns to balance from starts near upright in
        10 000 - 20 000 steps with 0.01; unscaled, with its automatic entropy, it had not in 190 000.
    start_curriculum : dict, optional
        ``{"steps": N, "from": [half-widths]}``: random starts grow from the box ``from`` to the
        environment's ``random_start_box`` over the first ``N`` steps
        (:class:`ocrl.learning.callbacks.StartCurriculum`).
    keep_best : dict, optional
        ``{"every": N, "env_kwargs": {...}, "objective": "return" | "cost"}``: assess the
        deterministic policy every ``N`` steps on the environment with these overrides (e.g.
        without exploring starts) by its discounted return (default) or by the task's cost of its
        trajectory (the environment's ``trajectory_cost(x, u)``, no shaping) and keep the best policy
        (:class:`ocrl.learning.callbacks.KeepBestPolicy`); a
        continued run assesses the policy it starts from and three times within its steps (at
        most every ``N``), on its new environment.
    backend : {"sb3", "sbx"}
        Which implementation trains (:data:`BACKENDS`).
    n_envs : int
        Environments stepped together (SB3's ``DummyVecEnv``; seeds ``seed, seed + 1, ...``).
        Off-policy algorithms then take ``gradient_steps`` updates per *vector* step, i.e.
        ``gradient_steps / n_envs`` per environment step.
    """

    env: str = "cart_pendulum"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    algo: str = "sac"
    steps: int = 100_000
    seed: int = 0
    hyperparams: dict[str, Any] = field(default_factory=dict)
    torch_threads: int = 1
    reward_scale: float = 1.0
    start_curriculum: dict[str, Any] | None = None
    keep_best: dict[str, Any] | None = None
    backend: str = "sb3"
    n_envs: int = 1

    def __post_init__(self) -> None:
        from ocrl.learning.envs import ENV_IDS

        self.algo = str(self.algo).lower()
        if self.algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algo!r}; choose one of {list(ALGORITHMS)}")
        self.env = ENV_IDS.get(self.env, self.env)
        if self.env not in gym.registry:
            raise ValueError(
                f"unknown environment {self.env!r}; ocrl has {sorted(ENV_IDS)} ({sorted(ENV_IDS.values())})"
            )
        if int(self.steps) < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps!r}")
        self.steps = int(self.steps)
        self.seed = int(self.seed)
        self.backend = str(self.backend).lower()
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}; choose one of {list(BACKENDS)}")
        if int(self.n_envs) != self.n_envs or int(self.n_envs) < 1:
            raise ValueError(f"n_envs must be an integer >= 1, got {self.n_envs!r}")
        self.n_envs = int(self.n_envs)
        self.env_kwargs = dict(self.env_kwargs)
        self.hyperparams = dict(self.hyperparams)
        self.reward_scale = float(self.reward_scale)
        if not np.isfinite(self.reward_scale) or self.reward_scale <= 0:
            raise ValueError(f"reward_scale must be a positive number, got {self.reward_scale!r}")
        if self.start_curriculum is not None:
            cur = dict(self.start_curriculum)
            if set(cur) != {"steps", "from"} or int(cur["steps"]) < 1:
                raise ValueError(
                    "start_curriculum must be {'steps': N >= 1, 'from': [half-widths]}, "
                    f"got {self.start_curriculum!r}"
                )
            self.start_curriculum = {"steps": int(cur["steps"]), "from": [float(v) for v in cur["from"]]}
        if self.keep_best is not None:
            kb = dict(self.keep_best)
            objective = kb.get("objective", "return")
            if (
                not set(kb) <= {"every", "env_kwargs", "objective"}
                or int(kb.get("every", 0)) < 1
                or objective not in ("return", "cost")
            ):
                raise ValueError(
                    "keep_best must be {'every': N >= 1, 'env_kwargs': {...}, 'objective': 'return' | 'cost'}, "
                    f"got {kb!r}"
                )
            self.keep_best = {"every": int(kb["every"]), "env_kwargs": dict(kb.get("env_kwargs", {}))}
            if objective != "return":
                # only when not the default, so configs (and their hashes) of earlier runs stay equal
                self.keep_best["objective"] = objective

    def algo_kwargs(self) -> dict[str, Any]:
        """The algorithm's constructor arguments: defaults overridden by :attr:`hyperparams`."""
        kw = {**DEFAULT_HYPERPARAMS[self.algo], **self.hyperparams}
        return copy.deepcopy(kw)  # SB3 mutates policy_kwargs in place; keep the config's own dicts intact

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (with the merged :meth:`algo_kwargs`); ``backend`` and ``n_envs`` only
        when not their defaults, so configurations (and their hashes) of earlier runs stay equal."""
        d = asdict(self)
        if d["backend"] == "sb3":
            del d["backend"]
        if d["n_envs"] == 1:
            del d["n_envs"]
        d["algo_kwargs"] = self.algo_kwargs()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RLConfig:
        keys = (
            "env",
            "env_kwargs",
            "algo",
            "steps",
            "seed",
            "hyperparams",
            "torch_threads",
            "reward_scale",
            "start_curriculum",
            "keep_best",
            "backend",
            "n_envs",
        )
        return cls(**{k: d[k] for k in keys if k in d})


def make_env(config: RLConfig, **overrides) -> gym.Env:
    """The environment of ``config`` (keyword ``overrides`` replace its ``env_kwargs``), wrapped
    in SB3's ``Monitor`` so the true episode returns are recorded, and - with a ``reward_scale``
    other than 1 - in a reward scaling for the learner outside it."""
    from stable_baselines3.common.monitor import Monitor

    kwargs = {**config.env_kwargs, **overrides}
    env = Monitor(gym.make(config.env, **kwargs))
    if config.reward_scale != 1.0:
        scale = config.reward_scale
        env = gym.wrappers.TransformReward(env, lambda r: scale * r)
    return env


def make_training_env(config: RLConfig):
    """The environment the learner trains on: :func:`make_env`, or with ``config.n_envs > 1`` a
    ``DummyVecEnv`` of that many, seeded ``seed, seed + 1, ...``; action spaces seeded too."""
    if config.n_envs == 1:
        return _seeded(make_env(config), config.seed)
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([lambda: make_env(config) for _ in range(config.n_envs)])
    env.seed(config.seed)
    env.action_space.seed(config.seed)
    return env


def _seeded(env: gym.Env, seed: int) -> gym.Env:
    """``env`` reset with ``seed`` and its action space seeded (the uniform warm-up actions)."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


def _keep_best(config: RLConfig, every: int | None = None, assess_at_start: bool = False):
    """The :class:`~ocrl.learning.callbacks.KeepBestPolicy` of ``config`` (or ``None``)."""
    if config.keep_best is None:
        return None
    from ocrl.learning.callbacks import KeepBestPolicy

    env = gym.make(config.env, **{**config.env_kwargs, **config.keep_best["env_kwargs"]})
    gamma = float(config.algo_kwargs().get("gamma", 0.99))
    return KeepBestPolicy(
        env,
        every or config.keep_best["every"],
        gamma,
        assess_at_start=assess_at_start,
        objective=config.keep_best.get("objective", "return"),
    )


def _curriculum(config: RLConfig, model):
    """The :class:`~ocrl.learning.callbacks.StartCurriculum` of ``config`` (or ``None``), its box already
    set on ``model``'s environments for the model's steps so far (``learn`` resets the environment
    before callbacks start: the first episode must already start from the scheduled box)."""
    if config.start_curriculum is None:
        return None
    from ocrl.learning.callbacks import StartCurriculum

    to = config.env_kwargs.get("random_start_box")
    if to is None:
        raise ValueError("start_curriculum needs env_kwargs['random_start_box'] (the box it ends at)")
    cur = StartCurriculum(config.start_curriculum["steps"], config.start_curriculum["from"], to)
    model.get_env().env_method("set_start_box", cur.box(model.num_timesteps))
    return cur


def _algo_class(config: RLConfig):
    from ocrl.learning.algorithms import base_class

    return base_class(config.algo, backend=config.backend)


def _use_threads(config: RLConfig) -> None:
    """Let torch (and, before its CPU backend starts, JAX) use ``config.torch_threads`` threads."""
    threads = max(1, int(config.torch_threads))
    configure_torch_cpu(threads)
    if config.backend == "sbx":
        from ocrl.learning.jax_cpu import configure_jax_cpu

        configure_jax_cpu(threads)
        _jax_compilation_cache()


#: Per process: the flax train states of the first SBX model of each network structure (below).
_SBX_STATIC: dict[str, dict[str, Any]] = {}


def _share_compiled(model, config: RLConfig):
    """Give an SBX model the static parts (``apply_fn``, ``tx``) of the train states of the first
    model of the same structure in this process, so that JAX's compiled updates and predictions
    are reused: a model built or loaded anew has new flax modules and optimiser closures, which
    JAX's cache keys on, so every RL-adapt run traced and lowered its update again (~3 s)."""
    if config.backend != "sbx":
        return model
    kw = {k: v for k, v in config.algo_kwargs().items() if k != "learning_rate"}  # the rate lives in opt_state
    spaces_ = [str(model.observation_space), str(model.action_space)]
    key = json.dumps([config.algo, kw, *spaces_], sort_keys=True, default=str)
    owners = {"actor_state": model.policy, "qf_state": model.policy, "vf_state": model.policy, "ent_coef_state": model}
    states = {k: getattr(o, k) for k, o in owners.items() if getattr(o, k, None) is not None}
    first = _SBX_STATIC.setdefault(key, states)
    if first is not states:
        for k, state in states.items():
            if k in first:
                setattr(owners[k], k, state.replace(apply_fn=first[k].apply_fn, tx=first[k].tx))
    return model


def _jax_compilation_cache() -> None:
    """Keep XLA's compiled updates on disk (beside ocrl's compiled C, unless the user chose a
    folder): a loaded SBX model is traced and compiled again in every process (seconds per
    model, most of a short RL-adapt run), the persistent cache makes that a read."""
    import jax

    if jax.config.jax_compilation_cache_dir:
        return
    from ocrl.models.codegen import cache_dir

    jax.config.update("jax_compilation_cache_dir", str(cache_dir().parent / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def learning_rate_schedule(spec: dict[str, Any], total_steps: int | None = None) -> Callable[[float], float]:
    """SB3 learning-rate schedule from its JSON description.

    ``{"linear": [start, end]}`` goes linearly from ``start`` to ``end`` over one ``learn`` call
    (SB3 passes the remaining progress, 1 -> 0); ``{"linear": [start, end], "until": f}``
    reaches ``end`` after the fraction ``f`` of the call and stays there;
    ``{"linear": [start, end], "steps": S}`` reaches ``end`` after ``S`` environment steps of a
    call of ``total_steps`` steps, whatever its length: a call shorter than ``S`` stops where a
    call of ``S`` steps stood, at exactly the same rates.

    Raises
    ------
    ValueError
        For another description, non-positive rates, ``f`` outside (0, 1], ``S < 1``, or
        ``"steps"`` without ``total_steps``.
    """
    if set(spec) - {"linear", "until", "steps"} or "linear" not in spec or len(spec["linear"]) != 2:
        raise ValueError(
            f"learning_rate schedule must be {{'linear': [start, end]}} with 'until': f or 'steps': S, got {spec!r}"
        )
    if "until" in spec and "steps" in spec:
        raise ValueError(f"learning_rate schedule takes 'until' or 'steps', not both: {spec!r}")
    start, end = (float(v) for v in spec["linear"])
    until = float(spec.get("until", 1.0))
    if not (start > 0 and end > 0 and 0 < until <= 1):
        raise ValueError(f"learning_rate schedule needs start, end > 0 and 0 < until <= 1, got {spec!r}")
    if "steps" in spec:
        over = spec["steps"]
        if isinstance(over, bool) or not isinstance(over, int) or over < 1:
            raise ValueError(f"learning_rate schedule needs an integer 'steps' >= 1, got {over!r}")
        if total_steps is None or int(total_steps) < 1:
            raise ValueError(f"learning_rate schedule {spec!r} needs the call's total_steps, got {total_steps!r}")
        total = int(total_steps)

        def rate_over_steps(progress_remaining: float) -> float:
            # the step count SB3's progress stands for, and the progress of a call of `over` steps
            # (computed as SB3 computes it, so `over == total` gives the rates of the plain schedule)
            n = round((1.0 - progress_remaining) * total)
            done = min(1.0, 1.0 - (1.0 - float(n) / float(over)))
            return start + done * (end - start)

        return rate_over_steps

    def rate(progress_remaining: float) -> float:
        done = min(1.0, (1.0 - progress_remaining) / until)
        return start + done * (end - start)

    return rate


def make_algorithm(config: RLConfig, env: gym.Env | None = None):
    """A fresh model for ``config`` (on ``env``, default :func:`make_training_env`), of SB3 or SBX
    as ``config.backend`` says."""
    _use_threads(config)
    env = make_training_env(config) if env is None else _seeded(env, config.seed)
    kw = config.algo_kwargs()
    noise_std = kw.pop("action_noise_std", None)
    ar1 = kw.pop("ar1_noise", None)
    if ar1 is not None:
        if config.algo not in ("td3", "ddpg"):
            raise ValueError(f"ar1_noise is an action noise of td3/ddpg, not {config.algo}")
        from ocrl.learning.exploration import AR1ActionNoise

        noise_std = None
        n = env.action_space.shape[0]
        kw["action_noise"] = AR1ActionNoise(float(ar1["sigma"]), n, rho=float(ar1.get("rho", 0.5)), seed=config.seed)
    if noise_std and config.algo in ("td3", "ddpg"):
        from stable_baselines3.common.noise import NormalActionNoise

        n = env.action_space.shape[0]
        kw["action_noise"] = NormalActionNoise(np.zeros(n), float(noise_std) * np.ones(n))
    if isinstance(kw.get("learning_rate"), dict):
        kw["learning_rate"] = learning_rate_schedule(kw["learning_rate"], config.steps)
    if kw.pop("mirror_buffer", False):
        kw.update(_mirror_buffer_kwargs(config, env))
    from ocrl.learning.algorithms import algorithm_class

    critic_rate = kw.pop("critic_learning_rate", None)
    if config.backend == "sbx" and critic_rate is not None:
        if config.algo not in ("td3", "ddpg"):
            raise ValueError(f"critic_learning_rate concerns td3/ddpg, not {config.algo}")
        kw["qf_learning_rate"], critic_rate = float(critic_rate), None  # SBX's own critic rate
    cls = algorithm_class(
        config.algo, critic_learning_rate=critic_rate, warmup=kw.pop("warmup", "uniform"), backend=config.backend
    )
    model = _share_compiled(cls("MlpPolicy", env, seed=config.seed, verbose=0, device="cpu", **kw), config)
    if "tensorboard_log" not in kw:
        # SB3 otherwise makes an empty /tmp/SB3-<date> folder at every learn() call
        from stable_baselines3.common.logger import Logger

        model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _mirror_buffer_kwargs(config: RLConfig, env: gym.Env) -> dict[str, Any]:
    """``replay_buffer_class`` / ``_kwargs`` of a :class:`~ocrl.learning.buffers.MirroredReplayBuffer`
    with the environment's ``mirror_signs`` (``hyperparams["mirror_buffer"] = True``)."""
    from ocrl.learning.buffers import MirroredReplayBuffer

    if config.algo == "ppo":
        raise ValueError("mirror_buffer needs an off-policy algorithm with a replay buffer (sac, td3, ddpg), not ppo")
    from stable_baselines3.common.vec_env import VecEnv

    signs = env.get_attr("mirror_signs")[0] if isinstance(env, VecEnv) else getattr(env.unwrapped, "mirror_signs", None)
    if signs is None:
        raise ValueError(f"mirror_buffer: environment {config.env!r} declares no mirror_signs (obs, action)")
    obs_sign, action_sign = signs
    return {
        "replay_buffer_class": MirroredReplayBuffer,
        "replay_buffer_kwargs": {"obs_sign": np.asarray(obs_sign), "action_sign": np.asarray(action_sign)},
    }


def _progress(progress: bool):
    """SB3's rich progress bar when ``rich`` is installed, else a tqdm callback."""
    if not progress:
        return None, False
    try:
        import rich  # noqa: F401

        return None, True
    except ImportError:
        from ocrl.learning.callbacks import TqdmCallback

        return TqdmCallback(), False


def train(
    config: RLConfig,
    out: str | Path | None = None,
    *,
    progress: bool = False,
    callback=None,
    overwrite: bool = False,
):
    """Train ``config`` and (with ``out``) save the run directory; return the model.

    With ``out`` holding a finished run of the same configuration, the saved model is loaded and
    returned at once (runs are cached); a finished run of a *different* configuration raises
    ``FileExistsError`` unless ``overwrite``. ``callback`` is one SB3 callback or a list of them;
    the configuration's own (curriculum, best-policy selection) are added.
    """

    out = Path(out) if out is not None else None
    if out is not None and (out / "run.json").exists() and not overwrite:
        saved = json.loads((out / "run.json").read_text())
        if saved.get("config", {}).get("config") == config.to_dict() and saved.get("finished"):
            return load(out)
        raise FileExistsError(
            f"{out} holds a different or unfinished run ({saved.get('config', {}).get('config')}); "
            "choose another directory or pass overwrite=True"
        )
    model = make_algorithm(config)
    cur = _curriculum(config, model)
    best = _keep_best(config)
    cb, bar = _progress(progress)
    own = list(callback) if isinstance(callback, (list, tuple)) else [callback]
    for c in own:  # a progress file reports the best assessed policy so far
        if hasattr(c, "watch"):
            c.watch(best)
    callbacks = [c for c in (*own, cb, cur, best) if c is not None]
    t0 = time.perf_counter()
    model.learn(config.steps, callback=callbacks or None, progress_bar=bar)
    wall = time.perf_counter() - t0
    model.selection = best.summary() if best is not None else None
    if out is not None:
        save(model, out, config, wall_s=wall, extra={"selection": model.selection})
    return model


def save(model, out: str | Path, config: RLConfig, wall_s: float, parent: str | None = None, extra=None) -> Path:
    """Write ``model.zip``, the replay buffer (off-policy) and ``run.json`` into ``out``."""
    from ocrl.io import provenance, write_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "model.zip")
    if config.algo in _OFF_POLICY:
        model.save_replay_buffer(out / "replay_buffer.pkl")
    info = {
        "config": provenance(config.to_dict()),
        "steps_done": int(model.num_timesteps),
        "wall_s": wall_s,
        "parent": parent,
        "finished": True,
        **(extra or {}),
    }
    write_json(out / "run.json", info)
    return out


def load_config(run_dir: str | Path) -> RLConfig:
    """The :class:`RLConfig` a run directory was trained with."""
    path = Path(run_dir) / "run.json"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir} is not a saved run (no run.json)")
    return RLConfig.from_dict(json.loads(path.read_text())["config"]["config"])


def load(run_dir: str | Path, env: gym.Env | None = None, with_buffer: bool = False):
    """Load the model of a run directory (optionally on ``env`` and with its replay buffer)."""
    run_dir = Path(run_dir)
    config = load_config(run_dir)
    if not (run_dir / "model.zip").exists():
        raise FileNotFoundError(f"{run_dir} has no model.zip")
    _use_threads(config)
    model = _algo_class(config).load(run_dir / "model.zip", env=env, device="cpu")
    if with_buffer and config.algo in _OFF_POLICY and (run_dir / "replay_buffer.pkl").exists():
        model.load_replay_buffer(run_dir / "replay_buffer.pkl")
    return _share_compiled(model, config)


def continue_training(
    run_dir: str | Path,
    out: str | Path,
    *,
    env_kwargs: dict[str, Any] | None = None,
    fraction: float = 0.05,
    steps: int | None = None,
    seed: int | None = None,
    learning_rate: float | dict[str, Any] | None = None,
    progress: bool = False,
) -> Path:
    """Continue a saved run on another environment ("RL-adapt") and save it to ``out``.

    The weights, optimiser states and (off-policy) the replay buffer are restored; training goes
    on for ``steps`` environment steps, default ``fraction`` of the original run's steps (thesis:
    5 %). The learning rate goes on along the run's own schedule (a constant stays constant; a
    decayed one stays near its end), or follows ``learning_rate`` (a number or a
    :func:`learning_rate_schedule` description) over the continued steps. Cached like
    :func:`train`: a finished adaptation of the same parent and settings in ``out`` is reused.
    """
    if not np.isfinite(fraction) or fraction <= 0:
        raise ValueError(f"fraction must be a positive number, got {fraction!r}")
    base = load_config(run_dir)
    n = int(steps) if steps is not None else max(1, int(round(fraction * base.steps)))
    cfg = RLConfig.from_dict(base.to_dict())
    cfg.env_kwargs = {**base.env_kwargs, **(env_kwargs or {})}
    cfg.steps = n
    if seed is not None:
        cfg.seed = int(seed)
    out = Path(out)
    tag = {"parent": str(Path(run_dir).resolve()), "adapt_steps": n, "env_kwargs": cfg.env_kwargs, "seed": cfg.seed}
    if learning_rate is not None:
        rate = learning_rate_schedule(learning_rate, n) if isinstance(learning_rate, dict) else None
        if rate is None and not (np.isfinite(learning_rate) and learning_rate > 0):
            raise ValueError(f"learning_rate must be a positive number or a schedule, got {learning_rate!r}")
        tag["learning_rate"] = learning_rate
    if (out / "run.json").exists():
        saved = json.loads((out / "run.json").read_text())
        if saved.get("adapt") == tag and saved.get("finished"):
            return out
        raise FileExistsError(f"{out} holds a different adaptation ({saved.get('adapt')}); choose another directory")
    env = make_training_env(cfg)
    model = load(run_dir, env=env, with_buffer=True)
    model.set_random_seed(cfg.seed)
    if learning_rate is not None:
        # SB3's progress runs on from n_old / (n_old + n) to 0 in this call: map it to 1 -> 0
        start = n / (model.num_timesteps + n)
        model.lr_schedule = (
            (lambda p: rate(min(1.0, p / start))) if rate is not None else (lambda p: float(learning_rate))
        )
    cur = _curriculum(cfg, model)  # goes on where the schedule stood (usually: finished, the full box)
    # the policy it starts from is a candidate too: assessed on the new system like the others
    every = max(1, min(cfg.keep_best["every"], n // 3)) if cfg.keep_best else None
    best = _keep_best(cfg, every=every, assess_at_start=True)
    cb, bar = _progress(progress)
    callbacks = [c for c in (cb, cur, best) if c is not None]
    t0 = time.perf_counter()
    model.learn(n, callback=callbacks or None, progress_bar=bar, reset_num_timesteps=False)
    selection = best.summary() if best is not None else None
    wall = time.perf_counter() - t0
    save(model, out, cfg, wall_s=wall, parent=str(run_dir), extra={"adapt": tag, "selection": selection})
    return out


def evaluate(model, config: RLConfig, n_episodes: int = 5, **env_overrides) -> tuple[float, float]:
    """Mean and standard deviation of the return of the deterministic policy
    (SB3's ``evaluate_policy``) on ``config``'s environment with ``env_overrides``."""
    from stable_baselines3.common.evaluation import evaluate_policy

    env = make_env(config, **env_overrides)
    return evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True)


class PolicyController:
    """A trained policy as a controller of the toolbox's protocol (``reset``, ``__call__``, ``stats``).

    Parameters
    ----------
    model : SB3 model
        Anything with ``predict(obs, deterministic=True)``.
    observe : callable
        Plant state ``x`` -> the policy's observation (e.g. :func:`ocrl.learning.envs.swingup_observation`).
    u_scale : array_like
        Physical control per unit action (the environment's action scaling, e.g. 150 N).
    deterministic : bool
        Play the mean action (assessment) or sample (exploration).

    Notes
    -----
    ``stats`` hold :data:`ocrl.ocp.controller.STANDARD_STATS` (a policy has no preparation phase and
    no solver). A measurement with NaN or inf entries is data: a policy has no model to predict
    with, so each missing entry keeps its last finite value (``stats["measurement"]``:
    ``"partial"`` or ``"missing"``); with nothing known yet the call acts on zeros in their place.
    """

    def __init__(self, model, observe: Callable[[np.ndarray], np.ndarray], u_scale, deterministic: bool = True):
        self.model = model
        self.observe = observe
        self.u_scale = np.atleast_1d(np.asarray(u_scale, float))
        self.deterministic = bool(deterministic)
        self._held: np.ndarray | None = None
        self._stats: dict[str, Any] = self._blank("not called")

    @staticmethod
    def _blank(status: str) -> dict[str, Any]:
        return {"status": status, "success": True, "iterations": 0, "restored": False, "deadline_miss": False,
                "measurement": "ok", "feedback_ms": 0.0, "feedback_cpu_ms": 0.0, "preparation_ms": 0.0,
                "preparation_cpu_ms": 0.0}

    def reset(self, x0=None) -> None:
        self._held = None if x0 is None else np.asarray(x0, float).copy()
        self._stats = self._blank("reset")

    def __call__(self, x, t: float = 0.0) -> np.ndarray:
        t0, c0 = time.perf_counter(), time.process_time()
        x = np.asarray(x, float)
        if x.ndim != 1:
            raise ValueError(f"PolicyController: the state must be a vector, got shape {x.shape}")
        bad = ~np.isfinite(x)
        measurement = "ok"
        if bad.any():
            measurement = "missing" if bad.all() else "partial"
            held = self._held if self._held is not None and self._held.shape == x.shape else np.zeros_like(x)
            x = np.where(bad, held, x)
        self._held = x.copy()
        a, _ = self.model.predict(self.observe(x), deterministic=self.deterministic)
        u = np.clip(np.asarray(a, float).reshape(-1), -1.0, 1.0) * self.u_scale
        self._stats = {
            **self._blank("ok"),
            "measurement": measurement,
            "feedback_ms": 1e3 * (time.perf_counter() - t0),
            "feedback_cpu_ms": 1e3 * (time.process_time() - c0),
        }
        return u

    @property
    def stats(self) -> dict[str, Any]:
        return self._stats
