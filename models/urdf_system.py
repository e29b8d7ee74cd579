"""``from_urdf``: a :class:`~ocrl.models.System` from any URDF, Pinocchio model or example-robot-data name.

The System's symbolic ``ode`` (CasADi, for OCPs, NMPC and MHE) and its numeric ``simulate``
(``pinocchio.aba``, for the plant) come from the same Pinocchio model. The URDF's joint damping
is part of both; parameters named in ``params`` become entries of ``p`` that controllers and
estimators see (symbolic in ``ode``, numeric in ``simulate``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from ocrl.models.rbd import UnsupportedJointError, _parse_joint
from ocrl.models.robots import list_example_robots, load_example_robot
from ocrl.models.system import System

__all__ = ["from_urdf", "URDF_PARAMETERS", "MASS_FLOOR"]

log = logging.getLogger(__name__)

#: The parameter names ``from_urdf`` understands (``<joint>`` / ``<link>``: a name of the model).
URDF_PARAMETERS = ("damping:<joint>", "payload", "mass:<link>")
#: Declared lower bound of a ``"mass:<link>"`` parameter, as a fraction of the body's URDF mass. The
#: parameter scales the body's whole spatial inertia, so at zero the body has none (a leaf body's
#: joint then has no inertia and the dynamics divide by zero): the bound says "mass > 0" as a
#: closed bound. Any small positive fraction says so; an estimate near it means the model is wrong.
MASS_FLOOR = 1e-3


def _load(source) -> tuple[pin.Model, str]:
    if isinstance(source, pin.Model):
        return source.copy(), source.name or "robot"
    if not isinstance(source, str | Path):
        raise TypeError(f"source must be a URDF path, a pinocchio.Model or an example-robot-data name, "
                        f"got {type(source).__name__}")
    path = Path(source)
    if path.suffix.lower() == ".urdf" or path.exists():
        if not path.is_file():
            raise ValueError(f"URDF file {str(path)!r} does not exist")
        try:
            model = pin.buildModelFromUrdf(str(path))
        except Exception as exc:  # noqa: BLE001 - Pinocchio's parser errors, named with the file
            raise ValueError(f"could not parse URDF {str(path)!r}: {exc}") from exc
        return model, path.stem
    try:
        return load_example_robot(str(source)), str(source)
    except FileNotFoundError as exc:
        raise ValueError(f"{source!r} is not a URDF file, and example-robot-data is not installed") from exc
    except ValueError:
        raise ValueError(f"{source!r} is neither a URDF file nor an example-robot-data robot; robots are "
                         f"{list_example_robots()}") from None


def _bounds(values, n: int, what: str) -> np.ndarray:
    arr = np.asarray(values, float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ValueError(f"{what} needs 1 or {n} entries (one per actuated joint), got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr}")
    return arr


def _point_mass_inertia(lever: np.ndarray) -> np.ndarray:
    """The 6x6 spatial inertia of a unit point mass at ``lever`` (in the body's joint frame)."""
    return pin.Inertia(1.0, np.asarray(lever, float), np.zeros((3, 3))).matrix()


def from_urdf(
    source,
    *,
    actuated: Sequence[str] | None = None,
    u_max=None,
    u_min=None,
    params: Sequence[str] = (),
    name: str | None = None,
    payload_frame: str | None = None,
    payload: float = 0.0,
) -> System:
    """A System from a URDF, a ``pinocchio.Model`` or an example-robot-data robot name.

    Parameters
    ----------
    source : str, pathlib.Path or pinocchio.Model
        A URDF file, a Pinocchio model, or an example-robot-data name (``"double_pendulum"``,
        ``"ur5"``, ...; see :func:`ocrl.models.list_example_robots`).
    actuated : sequence of str, optional
        The joints driven by torque (or force), in the order of ``u``; default: all. The other
        joints are passive.
    u_max, u_min : float or array_like, optional
        Control bounds per actuated joint (a number: the same for all). Default ``u_max``: the
        URDF's effort limits; ``u_min`` defaults to ``-u_max``.
    params : sequence of str
        Model parameters that controllers and estimators see in ``p``, in this order:
        ``"damping:<joint>"`` (viscous damping, nominal value the URDF's ``<dynamics damping>``),
        ``"payload"`` (a point mass at the origin of ``payload_frame``, nominal ``payload``) and
        ``"mass:<link>"`` (the mass of the moving body that carries ``<link>``, its inertia
        scaled with it; Pinocchio merges links joined by fixed joints into one body, so this is
        the mass of all of them together). Their declared bounds (``System.p_min``): damping
        ``>= 0``, payload ``>= 0``, mass ``>= MASS_FLOOR`` times the body's URDF mass (a mass
        ``> 0``: at zero the body would have no inertia at all).
    name : str, optional
        The System's name (default: the robot's).
    payload_frame : str, optional
        Frame whose origin carries the payload (default: the model's last frame, e.g. UR5's
        ``tool0``; for example-robot-data's double pendulum that is ``link2`` at joint 2's axis,
        so give a frame or build the URDF with a tip frame where the load hangs at the tip).
    payload : float
        Nominal payload mass in kg (a parameter only when ``"payload"`` is in ``params``).

    Returns
    -------
    System
        ``x = [q, v]``, ``u`` the actuated joints' efforts (controls named ``tau_<joint>``),
        state bounds from the URDF's position limits (none where ``lower >= upper``, as
        example-robot-data writes "no limit"), the URDF's damping on every joint (constant, or
        a parameter), ``p0`` the parameters' nominal values.

    Raises
    ------
    ValueError
        An unknown source, joint, link or parameter; a zero or missing effort limit without
        ``u_max``; an unsupported joint (free-flyer, spherical, planar, continuous), named.

    Examples
    --------
    >>> from ocrl.models import from_urdf
    >>> acrobot = from_urdf("double_pendulum", actuated=["joint2"], u_max=[5.0], params=["damping:joint2"])
    >>> acrobot.nx, acrobot.nu, acrobot.param_names, acrobot.p0.tolist()
    (4, 1, ('damping:joint2',), [0.05])
    """
    model, robot = _load(source)
    joints = list(model.names)[1:]
    for i, jname in enumerate(joints, start=1):
        try:
            _parse_joint(model.joints[i])
        except UnsupportedJointError as exc:
            raise UnsupportedJointError(f"{robot}: joint {jname!r}: {exc}") from None
    nv = model.nv
    vidx = {j: model.joints[model.getJointId(j)].idx_v for j in joints}
    actuated = list(joints if actuated is None else actuated)
    if not actuated:
        raise ValueError(f"{robot}: no actuated joint given; joints are {joints}")
    for j in actuated:
        if j not in vidx:
            raise ValueError(f"{robot}: unknown actuated joint {j!r}; joints are {joints}")
    if len(set(actuated)) != len(actuated):
        raise ValueError(f"{robot}: actuated joints repeat: {actuated}")
    nu = len(actuated)
    if u_max is None:
        effort = np.array([model.effortLimit[vidx[j]] for j in actuated], float)
        bad = [j for j, e in zip(actuated, effort, strict=True) if not (np.isfinite(e) and e > 0)]
        if bad:
            raise ValueError(f"{robot}: joint(s) {bad} have no effort limit in the URDF (effort 0 or missing); "
                             "pass u_max=[...] (one bound per actuated joint)")
        u_max = effort
    u_max = _bounds(u_max, nu, "u_max")
    u_min = -u_max if u_min is None else _bounds(u_min, nu, "u_min")
    if np.any(u_min >= u_max):
        raise ValueError(f"{robot}: need u_min < u_max for every actuated joint, got {u_min} and {u_max}")

    # parameters
    params = list(params)
    if len(set(params)) != len(params):
        raise ValueError(f"{robot}: parameters repeat: {params}")
    damping = np.array(model.damping, float).copy()
    damp_param: dict[int, int] = {}  # velocity index -> parameter index
    p0: list[float] = []
    p_min: list[float] = []  # the declared physical bounds (see the docstring)
    terms = []
    frames = [f.name for f in model.frames]
    for k, pname in enumerate(params):
        kind, _, arg = str(pname).partition(":")
        if kind == "damping" and arg:
            if arg not in vidx:
                raise ValueError(f"{robot}: parameter {pname!r}: unknown joint {arg!r}; joints are {joints}")
            damp_param[vidx[arg]] = k
            p0.append(float(damping[vidx[arg]]))
            p_min.append(0.0)
        elif kind == "payload" and not arg:
            fname = payload_frame or frames[-1]
            if not model.existFrame(fname):
                raise ValueError(f"{robot}: payload_frame {fname!r} is not a frame; frames are {frames}")
            frame = model.frames[model.getFrameId(fname)]
            body = int(frame.parentJoint)
            if body < 1:
                raise ValueError(f"{robot}: payload_frame {fname!r} is fixed to the world; pick a moving link's frame")
            terms.append((k, body, 0.0, _point_mass_inertia(frame.placement.translation)))
            if payload < 0 or not np.isfinite(payload):
                raise ValueError(f"{robot}: payload must be a finite mass >= 0 kg, got {payload!r}")
            p0.append(float(payload))
            p_min.append(0.0)
        elif kind == "mass" and arg:
            if not model.existFrame(arg) or model.frames[model.getFrameId(arg)].type != pin.FrameType.BODY:
                links = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
                raise ValueError(f"{robot}: parameter {pname!r}: unknown link {arg!r}; links are {links}")
            body = int(model.frames[model.getFrameId(arg)].parentJoint)
            if body < 1:
                raise ValueError(f"{robot}: parameter {pname!r}: link {arg!r} is fixed to the world")
            m0 = float(model.inertias[body].mass)
            if not m0 > 0:
                raise ValueError(f"{robot}: parameter {pname!r}: the body of {arg!r} has no mass to scale")
            terms.append((k, body, m0, model.inertias[body].matrix() / m0))
            p0.append(m0)
            p_min.append(MASS_FLOOR * m0)
        else:
            raise ValueError(f"{robot}: unknown parameter {pname!r}; known kinds are {list(URDF_PARAMETERS)}")
    if payload and "payload" not in params:
        raise ValueError(f"{robot}: payload={payload} needs 'payload' in params (or add it to the plant with "
                         "PlantOptions(added_mass=...))")
    if np.any(np.asarray(model.friction) != 0):
        log.warning("%s: the URDF's joint friction %s is not modelled (Coulomb friction can be given to the plant "
                    "with PlantOptions(coulomb=...))", robot, np.asarray(model.friction).tolist())

    control_of = {vidx[j]: n for n, j in enumerate(actuated)}  # velocity index -> entry of u

    def actuation(q, v, u, p, cat):
        tau = []
        for i in range(nv):
            t = -(p[damp_param[i]] if i in damp_param else damping[i]) * v[i]
            tau.append(t + u[control_of[i]] if i in control_of else t)
        return cat(tau)

    lo, hi = np.array(model.lowerPositionLimit, float), np.array(model.upperPositionLimit, float)
    given = np.isfinite(lo) & np.isfinite(hi) & (lo < hi)
    x_min = np.concatenate([np.where(given, lo, -np.inf), np.full(nv, -np.inf)])
    x_max = np.concatenate([np.where(given, hi, np.inf), np.full(nv, np.inf)])
    qn = [f"q_{j}" for j in joints]
    vn = [f"v_{j}" for j in joints]
    return System(
        name=name or robot,
        pin_model=model,
        actuation=actuation,
        state_names=tuple(qn + vn),
        control_names=tuple(f"tau_{j}" for j in actuated),
        param_names=tuple(params),
        p0=np.array(p0, float),
        p_min=np.array(p_min, float),
        u_min=u_min,
        u_max=u_max,
        x_min=x_min,
        x_max=x_max,
        inertia_terms=tuple(terms),
        extras={"actuated": tuple(actuated), "source": str(source) if not isinstance(source, pin.Model) else robot},
    )
