"""Stable-Baselines3 callbacks: a tqdm progress bar and periodic assessment."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["TqdmCallback", "PeriodicAssessment"]


class TqdmCallback(BaseCallback):
    """A tqdm progress bar over the environment steps of one ``learn`` call (no ``rich`` needed)."""

    def __init__(self, desc: str = "training") -> None:
        super().__init__()
        self.desc = desc
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        total = self.locals.get("total_timesteps", 0) - self.model.num_timesteps
        self.bar = tqdm(total=max(total, 0), desc=self.desc, unit="step", dynamic_ncols=True, leave=False)

    def _on_step(self) -> bool:
        if self.bar is not None:
            self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


class PeriodicAssessment(BaseCallback):
    """Call ``assess(model) -> dict`` every ``every`` environment steps and keep the history.

    With ``stop_when(result) -> bool`` training stops at the first assessment that satisfies it
    (used to measure the steps a configuration needs to reach a target).
    """

    def __init__(
        self,
        assess: Callable[[Any], dict],
        every: int,
        stop_when: Callable[[dict], bool] | None = None,
    ) -> None:
        super().__init__()
        if int(every) < 1:
            raise ValueError(f"every must be >= 1 step, got {every!r}")
        self.assess = assess
        self.every = int(every)
        self.stop_when = stop_when
        self.history: list[dict] = []
        self._next = self.every

    def _on_step(self) -> bool:
        if self.model.num_timesteps < self._next:
            return True
        self._next += self.every
        res = {"steps": int(self.model.num_timesteps), **self.assess(self.model)}
        self.history.append(res)
        return not (self.stop_when is not None and self.stop_when(res))
