"""Profiles of the regret study: which methods, friction values, seeds and RL budget.

The NMPC methods and OC are deterministic and always run with seed 0 alone; ``seeds`` is the
number of training seeds of the stochastic methods ``RL`` and ``RL-adapt``. What each profile
costs, measured, is on the study page (``benchmarks/studies/swingup/README.md``, "Quick profile
measured").
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

from ocrl.benchmarks.studies.swingup.methods import DEFAULT_METHODS, LEARNED_METHODS, METHODS, check_methods
from ocrl.benchmarks.studies.swingup.variants import check_variant

__all__ = ["Profile", "PROFILES", "get_profile", "parse_mu_range", "mu_grid"]


def mu_grid(start: float, stop: float, step: float) -> tuple[float, ...]:
    """``start, start + step, ..., stop`` (``stop`` included when on the grid), rounded to 6 decimals."""
    n = math.floor((stop - start) / step + 1e-9) + 1
    return tuple(round(start + i * step, 6) for i in range(max(n, 0)))


@dataclass(frozen=True)
class Profile:
    """A study configuration.

    Attributes
    ----------
    name : str
        ``smoke``, ``quick``, ``paper`` (or ``custom`` after overrides).
    mu : tuple of float
        Pendulum friction values (N s m^-2), increasing.
    methods : tuple of str
        Methods to run (names of :data:`~ocrl.benchmarks.studies.swingup.methods.METHODS`; default
        the thesis's seven, :data:`~ocrl.benchmarks.studies.swingup.methods.DEFAULT_METHODS`).
    seeds : int
        Seeds of the stochastic methods (``RL``, ``RL-adapt``, ``NMPC-learned``,
        ``NMPC-learned-adapt``); the others use seed 0 only.
    rl_steps : int or None
        RL training budget at mu = 0 in environment steps (``RL-adapt`` adds ``adapt_fraction`` of it).
    rl_schedule_steps : int or None
        The run the learner's learning-rate decay and start curriculum are laid out for (default:
        ``rl_steps``). With ``rl_steps`` below it, training is the first ``rl_steps`` steps of that
        run, step for step.
    rl_algo : str
        RL algorithm of :func:`ocrl.benchmarks.studies.swingup.rl.train_swingup`.
    rl_variant : str
        How it is trained: a name of :data:`ocrl.benchmarks.studies.swingup.rl.TRAINING_VARIANTS`
        (implementation, environments stepped together, updates per step).
    adapt_fraction : float
        Extra experience of ``RL-adapt`` relative to ``rl_steps`` (thesis: 5 %).
    duration : float
        Closed-loop / assessment length in s.
    learned_samples : int
        Plant samples the learned methods collect for their residual (``duration / 0.05`` per
        exploration episode).
    """

    name: str
    mu: tuple[float, ...]
    methods: tuple[str, ...] = DEFAULT_METHODS
    seeds: int = 1
    rl_steps: int | None = None
    rl_schedule_steps: int | None = None
    rl_algo: str = "sac"
    rl_variant: str = "sb3"
    adapt_fraction: float = 0.05
    duration: float = 5.0
    learned_samples: int = 1000

    def validate(self) -> Profile:
        """Check the values; raise ``ValueError`` with a clear message. Returns ``self``."""
        check_methods(self.methods)
        if not self.mu:
            raise ValueError("empty mu range: no friction values to run")
        if any(not math.isfinite(m) or m < 0 for m in self.mu):
            raise ValueError(f"friction values must be finite and >= 0, got {list(self.mu)}")
        if list(self.mu) != sorted(set(self.mu)):
            raise ValueError(f"friction values must be increasing without repeats, got {list(self.mu)}")
        if not isinstance(self.seeds, int) or self.seeds < 1:
            raise ValueError(f"seeds must be an integer >= 1, got {self.seeds!r}")
        if any(m in ("RL", "RL-adapt") for m in self.methods):
            if self.rl_steps is None or self.rl_steps < 1:
                raise ValueError(f"profile {self.name!r} sets no RL budget (rl_steps); pass --rl-steps N")
        if self.rl_schedule_steps is not None and (
            isinstance(self.rl_schedule_steps, bool) or not isinstance(self.rl_schedule_steps, int)
            or self.rl_schedule_steps < 1
        ):
            raise ValueError(f"rl_schedule_steps must be an integer >= 1, got {self.rl_schedule_steps!r}")
        if set(LEARNED_METHODS) & set(self.methods) and (
            isinstance(self.learned_samples, bool) or not isinstance(self.learned_samples, int)
            or self.learned_samples < 1
        ):
            raise ValueError(f"learned_samples must be an integer >= 1, got {self.learned_samples!r}")
        check_variant(self.rl_variant)
        if not (0 < self.adapt_fraction <= 1):
            raise ValueError(f"adapt_fraction must be in (0, 1], got {self.adapt_fraction}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be positive, got {self.duration}")
        return self

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = asdict(self)
        d["mu"] = list(self.mu)
        d["methods"] = list(self.methods)
        return d

    def with_overrides(self, **kw: Any) -> Profile:
        """A copy with the non-``None`` keyword values replaced."""
        kw = {k: v for k, v in kw.items() if v is not None}
        return replace(self, **kw) if kw else self


# --- the three profiles ------------------------------------------------------------------------
# RL budgets (environment steps at mu = 0). paper uses the target budget of 300 000 steps.
SMOKE_RL_STEPS = 2_000
PAPER_RL_STEPS = 300_000
# quick trains the default learner of ocrl.benchmarks.studies.swingup.rl (its learning rate decaying
# over 100 000 steps, the curriculum over 50 000) and stops it at 70 000 steps: the first 70 000
# steps of the 100 000-step run, step for step. In the 100 000-step runs of
# benchmarks/perf_rl_backends.py (3 seeds) the policy kept came at 51k, 65k and 54k steps, none later.
QUICK_RL_STEPS = 70_000
QUICK_RL_SCHEDULE_STEPS = 100_000
# How quick trains RL: SBX (SB3's SAC on JAX) on the compiled plant step, its updates four at a time
# (as many as SB3's), the fastest variant that learns as SB3 does (benchmarks/perf_rl_backends.py;
# the study page's "Faster training?").
QUICK_RL_VARIANT = "sbx-compiled-plant-train-freq-4-utd1"

PROFILES: dict[str, Profile] = {
    # CI, <= 3 min: every method at two friction values, two RL seeds, tiny RL budget.
    "smoke": Profile(name="smoke", mu=(0.0, 0.1), seeds=2, rl_steps=SMOKE_RL_STEPS),
    # The README's main job: 6 friction values 0..0.2 (step 0.04, the thesis's break-even 0.04 on
    # the grid; RL-adapt cells are per mu and seed), 2 RL seeds.
    "quick": Profile(name="quick", mu=mu_grid(0.0, 0.2, 0.04), seeds=2, rl_steps=QUICK_RL_STEPS,
                     rl_schedule_steps=QUICK_RL_SCHEDULE_STEPS, rl_variant=QUICK_RL_VARIANT),
    # The thesis's study: 21 friction values 0..0.2 (step 0.01), 50 RL seeds.
    "paper": Profile(name="paper", mu=mu_grid(0.0, 0.2, 0.01), methods=METHODS, seeds=50, rl_steps=PAPER_RL_STEPS),
}


def get_profile(name: str) -> Profile:
    """The named profile; ``ValueError`` listing the valid names otherwise."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; choose one of {', '.join(PROFILES)}") from None


def parse_mu_range(text: str) -> tuple[float, ...]:
    """Parse ``START:STOP:STEP`` (``STOP`` included), a comma list ``0,0.05,0.1`` or one value.

    Raises
    ------
    ValueError
        For non-numbers, a non-positive step, ``STOP < START``, negative or non-finite values.
    """
    text = text.strip()
    try:
        if ":" in text:
            parts = text.split(":")
            if len(parts) != 3:
                raise ValueError
            start, stop, step = (float(p) for p in parts)
        else:
            values = tuple(float(p) for p in text.split(",") if p.strip())
    except ValueError:
        raise ValueError(f"invalid mu range {text!r}: use START:STOP:STEP (e.g. 0:0.2:0.01) or a comma list") from None
    if ":" in text:
        if not all(math.isfinite(v) for v in (start, stop, step)):
            raise ValueError(f"invalid mu range {text!r}: values must be finite")
        if step <= 0:
            raise ValueError(f"invalid mu range {text!r}: STEP must be > 0")
        if stop < start:
            raise ValueError(f"empty mu range {text!r}: STOP < START")
        values = mu_grid(start, stop, step)
    if not values:
        raise ValueError(f"empty mu range {text!r}")
    if any(not math.isfinite(v) or v < 0 for v in values):
        raise ValueError(f"invalid mu range {text!r}: friction must be finite and >= 0")
    return tuple(sorted({round(v, 6) for v in values}))
