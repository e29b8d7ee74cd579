"""Structural plant options: what the real system has and the controller's model lacks.

The controller's model is ``System.ode`` (CasADi). The plant is ``System.simulate``
(Pinocchio's numeric ``aba``), optionally with the structural differences collected
here. Keeping them out of ``ode`` is deliberate: they are unknown structure to the
controller (thesis Ch. 3-5).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = ["PlantOptions"]

_METHODS = ("rk4", "implicit-friction", "RK45", "DOP853", "LSODA", "BDF", "Radau")


def _as_items(value, kind: str) -> tuple:
    if value is None:
        return ()
    if isinstance(value, Mapping):
        return tuple(sorted(value.items()))
    if isinstance(value, (int, float)):
        return (("*", float(value)),)
    try:
        return tuple(tuple(v) if not isinstance(v, (int, float)) else v for v in value)
    except TypeError as exc:  # pragma: no cover - defensive
        raise ValueError(f"{kind} must be a number, a mapping joint->value or pairs, got {value!r}") from exc


@dataclass(frozen=True)
class PlantOptions:
    """Differences of the simulated plant from the nominal model.

    Parameters
    ----------
    viscous : float or mapping joint name -> coefficient
        Extra viscous friction torque ``-b * qd`` (a number applies to every joint).
    coulomb : float or mapping joint name -> amplitude
        Coulomb friction ``-c * tanh(k * qd)`` with ``k = coulomb_k``.
    coulomb_k : float
        Sharpness of the smoothed Coulomb friction (thesis: 2000 s/rad).
    added_mass : mapping body (joint) name -> kg, or (name, kg, (x, y, z)) triples
        Point masses added to a body, at its centre of mass unless a local position is given.
    spring : sequence of (joint name, stiffness, rest angle)
        Torsion/linear springs ``-k (q - q0)`` (thesis App. B.2 hip springs).
    delay : float
        Control delay in seconds: the previous control acts for ``delay`` s of each step.
    method : str
        ``"rk4"`` (fixed step, ``substeps`` per call); ``"implicit-friction"`` (fixed step,
        semi-implicit Euler with the Coulomb friction linearly implicit: stable where the
        smoothed friction ``tanh(coulomb_k qd)`` is stiff, i.e. near rest, which RK4 is not);
        or a ``scipy.integrate.solve_ivp`` method (``"RK45"``, ``"LSODA"``, ``"BDF"``,
        ``"Radau"``...) with ``rtol``/``atol``.
    substeps : int or None
        RK4 substeps per ``simulate`` call; ``None`` uses the system's default.
    rtol, atol : float
        Tolerances of the adaptive methods.
    """

    viscous: object = 0.0
    coulomb: object = 0.0
    coulomb_k: float = 2000.0
    added_mass: object = ()
    spring: object = ()
    delay: float = 0.0
    method: str = "rk4"
    substeps: int | None = None
    rtol: float = 1e-8
    atol: float = 1e-10

    def __post_init__(self) -> None:
        object.__setattr__(self, "viscous", _as_items(self.viscous, "viscous"))
        object.__setattr__(self, "coulomb", _as_items(self.coulomb, "coulomb"))
        object.__setattr__(self, "added_mass", _as_items(self.added_mass, "added_mass"))
        object.__setattr__(self, "spring", tuple(tuple(s) for s in (self.spring or ())))
        if self.method not in _METHODS:
            raise ValueError(f"unknown integration method {self.method!r}; choose one of {_METHODS}")
        if not np.isfinite(self.delay) or self.delay < 0:
            raise ValueError(f"delay must be a finite number >= 0, got {self.delay!r}")
        if self.substeps is not None and int(self.substeps) < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps!r}")
        for name, k, *_ in self.spring:
            if not np.isfinite(k):
                raise ValueError(f"spring stiffness of {name!r} must be finite")

    @property
    def changes_model(self) -> bool:
        """Whether the options change the rigid-body model itself (added masses)."""
        return bool(self.added_mass)

    def joint_vector(self, items: tuple, joint_names: list[str], kind: str) -> np.ndarray:
        """Per-velocity-index vector from ``("*", c)`` or ``(joint, c)`` items."""
        out = np.zeros(len(joint_names))
        for name, val in items:
            if name == "*":
                out[:] = val
            elif name in joint_names:
                out[joint_names.index(name)] = val
            else:
                raise ValueError(f"{kind}: unknown joint {name!r}; joints are {joint_names}")
        return out
