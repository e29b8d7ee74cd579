"""Learning residual dynamics inside the controller: collect, fit, gate, redeploy.

The controller (an NMPC, with or without an MHE) is built once on a learned model
(:meth:`ocrl.models.System.with_residual`); each round of :class:`ResidualLearner` runs it on the
plant with exploration noise on its controls, fits the residual on every transition so far,
checks the fit on data it was not trained on (the *gate*), and deploys the new weights as
parameters (``set_parameters``: no rebuild). When the residual predicts the held-out data worse
than the nominal model does, the controller falls back to the nominal model (the residual's zero
weights) and the fallback is counted.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ocrl.models.residual_system import ResidualSystem, residual_targets
from ocrl.ocp.controller import ControllerBase, check_controller

__all__ = ["ExploringController", "ResidualLearner", "ResidualRound", "Transitions", "prediction_error",
           "deploy_parameters"]


class ExploringController(ControllerBase):
    """``u = clip(controller(x) + N(0, std^2), u_min, u_max)``: a controller with exploration noise.

    Parameters
    ----------
    controller : Controller
        Any controller of the protocol with control bounds (``u_min``, ``u_max``).
    std : float or array_like
        Standard deviation of the noise, as a fraction of each control's range ``u_max - u_min``
        (absolute when a range is infinite), ``>= 0``.
    seed : int
        Seed of the noise (reseeded by :meth:`reset` with ``seed + episode``).
    """

    handles_missing = True

    def __init__(self, controller, std=0.05, seed: int = 0) -> None:
        check_controller(controller)
        nu = int(controller.nu)
        lo = np.broadcast_to(np.asarray(getattr(controller, "u_min", -np.inf), float), (nu,)).copy()
        hi = np.broadcast_to(np.asarray(getattr(controller, "u_max", np.inf), float), (nu,)).copy()
        std = np.broadcast_to(np.asarray(std, float), (nu,)).copy()
        if not (np.all(np.isfinite(std)) and np.all(std >= 0)):
            raise ValueError(f"exploration std must be finite and >= 0, got {std}")
        super().__init__(nu, None, lo, hi)
        rng = hi - lo
        self.sigma = np.where(np.isfinite(rng), std * rng, std)
        self.controller, self.seed, self._episode = controller, int(seed), 0
        self._rng = np.random.default_rng(self.seed)

    @property
    def ocp(self):
        return getattr(self.controller, "ocp", None)

    def predicted_state(self):
        pred = getattr(self.controller, "predicted_state", None)
        return pred() if callable(pred) else None

    def set_parameters(self, p) -> None:
        self.controller.set_parameters(p)

    def _reset(self, x0) -> None:
        self._rng = np.random.default_rng([self.seed, self._episode])
        self._episode += 1
        self.controller.reset(x0)

    def _compute(self, x: np.ndarray, t: float) -> np.ndarray:
        u = np.asarray(self.controller(x, t), float)
        st = dict(self.controller.stats)
        noise = self.sigma * self._rng.standard_normal(self.nu)
        extra = {k: v for k, v in st.items() if k not in ("status", "success", "iterations")
                 and not k.endswith("_ms")}
        self.set_status(st.get("status", "solved"), bool(st.get("success", True)), int(st.get("iterations", 0)),
                        **extra, exploration=noise.tolist())
        self.set_phase_times(**{k: float(v) for k, v in st.items() if k.endswith("_ms") and np.isscalar(v)})
        return np.clip(u + noise, self.u_min, self.u_max)


@dataclass
class Transitions:
    """Plant transitions ``(x_k, u_k) -> x_{k+1}`` over a sampling time ``dt``, in arrival order."""

    dt: float
    X: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    U: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    Xn: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    round: np.ndarray = field(default_factory=lambda: np.zeros(0, int))

    def __len__(self) -> int:
        return int(len(self.round))

    def add(self, X, U, Xn, round_: int) -> None:
        """Append transitions (rows with a non-finite entry are dropped)."""
        X, U, Xn = (np.atleast_2d(np.asarray(a, float)) for a in (X, U, Xn))
        keep = np.all(np.isfinite(X), 1) & np.all(np.isfinite(U), 1) & np.all(np.isfinite(Xn), 1)
        X, U, Xn = X[keep], U[keep], Xn[keep]
        if len(self) == 0:
            self.X, self.U, self.Xn = X, U, Xn
        else:
            self.X, self.U, self.Xn = np.vstack([self.X, X]), np.vstack([self.U, U]), np.vstack([self.Xn, Xn])
        self.round = np.concatenate([self.round, np.full(len(X), int(round_))])

    def add_closed_loop(self, result, round_: int) -> int:
        """Append the transitions of a :class:`~ocrl.ocp.closed_loop.ClosedLoopResult` (its plant
        states, exactly measured, and applied controls); returns how many."""
        x, u = np.asarray(result.x), np.asarray(result.u)
        n = min(len(u), len(x) - 1)
        before = len(self)
        self.add(x[:n], u[:n], x[1 : n + 1], round_)
        return len(self) - before

    def select(self, mask) -> Transitions:
        return Transitions(self.dt, self.X[mask], self.U[mask], self.Xn[mask], self.round[mask])


def prediction_error(system, data: Transitions, p, substeps: int = 1, scale=None) -> float:
    """Mean squared one-step prediction error of ``system``'s discrete map (``substeps`` RK4 steps
    and its residual, parameters ``p``) on ``data``, each state entry divided by ``scale``
    (default: the standard deviation of the data's increments ``x_{k+1} - x_k``, floored)."""
    if len(data) == 0:
        return float("nan")
    F = system.rk4(data.dt, substeps).map(len(data))
    pred = np.asarray(F(data.X.T, data.U.T, np.repeat(np.asarray(p, float)[:, None], len(data), 1))).T
    if scale is None:
        scale = np.maximum(np.std(data.Xn - data.X, axis=0), 1e-9)
    return float(np.mean(((pred - data.Xn) / scale) ** 2))


def deploy_parameters(controller, p) -> None:
    """Hand the model parameters ``p`` to ``controller``: ``set_parameters`` of the controller,
    and for an adaptive one (:class:`~ocrl.estimation.AdaptiveController`) its estimator's fixed
    parameters too (the estimated ones stay the estimator's)."""
    inner = controller
    while inner is not None:
        est = getattr(inner, "estimator", None)
        if est is not None and hasattr(est, "set_fixed_parameters"):
            est.set_fixed_parameters(p)
            inner.controller.set_parameters(p)
            return
        nxt = getattr(inner, "controller", None)
        if nxt is None:
            inner.set_parameters(p)
            return
        inner = nxt


@dataclass
class ResidualRound:
    """One round of :class:`ResidualLearner`: what was collected, fitted and deployed."""

    round: int
    samples: int  # plant samples collected so far (all rounds)
    collect_cost: float | None
    collect_outcome: dict | None
    fit: dict | None
    error_nominal: float
    error_learned: float
    accepted: bool  # False: the fit was refused and the nominal model deployed (a fallback)
    deployed_worse: bool | None  # the deployed residual predicted this round worse than nominal
    seconds: float
    evaluation: dict | None = None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class ResidualLearner:
    """Learn a residual of the model inside a controller from closed-loop data on the plant.

    Parameters
    ----------
    learned : ResidualSystem
        The controller's model (:meth:`ocrl.models.System.with_residual`); its residual's structure
        is what is fitted.
    controller : Controller
        Built on ``learned`` (an RTI or iNMPC on ``OCP.from_system(learned, ...)``, possibly inside
        an :class:`~ocrl.estimation.AdaptiveController`); new weights reach it through
        :func:`deploy_parameters`.
    run : callable
        ``run(controller, round) -> ClosedLoopResult``: one episode on the plant (the caller's
        plant, task, duration and seeds). It is called with the exploring controller for
        collection and, when ``evaluate`` is set, with the controller itself.
    p_nominal : array_like, optional
        The nominal parameters of the model (default ``learned.nominal.p0``).
    exploration_std : float
        Noise on the collected controls, a fraction of each control's range.
    substeps : int
        RK4 substeps of the nominal map the targets and the gate are computed with (the
        controller's).
    gate_margin : float
        The fit is deployed when its error on held-out transitions is below ``gate_margin`` times
        the nominal model's on the same data (1: any improvement).
    fit_options : dict
        Keywords of :meth:`ocrl.models.MLPResidual.fit` (epochs, lr, ...).
    seed : int
        Seed of the exploration and the fits.
    """

    def __init__(self, learned: ResidualSystem, controller, run: Callable, *, p_nominal=None,
                 exploration_std: float = 0.05, substeps: int = 1, gate_margin: float = 1.0,
                 fit_options: dict | None = None, seed: int = 0,
                 evaluate: bool = True) -> None:
        if not isinstance(learned, ResidualSystem):
            raise TypeError("learned must be a System with a residual (System.with_residual)")
        check_controller(controller)
        if not np.isfinite(gate_margin) or gate_margin <= 0:
            raise ValueError(f"gate_margin must be a positive number, got {gate_margin!r}")
        self.learned, self.controller, self.run = learned, controller, run
        self.p_nominal = learned.nominal.check_params(p_nominal)
        self.explorer = ExploringController(controller, exploration_std, seed)
        self.substeps, self.gate_margin = int(substeps), float(gate_margin)
        self.fit_options, self.seed, self.evaluate = dict(fit_options or {}), int(seed), bool(evaluate)
        self.data: Transitions | None = None
        self.history: list[ResidualRound] = []
        self.theta = learned.residual.zero_theta()
        self.fallbacks = 0
        self._candidate = learned.residual.copy()
        deploy_parameters(controller, self.parameters())

    def parameters(self, theta=None) -> np.ndarray:
        """The model parameters ``[p_nominal, theta]`` (default: the deployed weights)."""
        return self.learned.parameters(self.theta if theta is None else theta, self.p_nominal)

    @property
    def samples(self) -> int:
        return 0 if self.data is None else len(self.data)

    def errors(self, theta, data: Transitions) -> tuple[float, float]:
        """``(nominal, learned)``: the one-step prediction errors (:func:`prediction_error`, one
        scale) of the nominal model and of the residual ``theta`` on ``data``."""
        scale = np.maximum(np.std(data.Xn - data.X, axis=0), 1e-9)
        zero = self.learned.residual.zero_theta()
        e0 = prediction_error(self.learned, data, self.parameters(zero), self.substeps, scale)
        e1 = prediction_error(self.learned, data, self.parameters(theta), self.substeps, scale)
        return e0, e1

    def gate(self, theta, data: Transitions) -> tuple[bool, float, float]:
        """Whether ``theta`` predicts ``data`` (which it was not fitted on) better than the nominal
        model by the margin; returns ``(accepted, error_nominal, error_learned)``."""
        e0, e1 = self.errors(theta, data)
        return bool(np.isfinite(e1) and e1 < self.gate_margin * e0), e0, e1

    def fit(self, data: Transitions, seed: int):
        """Fit a fresh residual on ``data``; returns ``(theta, FitReport)``."""
        R = residual_targets(self.learned.nominal, data.X, data.U, data.Xn, data.dt, self.p_nominal, self.substeps)
        Z = self.learned.residual_input(data.X, data.U)
        report = self._candidate.fit(Z, R, seed=seed, **self.fit_options)
        return self._candidate.theta.copy(), report

    def step(self) -> ResidualRound:
        """One round: collect an episode with exploration; check the deployed residual on it (data
        it was not fitted on: ``deployed_worse`` when the nominal model predicts it better); fit
        on all data but a held-out fifth; deploy the fit if it predicts the held-out fifth better
        than the nominal model (the gate), else fall back to the nominal model (counted)."""
        t0 = time.perf_counter()
        k = len(self.history)
        result = self.run(self.explorer, k)
        new = Transitions(float(result.t[1] - result.t[0]))
        new.add_closed_loop(result, k)
        deployed_worse = None
        if np.any(self.theta != self.learned.residual.zero_theta()):
            ok, _, _ = self.gate(self.theta, new)
            deployed_worse = not ok
        if self.data is None:
            self.data = new
        else:
            self.data.add(new.X, new.U, new.Xn, k)
        rng = np.random.default_rng([self.seed, k])
        held = np.zeros(len(self.data), bool)
        held[rng.permutation(len(self.data))[: max(1, len(self.data) // 5)]] = True
        theta, rep = self.fit(self.data.select(~held), self.seed + k)
        accepted, e0, e1 = self.gate(theta, self.data.select(held))
        if accepted:
            self.theta = theta
        else:
            self.fallbacks += 1
            self.theta = self.learned.residual.zero_theta()
        deploy_parameters(self.controller, self.parameters())
        evaluation = None
        if self.evaluate:
            ev = self.run(self.controller, k)
            evaluation = {"cost": ev.cost, "outcome": ev.outcome, "failures": int(ev.failures)}
        rnd = ResidualRound(round=k, samples=self.samples, collect_cost=result.cost, collect_outcome=result.outcome,
                            fit=rep.to_dict(), error_nominal=e0, error_learned=e1, accepted=accepted,
                            deployed_worse=deployed_worse,
                            seconds=time.perf_counter() - t0, evaluation=evaluation)
        self.history.append(rnd)
        return rnd

    def learn(self, rounds: int, max_samples: int | None = None,
              progress: Callable | None = None) -> list[ResidualRound]:
        """Run ``rounds`` rounds (fewer when ``max_samples`` plant samples are reached)."""
        for _ in range(int(rounds)):
            if max_samples is not None and self.samples >= max_samples:
                break
            rnd = self.step()
            if progress is not None:
                progress(rnd)
        return self.history
