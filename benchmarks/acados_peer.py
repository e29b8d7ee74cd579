"""acados as a peer for side-by-side benchmarks: the same OCP formulated from ocrl's CasADi model.

Nothing here is a dependency of ocrl: :func:`load_acados` finds an acados install (its
``acados_template`` Python package and its shared libraries) and returns ``None`` with the reason
when there is none, so that a benchmark can skip cleanly.

:class:`AcadosRTI` is acados' ``SQP_RTI`` (one Gauss-Newton SQP iteration per sample, split into
a preparation and a feedback phase) on an :class:`~ocrl.ocp.problem.OCP` built from the same
CasADi ODE: explicit RK4 (``ERK``, 4 stages) with the OCP's substeps, the stage cost as linear
(``cost``) or nonlinear (``stage_residual``) least squares with its exact Gauss-Newton Hessian,
the discount as a per-stage cost scaling ``dt gamma^k``, the state and control bounds as box
constraints and path constraints as nonlinear inequalities. It follows ocrl's controller protocol,
so the same closed loop runs it, and it reports wall and CPU time per phase like
:class:`~ocrl.ocp.rti.RealTimeIteration`.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ocrl.ocp.controller import ControllerBase
from ocrl.ocp.problem import OCP

__all__ = ["load_acados", "AcadosRTI", "ACADOS_QP_SOLVERS"]

ACADOS_QP_SOLVERS = ("FULL_CONDENSING_HPIPM", "PARTIAL_CONDENSING_HPIPM")


def load_acados(acados_dir: str | os.PathLike | None) -> tuple[Any, str]:
    """``(acados_template module, description)``, or ``(None, why not)``.

    ``acados_dir`` is the acados folder (with ``lib/``, ``bin/t_renderer`` and
    ``interfaces/acados_template``); default ``$ACADOS_SOURCE_DIR``. Its libraries are loaded
    globally (they carry no rpath) and its template renderer is used as it is.
    """
    acados_dir = acados_dir or os.environ.get("ACADOS_SOURCE_DIR")
    if not acados_dir:
        return None, "no acados given: pass --acados-dir DIR (or set ACADOS_SOURCE_DIR)"
    root = Path(acados_dir).resolve()
    lib = root / "lib"
    if not (lib / "libacados.so").exists():
        return None, f"{root} is not an acados install (no lib/libacados.so)"
    os.environ["ACADOS_SOURCE_DIR"] = str(root)
    for name in ("libblasfeo.so", "libhpipm.so", "libacados.so"):
        ctypes.CDLL(str(lib / name), mode=ctypes.RTLD_GLOBAL)
    try:
        import acados_template
        import acados_template.utils as utils
    except ImportError:
        import sys

        sys.path.insert(0, str(root / "interfaces" / "acados_template"))
        try:
            import acados_template
            import acados_template.utils as utils
        except ImportError as exc:
            return None, f"acados_template is not importable ({exc}); pip install -e {root}/interfaces/acados_template"
    renderer = root / "bin" / "t_renderer"
    if renderer.exists():
        utils.TERA_DEFAULT_VERSION = "0.2.0"  # the shipped renderer; no download
    version = (root / "lib" / "git_commit_hash").read_text().strip() if (root / "lib" / "git_commit_hash").exists() \
        else "unknown"
    return acados_template, f"acados {version[:7]} from {root}"


class AcadosRTI(ControllerBase):
    """acados' SQP_RTI on ``ocp`` (see the module docstring), warm-started like ocrl's RTI.

    Parameters
    ----------
    ocp : OCP
        The problem; its ``x0`` is a default for :meth:`reset`.
    acados : module
        ``acados_template`` (from :func:`load_acados`).
    qp_solver : str
        One of :data:`ACADOS_QP_SOLVERS`.
    build_dir : path
        Where acados generates and compiles its solver (reused when it exists).
    init : callable, optional
        ``x0 -> (xs, us)``: the initial trajectory at :meth:`reset` (e.g. ocrl's IPOPT
        multistart, so that both controllers start from the same plan).
    qp_iter_max : int
        HPIPM's iteration cap.
    """

    def __init__(self, ocp: OCP, acados, qp_solver: str = "FULL_CONDENSING_HPIPM", build_dir="build/acados",
                 init=None, qp_iter_max: int = 100, name: str = "ocrl_rti") -> None:
        if qp_solver not in ACADOS_QP_SOLVERS:
            raise ValueError(f"qp_solver must be one of {ACADOS_QP_SOLVERS}, got {qp_solver!r}")
        super().__init__(ocp.nu, ocp.nx, ocp.u_min, ocp.u_max)
        self.ocp, self._init = ocp, init
        self.qp_solver = qp_solver
        t0 = time.perf_counter()
        self.solver = self._build(acados, Path(build_dir), name, qp_iter_max)
        self.build_time_s = time.perf_counter() - t0
        self.failures = 0

    # ------------------------------------------------------------------ formulation
    def _build(self, acados, build_dir: Path, name: str, qp_iter_max: int):
        ocp, N = self.ocp, self.ocp.N
        nx, nu, npar = ocp.nx, ocp.nu, ocp.np
        x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", npar)
        model = acados.AcadosModel()
        model.name = name
        model.x, model.u = x, u
        if npar:
            model.p = p
        model.f_expl_expr = ocp.ode(x, u, p)
        model.xdot = ca.SX.sym("xdot", nx)
        model.f_impl_expr = model.xdot - model.f_expl_expr
        aoc = acados.AcadosOcp()
        aoc.model = model
        aoc.solver_options.N_horizon = N
        aoc.solver_options.tf = ocp.horizon
        if npar:
            aoc.parameter_values = np.asarray(ocp.p, float)
        if ocp.cost is not None:  # L = x'Wx + u'Vu: linear least squares with weight 2 blkdiag(W, V)
            c = ocp.cost
            aoc.cost.cost_type = "LINEAR_LS"
            aoc.cost.cost_type_e = "LINEAR_LS"
            aoc.cost.Vx = np.vstack([np.eye(nx), np.zeros((nu, nx))])
            aoc.cost.Vu = np.vstack([np.zeros((nx, nu)), np.eye(nu)])
            aoc.cost.W = 2.0 * np.block([[c.W, np.zeros((nx, nu))], [np.zeros((nu, nx)), c.V]])
            aoc.cost.yref = np.concatenate([c.x_ref, c.u_ref])
            aoc.cost.Vx_e = np.eye(nx)
            aoc.cost.W_e = 2.0 * c.W
            aoc.cost.yref_e = np.asarray(c.x_ref, float)
            term_scale = ocp.dt * ocp.gamma**N if ocp.terminal_cost == "stage" else 0.0
        elif ocp.stage_residual is not None:  # L = r'r: nonlinear least squares, weight 2 I
            r = ocp.stage_residual(x, u)
            aoc.cost.cost_type = "NONLINEAR_LS"
            model.cost_y_expr = r
            aoc.cost.W = 2.0 * np.eye(r.numel())
            aoc.cost.yref = np.zeros(r.numel())
            if ocp.terminal_cost is not None:
                raise ValueError("AcadosRTI handles least-squares OCPs without a terminal cost")
            term_scale = 0.0
        else:
            raise ValueError("AcadosRTI needs a QuadraticCost or a stage_residual")
        aoc.solver_options.cost_scaling = np.append(ocp.dt * ocp.gamma ** np.arange(N), term_scale or 1.0)
        if not term_scale and ocp.cost is not None:
            aoc.cost.W_e = np.zeros((nx, nx))
        con = aoc.constraints
        con.x0 = np.asarray(ocp.x0, float)
        con.idxbu = np.arange(nu)
        con.lbu, con.ubu = np.asarray(ocp.u_min, float), np.asarray(ocp.u_max, float)
        big = float(getattr(acados, "ACADOS_INFTY", 1e10))  # acados masks one-sided bounds at this value
        bx = np.nonzero(np.isfinite(ocp.x_min) | np.isfinite(ocp.x_max))[0]
        if bx.size:
            con.idxbx = bx
            con.lbx = np.maximum(ocp.x_min[bx], -big)
            con.ubx = np.minimum(ocp.x_max[bx], big)
            con.idxbx_e = bx
            con.lbx_e, con.ubx_e = con.lbx, con.ubx
        if ocp.path_constraints is not None:
            g = ocp.path_constraints(x, u)
            model.con_h_expr = g
            con.lh = np.zeros(g.numel())
            con.uh = big * np.ones(g.numel())
        so = aoc.solver_options
        so.integrator_type = "ERK"
        so.sim_method_num_stages = 4
        so.sim_method_num_steps = int(ocp.substeps)
        so.nlp_solver_type = "SQP_RTI"
        so.hessian_approx = "GAUSS_NEWTON"
        so.qp_solver = self.qp_solver
        so.qp_solver_iter_max = int(qp_iter_max)
        so.qp_solver_warm_start = 0
        so.print_level = 0
        build_dir.mkdir(parents=True, exist_ok=True)
        aoc.code_export_directory = str((build_dir / f"{name}_{self.qp_solver.lower()}").resolve())
        json = f"{name}_{self.qp_solver.lower()}.json"  # a name: acados writes it into code_export_directory
        cwd = os.getcwd()
        try:
            os.chdir(build_dir)  # acados writes some files next to the working directory
            solver = acados.AcadosOcpSolver(aoc, json_file=json, verbose=False)
        finally:
            os.chdir(cwd)
        return solver

    # ------------------------------------------------------------------ protocol
    def _reset(self, x0) -> None:
        x0 = self.ocp.x0 if x0 is None else x0
        self.failures = 0
        N = self.ocp.N
        if self._init is not None:
            xs, us = self._init(x0)
        else:
            xs, us = np.tile(x0, (N + 1, 1)), np.zeros((N, self.ocp.nu))
        for k in range(N):
            self.solver.set(k, "x", xs[k])
            self.solver.set(k, "u", us[k])
        self.solver.set(N, "x", xs[N])
        self._prep()

    def _prep(self) -> None:
        self.solver.options_set("rti_phase", 1)
        self.solver.solve()

    def _shift(self) -> None:
        """Shift the plan by one sample (as ocrl's RTI does): four flat get/set calls."""
        s, nx, nu = self.solver, self.ocp.nx, self.ocp.nu
        xs, us = s.get_flat("x"), s.get_flat("u")
        s.set_flat("x", np.concatenate([xs[nx:], xs[-nx:]]))
        s.set_flat("u", np.concatenate([us[nu:], us[-nu:]]))

    def _compute(self, x: np.ndarray, t: float) -> np.ndarray:
        s = self.solver
        s.set(0, "lbx", x)
        s.set(0, "ubx", x)
        s.options_set("rti_phase", 2)
        status = s.solve()
        u = self.clip(s.get(0, "u"))
        it = int(np.sum(s.get_stats("qp_iter")))
        ok = status == 0
        if not ok:
            self.failures += 1
        self.set_status("solved" if ok else f"acados_status:{status}", ok, it, qp_iterations=it)
        return u

    def _prepare(self, x: np.ndarray, t: float, u: np.ndarray) -> None:
        self._shift()
        self._prep()


def remove_build(build_dir: str | os.PathLike) -> None:
    """Delete an acados build folder."""
    shutil.rmtree(build_dir, ignore_errors=True)
