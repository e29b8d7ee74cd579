"""Direct multiple shooting (Bock & Plitt 1984) of an :class:`~ocrl.ocp.problem.OCP`.

Variables are interleaved, ``w = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N]``, so the
KKT matrices are banded. Controls are piecewise constant; the interval map ``F(x, u, p)``
is RK4 with ``substeps`` steps (an ``SX`` function, evaluated over all intervals with one
``map``) or CVODES. The symbolic NLP is built once per transcription and reused for every
initial state and parameter value (both are inputs, not constants).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ocrl.models.system import held_acceleration, rk4_steps
from ocrl.ocp.problem import OCP, as_vector

__all__ = ["MultipleShooting"]


class MultipleShooting:
    """Multiple-shooting transcription of an OCP.

    Parameters
    ----------
    ocp : OCP

    Attributes
    ----------
    nlp : dict
        ``{"x": w, "p": p, "f": J, "g": g}`` in CasADi ``MX``. With a time-varying reference the
        NLP's parameter is ``[p; vec(X_ref); vec(U_ref)]`` (:meth:`nlp_parameters`).
    F : casadi.Function
        The interval map ``(x, u, p) -> x_next``.
    lbg, ubg : numpy.ndarray
        Constraint bounds (dynamics: 0; path constraints: ``[0, inf)``; then the terminal rows:
        path constraints at ``x_N``, terminal inequalities ``[0, inf)``, terminal equalities 0).
    """

    def __init__(self, ocp: OCP) -> None:
        self.ocp = ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        self.nx, self.nu, self.N = nx, nu, N
        self.nw = N * (nx + nu) + nx
        self.F = self._interval_map()
        xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        self.L = ca.Function("L", [xs, us], [ocp.stage(xs, us)])
        self.Vf = ca.Function("Vf", [xs], [ca.SX(ocp.terminal(xs))])
        self.ng_path = 0
        if ocp.path_constraints is not None:
            gp = as_vector(ocp.path_constraints(xs, us), "path_constraints(x, u)")
            self.ng_path = gp.numel()
            self.G = ca.Function("G", [xs, us], [gp])
        # terminal rows: [path constraints at x_N (>= 0); terminal inequalities (>= 0); equalities (= 0)]
        term, lo_t, hi_t = [], [], []
        uN = ca.SX.sym("uN", nu)  # the last held control, for the path constraints at x_N
        if ocp.path_at_terminal:
            term.append(self.G(xs, uN))
            lo_t.append(np.zeros(self.ng_path))
            hi_t.append(np.full(self.ng_path, np.inf))
        if ocp.terminal_constraints is not None:
            h = as_vector(ocp.terminal_constraints(xs), "terminal_constraints(x)")
            term.append(h)
            lo_t.append(np.zeros(h.numel()))
            hi_t.append(np.full(h.numel(), np.inf))
        if ocp.terminal_equality is not None:
            e = as_vector(ocp.terminal_equality(xs), "terminal_equality(x)")
            term.append(e)
            lo_t.append(np.zeros(e.numel()))
            hi_t.append(np.zeros(e.numel()))
        self.ng_terminal = int(sum(t.numel() for t in term))
        if term:
            self.GN = ca.Function("GN", [xs, uN], [ca.vertcat(*term)])

        w = ca.MX.sym("w", self.nw)
        tracking = ocp.reference is not None
        self.n_ref = (nx * (N + 1) + nu * N) if tracking else 0
        p_all = ca.MX.sym("p", ocp.np + self.n_ref)
        p = p_all[: ocp.np]
        XU = ca.reshape(w[: N * (nx + nu)], nx + nu, N)
        X, U = XU[:nx, :], XU[nx:, :]
        xN = w[N * (nx + nu) :]
        Xnext = ca.horzcat(X[:, 1:], xN)
        defect = self.F.map(N)(X, U, ca.repmat(p, 1, N)) - Xnext
        rows = [defect]
        if self.ng_path:
            rows.append(self.G.map(N)(X, U))
        g = ca.vec(ca.vertcat(*rows))
        if self.ng_terminal:
            g = ca.vertcat(g, self.GN(xN, U[:, N - 1]))
        disc = ca.DM(ocp.gamma ** np.arange(N) * ocp.dt).T
        if tracking:
            xr, ur = ca.SX.sym("xr", nx), ca.SX.sym("ur", nu)
            self.Lr = ca.Function("Lr", [xs, us, xr, ur], [ocp.stage_tracking(xs, us, xr, ur)])
            # the terminal cost with the last node's reference ("stage": dt L(x_N, u_ref) as without one)
            vf = ocp.dt * self.Lr(xs, ca.DM.zeros(nu), xr, ca.DM.zeros(nu)) if ocp.terminal_cost == "stage" \
                else self.Vf(xs)
            self.Vfr = ca.Function("Vfr", [xs, xr], [vf])
            _, XR, UR = self.split_parameters(p_all)
            J = ca.sum2(disc * self.Lr.map(N)(X, U, XR[:, :N], UR)) + ocp.gamma**N * self.Vfr(xN, XR[:, N])
        else:
            J = ca.sum2(disc * self.L.map(N)(X, U)) + ocp.gamma**N * self.Vf(xN)
        self.nlp = {"x": w, "p": p_all, "f": J, "g": g}
        self.ng = g.numel()
        per = np.concatenate([np.zeros(nx), np.zeros(self.ng_path)])
        per_hi = np.concatenate([np.zeros(nx), np.full(self.ng_path, np.inf)])
        self.lbg = np.concatenate([np.tile(per, N), *lo_t])
        self.ubg = np.concatenate([np.tile(per_hi, N), *hi_t])
        lo = np.concatenate([ocp.x_min, ocp.u_min])
        hi = np.concatenate([ocp.x_max, ocp.u_max])
        self._lbw = np.concatenate([np.tile(lo, N), ocp.x_min])
        self._ubw = np.concatenate([np.tile(hi, N), ocp.x_max])

    # ------------------------------------------------------------------ dynamics
    def _interval_map(self) -> ca.Function:
        ocp = self.ocp
        x, u, p = ca.SX.sym("x", ocp.nx), ca.SX.sym("u", ocp.nu), ca.SX.sym("p", ocp.np)
        if ocp.integrator == "rk4":
            xk = rk4_steps(ocp.ode, x, u, p, ocp.dt / ocp.substeps, ocp.substeps)
            if ocp.residual is not None:
                xk = xk + held_acceleration(ocp.residual(x, u, p), ocp.dt)
            return ca.Function("F", [x, u, p], [xk], ["x", "u", "p"], ["x_next"])
        # CVODES for reference solutions (accurate, slower, not expandable to SX)
        up = ca.vertcat(u, p)
        dae = {"x": x, "p": up, "ode": ocp.ode(x, u, p)}
        integ = ca.integrator("cvodes_F", "cvodes", dae, 0.0, ocp.dt, {"abstol": ocp.tol, "reltol": ocp.tol})
        xm, um, pm = ca.MX.sym("x", ocp.nx), ca.MX.sym("u", ocp.nu), ca.MX.sym("p", ocp.np)
        return ca.Function("F", [xm, um, pm], [integ(x0=xm, p=ca.vertcat(um, pm))["xf"]], ["x", "u", "p"], ["x_next"])

    @property
    def expandable(self) -> bool:
        """Whether the NLP can be expanded to SX (RK4: yes; CVODES: no)."""
        return self.ocp.integrator == "rk4"

    # ------------------------------------------------------------------ layout
    def bounds(self, x0=None) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds with ``x_0`` fixed to ``x0`` (default: the OCP's)."""
        x0 = self.check_x0(x0)
        lbw, ubw = self._lbw.copy(), self._ubw.copy()
        lbw[: self.nx] = x0
        ubw[: self.nx] = x0
        return lbw, ubw

    def check_x0(self, x0) -> np.ndarray:
        x0 = self.ocp.x0 if x0 is None else np.asarray(x0, float).reshape(-1)
        if x0.shape != (self.nx,):
            raise ValueError(f"x0 must have {self.nx} entries, got shape {x0.shape}")
        if not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 contains NaN or inf: {x0}")
        return x0

    def check_p(self, p) -> np.ndarray:
        p = self.ocp.p if p is None else np.asarray(p, float).reshape(-1)
        if p.shape != (self.ocp.np,):
            raise ValueError(f"p must have {self.ocp.np} entries, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError(f"p contains NaN or inf: {p}")
        return p

    def split_parameters(self, P):
        """``(p, X_ref, U_ref)`` of a symbolic NLP parameter vector (``nx x (N + 1)`` and ``nu x N``;
        ``None`` without a reference): the layout :meth:`nlp_parameters` fills."""
        npar, nx, N = self.ocp.np, self.nx, self.N
        if not self.n_ref:
            return P[:npar], None, None
        XR = ca.reshape(P[npar : npar + nx * (N + 1)], nx, N + 1)
        return P[:npar], XR, ca.reshape(P[npar + nx * (N + 1) :], self.nu, N)

    def nlp_parameters(self, p=None, t0: float = 0.0) -> np.ndarray:
        """The NLP's parameter vector: the model's ``p`` and, with a time-varying reference, the
        references at the nodes' times ``t0 + k dt`` (column-major, as the NLP reads them)."""
        p = self.check_p(p)
        if not self.n_ref:
            return p
        xr, ur = self.ocp.references(t0)
        return np.concatenate([p, xr.ravel(), ur.ravel()])

    def pack(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Trajectories ``x`` (N+1, nx) and ``u`` (N, nu) to the variable vector ``w``."""
        x = np.asarray(x, float).reshape(self.N + 1, self.nx)
        u = np.asarray(u, float).reshape(self.N, self.nu)
        return np.concatenate([np.hstack([x[:-1], u]).ravel(), x[-1]])

    def unpack(self, w) -> tuple[np.ndarray, np.ndarray]:
        """The variable vector ``w`` to ``(x, u)``."""
        w = np.asarray(w, float).ravel()
        nx, nu, N = self.nx, self.nu, self.N
        XU = w[: N * (nx + nu)].reshape(N, nx + nu)
        return np.vstack([XU[:, :nx], w[N * (nx + nu) :]]), XU[:, nx:]

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.N + 1) * self.ocp.dt

    def shift(self, w) -> np.ndarray:
        """Shift a solution by one interval (for receding horizons): drop the first interval,
        repeat the last control and append ``F(x_N, u_{N-1})`` as the new final state."""
        x, u = self.unpack(w)
        x_new = np.vstack([x[1:], np.array(self.F(x[-1], u[-1], self.ocp.p)).ravel()])
        u_new = np.vstack([u[1:], u[-1:]])
        return self.pack(x_new, u_new)

    def rollout_function(self) -> ca.Function:
        """``(x0, U, p) -> X``: the states at nodes 1..N under the controls ``U`` (``nu x N``), the
        interval map accumulated over the horizon in one function (built once)."""
        if getattr(self, "_rollout_fn", None) is None:
            ocp = self.ocp
            x0, U, p = ca.MX.sym("x0", ocp.nx), ca.MX.sym("U", ocp.nu, self.N), ca.MX.sym("p", ocp.np)
            X = self.F.mapaccum(self.N)(x0, U, ca.repmat(p, 1, self.N))
            self._rollout_fn = ca.Function("ms_rollout", [x0, U, p], [X])
        return self._rollout_fn

    def rollout(self, x0, u, p=None) -> np.ndarray:
        """States from ``x0`` under the controls ``u`` through the interval map (single shooting)."""
        p = self.check_p(p)
        x0 = self.check_x0(x0)
        U = np.asarray(u, float).reshape(self.N, self.nu)
        return np.vstack([x0, np.asarray(self.rollout_function()(x0, U.T, p)).T])
