"""The system, the task and the mismatch knob of a mismatch study, as JSON-able data.

Every worker process rebuilds the System and the OCP from this data (CasADi functions are not
sent between processes), and the data is what the cell files record as their configuration.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np

__all__ = ["MismatchProblem", "Knob", "PROBLEMS", "get_problem", "cart_pendulum_swingup"]

#: ``PlantOptions`` fields a knob may set (``plant.<field>`` or ``plant.<field>:<joint>``).
PLANT_FIELDS = ("viscous", "coulomb", "delay", "spring")


@dataclass(frozen=True)
class Knob:
    """What differs between the controllers' model and the plant.

    ``name`` is either a parameter of the System (``"damping:joint2"``, ``"payload"``, ``"mu"``):
    the plant gets the value in its ``p``, the models keep ``nominal``; or a plant option
    ``"plant.<field>"`` / ``"plant.<field>:<joint>[*<factor>],..."`` with ``<field>`` one of
    ``viscous``, ``coulomb``, ``delay``, ``spring``: structure the model does not have at all.
    """

    name: str

    @property
    def is_parameter(self) -> bool:
        return not self.name.startswith("plant.")

    def joint_weights(self) -> tuple[tuple[str, float], ...]:
        """``((joint, factor), ...)`` of a plant-option knob (``()``: every joint, or not per joint)."""
        spec = self.name[len("plant."):]
        _, _, joints = spec.partition(":")
        out = []
        for part in (j.strip() for j in joints.split(",") if j.strip()):
            joint, star, factor = part.partition("*")
            try:
                w = float(factor) if star else 1.0
            except ValueError:
                raise ValueError(f"knob {self.name!r}: {part!r} is not <joint> or <joint>*<factor>") from None
            if not (joint and math.isfinite(w)):
                raise ValueError(f"knob {self.name!r}: {part!r} is not <joint> or <joint>*<factor>")
            out.append((joint, w))
        return tuple(out)

    def plant_options(self, value: float):
        """The :class:`~ocrl.models.PlantOptions` of a plant-option knob at ``value`` (``None`` for parameters).

        ``plant.<field>:<joint>*<factor>,...`` gives every listed joint ``factor * value`` (so one
        knob moves the cart's and the pendulum's friction together). Coulomb friction is
        integrated with ``method="implicit-friction"`` (its smoothed ``tanh(2000 qd)`` is stiff
        near rest, where RK4 at the controllers' sampling oscillates); a spring is ``value`` N m/rad
        (N/m) towards ``q = 0``.
        """
        from ocrl.models import PlantOptions

        if self.is_parameter:
            return None
        spec = self.name[len("plant."):]
        fld, _, _ = spec.partition(":")
        if fld not in PLANT_FIELDS:
            raise ValueError(f"knob {self.name!r}: plant field must be one of {PLANT_FIELDS}, got {fld!r}")
        joints = self.joint_weights()
        if fld == "delay":
            if joints:
                raise ValueError(f"knob {self.name!r}: a delay is not per joint")
            return PlantOptions(delay=float(value))
        if fld == "spring":
            if not joints:
                raise ValueError(f"knob {self.name!r}: a spring needs its joint(s): plant.spring:<joint>")
            return PlantOptions(spring=[(j, w * float(value), 0.0) for j, w in joints])
        amount = {j: w * float(value) for j, w in joints} if joints else float(value)
        if fld == "coulomb":
            return PlantOptions(coulomb=amount, method="implicit-friction")
        return PlantOptions(**{fld: amount})


@dataclass(frozen=True)
class MismatchProblem:
    """A robot and a regulation / swing-up task: quadratic cost to a goal state from ``x0``.

    Parameters
    ----------
    robot : str
        A built-in system (:func:`ocrl.models.list_systems`), an example-robot-data name or a
        URDF path (then :func:`ocrl.models.from_urdf` with ``actuated``, ``u_max``, ``params``).
    x0 : sequence of float
        Initial state (also the closed loops' start).
    goal : sequence of float, optional
        The state the cost pulls to (default: zeros).
    horizon, dt : float
        Horizon of the OCP and of every closed loop (s), sampling time (s).
    q_weights, r_weights : sequence of float, optional
        Diagonals of the stage weights (default: ones, 0.01).
    actuated, u_max, params : optional
        Passed to :func:`~ocrl.models.from_urdf` (URDF robots only). A parameter knob is added
        to ``params`` when missing.
    gamma : float
        Discount per sample.
    rti_horizon : float, optional
        Prediction horizon of the RTI methods (default: ``horizon``; a shorter one keeps the
        per-sample QP small). The closed loops always last ``horizon``.
    factory : str, optional
        ``"module:function"``: a function ``(knob_name) -> (System, OCP)`` to use instead of the
        fields above (for problems the fields cannot say; the OCP needs a ``QuadraticCost``; its
        own horizon and sampling time are used, ``rti_horizon`` still applies).
    label : str, optional
        Name in titles and reports.
    """

    robot: str = ""
    x0: tuple[float, ...] = ()
    goal: tuple[float, ...] | None = None
    horizon: float = 4.0
    dt: float = 0.02
    q_weights: tuple[float, ...] | None = None
    r_weights: tuple[float, ...] | None = None
    actuated: tuple[str, ...] | None = None
    u_max: tuple[float, ...] | None = None
    params: tuple[str, ...] = ()
    gamma: float = 1.0
    rti_horizon: float | None = None
    factory: str | None = None
    label: str | None = None

    def __post_init__(self) -> None:
        for name in ("x0", "goal", "q_weights", "r_weights", "actuated", "u_max", "params"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, tuple):
                object.__setattr__(self, name, tuple(value))
        if self.factory is None:
            if not self.robot:
                raise ValueError("a MismatchProblem needs a robot (a system name, URDF path) or a factory")
            if not self.x0:
                raise ValueError(f"the problem on {self.robot!r} needs a start state x0")
        for name in ("horizon", "dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma!r}")

    @property
    def name(self) -> str:
        return self.label or self.robot or self.factory.rsplit(":", 1)[-1]

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MismatchProblem:
        return cls(**d)

    def with_overrides(self, **kw: Any) -> MismatchProblem:
        kw = {k: v for k, v in kw.items() if v is not None}
        return replace(self, **kw) if kw else self

    def build(self, knob: str | None = None):
        """``(system, ocp)``: the System (with the knob's parameter declared) and the nominal OCP."""
        return _build(_freeze(self.to_dict()), knob)


def _freeze(d):
    if isinstance(d, dict):
        return tuple(sorted((k, _freeze(v)) for k, v in d.items()))
    if isinstance(d, list | tuple):
        return tuple(_freeze(v) for v in d)
    return d


def _thaw(items) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in items}


@lru_cache(maxsize=8)
def _build(frozen, knob: str | None):
    from ocrl import models
    from ocrl.ocp import QuadraticCost
    from ocrl.ocp.problems import regulation_ocp

    spec = _thaw(frozen)
    if spec["factory"]:
        module, _, fn = spec["factory"].partition(":")
        try:
            factory = getattr(importlib.import_module(module), fn)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"problem factory {spec['factory']!r} cannot be imported: {exc}") from None
        system, ocp = factory(knob)
    else:
        robot = spec["robot"]
        if robot in models.list_systems():
            system = models.get_system(robot)
        else:
            params = list(spec["params"] or [])
            if knob is not None and Knob(knob).is_parameter and knob not in params:
                params.append(knob)
            system = models.from_urdf(robot, actuated=spec["actuated"], u_max=spec["u_max"], params=params)
        x0 = np.asarray(spec["x0"], float)
        if x0.shape != (system.nx,):
            raise ValueError(f"x0 needs {system.nx} entries for {system.name} ({system.state_names}), got {x0.size}")
        ocp = regulation_ocp(system, x0, spec["horizon"], spec["dt"], goal=spec["goal"], q_weights=spec["q_weights"],
                             r_weights=spec["r_weights"], gamma=spec["gamma"])
    if knob is not None and Knob(knob).is_parameter and knob not in system.param_names:
        raise ValueError(f"knob {knob!r} is not a parameter of {system.name} (parameters: "
                         f"{list(system.param_names)}); use a plant option 'plant.<field>' or declare it")
    if not isinstance(ocp.cost, QuadraticCost):
        raise ValueError("the problem's OCP needs a QuadraticCost: the closed loops are scored with it")
    return system, ocp


def cart_pendulum_swingup(knob: str | None = None):
    """The cart-pendulum swing-up (:func:`ocrl.ocp.problems.swingup.swingup_ocp`) as a study problem."""
    from ocrl import models
    from ocrl.ocp.problems.swingup import swingup_ocp

    return models.get_system("cart_pendulum"), swingup_ocp(0.0)


#: Named problems of the CLI: the acrobot (example-robot-data's double pendulum driven at joint2,
#: +-2 N m, from hanging to upright in 4 s) and the cart-pendulum swing-up (RTI predicting 3 s,
#: as in the regret study).
PROBLEMS: dict[str, MismatchProblem] = {
    "acrobot": MismatchProblem(robot="double_pendulum", actuated=("joint2",), u_max=(2.0,),
                               x0=(math.pi, 0.0, 0.0, 0.0), horizon=4.0, dt=0.02,
                               q_weights=(10.0, 10.0, 0.1, 0.1), r_weights=(0.01,), label="acrobot"),
    "cart_pendulum": MismatchProblem(factory="ocrl.benchmarks.mismatch.problem:cart_pendulum_swingup",
                                     horizon=5.0, dt=0.05, rti_horizon=3.0, label="cart_pendulum"),
}


def get_problem(name: str) -> MismatchProblem:
    """A named problem of :data:`PROBLEMS`; ``ValueError`` listing them otherwise."""
    try:
        return PROBLEMS[name]
    except KeyError:
        raise ValueError(f"unknown problem {name!r}; named problems: {', '.join(PROBLEMS)} "
                         "(or give --robot and --x0 for any system or example-robot-data robot)") from None
