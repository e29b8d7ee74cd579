"""Pickling a running training's whole state (for mid-run checkpoints of long runs).

Two kinds of object need help beyond ``cloudpickle``:

* CasADi functions (Leo's dynamics) pickle only inside CasADi's pickle context;
* gymnasium's MuJoCo environments pickle by re-running their constructor (``EzPickle``), which
  loses the simulation state, the generator and any change made to the model's options after
  construction (the Ch. 6 tasks set the timestep); their integration state (``mj_getState``),
  ``np_random`` and the model's options (``model.opt``) are saved beside and put back after
  unpickling.

The global random generators (numpy's, torch's, Python's) are saved and restored too: SB3 draws
its minibatches from numpy's global generator.
"""

from __future__ import annotations

import copy
import pickle
import random
from typing import Any

import numpy as np

__all__ = ["dumps_state", "loads_state"]


def _mujoco_envs(envs) -> list[Any]:
    out, seen = [], set()
    for env in envs:
        u = env.unwrapped
        if id(u) in seen:
            continue
        seen.add(id(u))
        if type(getattr(u, "data", None)).__module__.startswith("mujoco"):
            out.append(u)
    return out


def _mujoco_state(u) -> dict[str, Any]:
    import mujoco

    sig = int(mujoco.mjtState.mjSTATE_INTEGRATION)
    x = np.empty(mujoco.mj_stateSize(u.model, sig))
    mujoco.mj_getState(u.model, u.data, x, sig)
    opt = {n: copy.copy(getattr(u.model.opt, n)) for n in dir(u.model.opt) if not n.startswith("_")}
    return {"integration": x, "np_random": getattr(u, "_np_random", None),
            "np_random_seed": getattr(u, "_np_random_seed", None), "opt": opt}  # fmt: skip


def _set_mujoco_state(u, s: dict[str, Any]) -> None:
    import mujoco

    for name, value in s["opt"].items():  # first: the integration state's layout does not depend on it
        current = getattr(u.model.opt, name)
        if isinstance(current, np.ndarray):
            current[...] = value
        else:
            setattr(u.model.opt, name, value)

    mujoco.mj_setState(u.model, u.data, s["integration"], int(mujoco.mjtState.mjSTATE_INTEGRATION))
    mujoco.mj_forward(u.model, u.data)  # derived quantities (positions of bodies) as before
    u._np_random, u._np_random_seed = s["np_random"], s["np_random_seed"]


def dumps_state(obj: Any, envs) -> bytes:
    """``obj`` (holding the environments ``envs`` among others) and the global generators, as bytes."""
    import casadi as ca
    import cloudpickle
    import torch

    mj = _mujoco_envs(envs)
    extra = {
        "rng": {"numpy": np.random.get_state(), "torch": torch.get_rng_state(), "python": random.getstate()},  # noqa: NPY002
        "mujoco": [_mujoco_state(u) for u in mj],
    }
    with ca.global_pickle_context():
        return cloudpickle.dumps({"obj": obj, "envs": list(envs), "extra": extra}, protocol=pickle.HIGHEST_PROTOCOL)


def loads_state(blob: bytes) -> Any:
    """The object saved by :func:`dumps_state`, its environments' state and the global generators restored."""
    import casadi as ca
    import torch

    with ca.global_unpickle_context():
        data = pickle.loads(blob)
    mj = _mujoco_envs(data["envs"])
    if len(mj) != len(data["extra"]["mujoco"]):
        raise ValueError("the checkpoint's MuJoCo environments do not match its saved simulation states")
    for u, s in zip(mj, data["extra"]["mujoco"], strict=True):
        _set_mujoco_state(u, s)
    rng = data["extra"]["rng"]
    np.random.set_state(rng["numpy"])  # noqa: NPY002 - SB3 uses the global generator
    torch.set_rng_state(rng["torch"])
    random.setstate(rng["python"])
    return data["obj"]
