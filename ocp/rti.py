"""Real-time iteration NMPC (Diehl, Bock & Schloeder 2005).

One Gauss-Newton SQP iteration per sample, split in two phases. By default (``qp="auto"`` or
``"hpipm"``, where a C compiler is available) each phase is one call into a compiled kernel
(:mod:`ocrl.ocp.kernel`): the preparation shifts the plan, evaluates the CasADi-generated
linearisation of every interval and condenses the structured QP partially (``condensing``
blocks); the feedback puts the measured state into the first node's bounds and solves with
HPIPM's interior point method (a Riccati recursion over the blocks, insensitive to the
conditioning of unstable dynamics over long horizons). No Python runs per interval, no thread
pool is involved, and the feedback can be given a deadline.

A learned residual (:meth:`ocrl.models.System.with_residual`) is evaluated by the kernel for all
intervals at once (:mod:`ocrl.ocp.kernel`); the other paths hold it in their CasADi functions.

Terminal rows (``path_at_terminal``, ``terminal_constraints``, ``terminal_equality``) are imposed
by the kernel too: linearised at the plan's last node and placed on the last interval's stage with
that interval's linearised dynamics substituted (HPIPM has no control at stage ``N``), each row with
its own lower and upper bound (an equality: equal bounds).

The Python implementation below (the condensing in NumPy) is retired where the kernel serves. It
still runs the problems the kernel does not take: the explicit Python QP backends (dense
``"proxsuite"`` / ``"osqp"``, sparse ``"proxsuite-sparse"`` / ``"osqp-sparse"``), CVODES
integration, machines without a C compiler (or ``codegen=False``), and ``backend="python"`` (to
compare). Its phases are:

* **preparation** (after a control is sent, before the next state is known): shift the
  trajectory, linearise the interval map at it, evaluate the cost's Hessian blocks and
  gradients, and *condense* the QP: the state deviations are eliminated through
  ``dx_{k+1} = A_k dx_k + B_k du_k + c_k`` so that only the controls remain, with the linear
  term affine in the still unknown initial deviation ``dx_0``;
* **feedback** (as soon as ``x0`` arrives): finish the linear term and bounds with ``dx_0`` (a
  few matrix-vector products) and solve the small dense QP in the ``N * nu`` controls.

QP backends: ProxSuite's dense ProxQP (default) or OSQP on the condensed QP; or the sparse,
uncondensed QP with HPIPM (CasADi's interface: a Riccati-based interior point that is
insensitive to the conditioning of unstable dynamics) or OSQP/ProxSuite
(``"hpipm"``, ``"osqp-sparse"``, ``"proxsuite-sparse"``). The default ``"auto"`` solves the
condensed QP with ProxSuite (fastest when the model fits) and, when that fails or hits its
iteration cap (typical under model-plant mismatch, where the condensed QP is badly
conditioned), the sparse QP with HPIPM in the same feedback phase. The dense solvers alone
(``"proxsuite"``, ``"osqp"``) are fast on the nominal model but fragile under mismatch: after
one failure their cold starts often exceed the real-time iteration cap.
"""

from __future__ import annotations

import time
from enum import StrEnum

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ocrl.models.codegen import codegen_enabled, compile_functions
from ocrl.ocp.controller import ControllerBase
from ocrl.ocp.problem import OCP
from ocrl.ocp.qp import DenseProxQP, make_qp
from ocrl.ocp.transcription import MultipleShooting

__all__ = ["RealTimeIteration", "RTI_QP_BACKENDS", "RTIStatus"]

RTI_QP_BACKENDS = ("auto", "hpipm", "proxsuite", "osqp", "proxsuite-sparse", "osqp-sparse")


class RTIStatus(StrEnum):
    """The outcome of one RTI feedback, ``stats["status"]`` (and ``stats["qp_status"]`` holds the QP
    solver's own word). Every value but ``SOLVED`` is a failed step: the shifted previous plan's
    control is applied and the step is counted in ``failures``.

    * ``SOLVED``: the QP was solved and its step taken;
    * ``MAX_ITER``: the QP solver hit its iteration cap;
    * ``DEADLINE``: the QP was stopped at the feedback deadline (``deadline_ms``);
    * ``MIN_STEP``, ``NAN_SOLUTION``, ``INCONSISTENT``: HPIPM's interior point method stalled,
      produced NaN, or found inconsistent equalities;
    * ``NONFINITE_DATA``: the linearisation (or the measured state's deviation) held NaN or inf,
      so no QP was solved;
    * ``STEP_REJECTED``: the QP's step was not finite or larger than ``max_step``;
    * ``QP_FAILED``: a Python backend's QP failed (its status in ``qp_status``).
    """

    SOLVED = "solved"
    MAX_ITER = "max_iter"
    DEADLINE = "deadline"
    MIN_STEP = "min_step"
    NAN_SOLUTION = "nan_solution"
    INCONSISTENT = "inconsistent_equalities"
    NONFINITE_DATA = "nonfinite_data"
    STEP_REJECTED = "step_rejected"
    QP_FAILED = "qp_failed"


_STATUS_OF = {st.value: st for st in RTIStatus}

_KERNEL_TO_STATUS = {
    0: RTIStatus.SOLVED,
    1: RTIStatus.MAX_ITER,
    2: RTIStatus.MIN_STEP,
    3: RTIStatus.NAN_SOLUTION,
    4: RTIStatus.INCONSISTENT,
    5: RTIStatus.NONFINITE_DATA,
    6: RTIStatus.STEP_REJECTED,
    7: RTIStatus.NONFINITE_DATA,
}


class _DenseOSQP:
    """OSQP on the condensed (dense) QP."""

    name = "osqp"

    def __init__(self, n: int, m: int, eps: float = 1e-7, max_iter: int = 4000) -> None:
        self.n, self.m, self.eps, self.max_iter = n, m, eps, max_iter
        self._s = None

    def solve(self, H, g, C, l, u, z0=None, y0=None):
        """Solve; OSQP's own errors (e.g. data it finds non-convex) are returned as a failed solve
        (NaN solution, status ``osqp_error:<code>``) for the caller's fallback, not raised."""
        import osqp

        try:
            return self._solve(osqp, H, g, C, l, u, z0, y0)
        except osqp.interface.OSQPException as exc:
            self._s = None
            code = exc.args[0] if exc.args else "?"
            return np.full(self.n, np.nan), np.full(self.m, np.nan), False, f"osqp_error:{code}", 0

    def _solve(self, osqp, H, g, C, l, u, z0, y0):
        P = sp.csc_matrix(np.triu(H))
        A = sp.csc_matrix(C)
        l, u = np.clip(l, -1e30, 1e30), np.clip(u, -1e30, 1e30)
        if self._s is None:
            self._s = osqp.OSQP()
            self._s.setup(
                P=P,
                q=g,
                A=A,
                l=l,
                u=u,
                eps_abs=self.eps,
                eps_rel=self.eps,
                verbose=False,
                polishing=False,
                max_iter=self.max_iter,
            )
            self._nnz = (P.nnz, A.nnz)
        elif (P.nnz, A.nnz) == self._nnz:
            self._s.update(q=g, l=l, u=u, Px=P.data, Ax=A.data)
        else:
            self._s = None
            return self._solve(osqp, H, g, C, l, u, z0, y0)
        if z0 is not None:
            self._s.warm_start(x=z0, y=y0)
        r = self._s.solve(raise_error=False)
        status = str(r.info.status)
        return np.asarray(r.x), np.asarray(r.y), status == "solved", status, int(r.info.iter)

    def reset(self) -> None:
        self._s = None


class RealTimeIteration(ControllerBase):
    """RTI NMPC controller for a multiple-shooting OCP (Gauss-Newton, one iteration per sample).

    Parameters
    ----------
    ocp : OCP
        The controller's problem: its horizon and sampling time, model parameters ``p`` and
        bounds. ``ocp.x0`` is only a default for :meth:`reset`.
    qp : str
        One of :data:`RTI_QP_BACKENDS`. ``"auto"`` and ``"hpipm"``: the compiled kernel (HPIPM on
        the partially condensed QP, with an uncondensed and a slack fallback) where available,
        else ``"auto"`` is ProxSuite on the condensed QP with HPIPM on the sparse QP as fallback.
        The others are the NumPy path's dense (``"proxsuite"``, ``"osqp"``) or sparse
        (``"proxsuite-sparse"``, ``"osqp-sparse"``) QP solvers.
    codegen : bool or "auto"
        Compile the linearisation (and the kernel), cached on disk.
    init_solver : object, optional
        Solver used by :meth:`reset` to initialise the trajectory (default: IPOPT with the
        structured multistart of :mod:`ocrl.ocp.guesses`).
    soft_state_bounds : {"fallback", "always", "never"}
        With slacks, the state bounds and path constraints get an exact l1 penalty plus a small
        quadratic one (``slack_weights``), so that a plant off the model (linearised bounds
        infeasible) still gets the best admissible control. ``"fallback"`` (default) solves the
        hard-bounded QP and retries with slacks only when it fails; such steps are reported
        (``stats["soft"]``, ``stats["slack_max"]``: the largest slack, the planned violation)
        and the closed loop counts the actual violations.
    slack_weights : (float, float)
        Linear and quadratic slack weights.
    init_multistart : bool
        Initialise with the structured multistart (default) or with one solve of
        ``init_solver`` from its default guess (rest at ``x0``).
    condensing : int or "auto"
        Kernel: blocks of the partial condensing (``"auto"``: blocks of ``ceil(nx / nu)``
        intervals, so that a block's inputs about match its state, the rule of Axehill's
        sparsity-controlled MPC; ``N``: none; 1: full condensing).
    deadline_ms : float, optional
        Kernel: the feedback phase's deadline. The interior point iterations of the feedback (all
        the QPs it tries: the uncondensed and slack fallbacks get what the first QP left) are
        capped at what fits (``stats["iteration_cap"]``, from the time per iteration measured at
        :meth:`reset` and then over the samples); a feedback stopped there is a failed step
        (``RTIStatus.DEADLINE``, ``stats["deadline_miss"]``, :attr:`deadline_misses`): the
        shifted previous plan's control is applied.
    qp_iter_max, qp_tol : int, float
        Kernel: HPIPM's iteration cap and tolerances.
    backend : {"auto", "kernel", "python"}
        Where the phases run: the compiled kernel when possible (``"auto"``), the kernel or an
        error (``"kernel"``), or the NumPy condensing (``"python"``, e.g. to compare).
    on_failure : {"rollout", "keep"}
        What becomes of the plan after a failed step (whose control is the shifted previous
        plan's in either case). ``"rollout"`` (default): its states are replaced by the model's
        simulation from the measured state under its controls (one compiled call), so that the
        next linearisation is at a trajectory the model can follow, with no gaps; a plant off the
        model otherwise leaves a plan whose linearisation predicts divergence (a QP whose step
        is rejected, sample after sample). ``"keep"``: the shifted plan as it is (a lost plan is
        restored either way). Restorations run in the preparation phase, outside the timed
        feedback, and are counted (:attr:`restorations`, ``stats["restored"]``).

    soft_terminal : bool
        Kernel: the terminal rows carry slacks in every QP (exact l1 plus quadratic penalty,
        ``terminal_slack_weights``), so an unreachable terminal set or equality gives the plan that
        misses it least instead of a failed step; ``stats["terminal_slack_max"]`` is the largest
        terminal slack (the planned violation of the terminal rows). Without it the terminal rows
        are hard, and softened (with ``slack_weights``) only in the slack fallback QP.
    terminal_slack_weights : (float, float)
        Linear and quadratic weights of the terminal slacks with ``soft_terminal``.

    Path constraints ``g(x, u) >= 0`` of the OCP are linearised into the QP (nodes 1..N-1, and
    node 0 when they depend on the control) and softened with the state bounds in the slack QP.
    Terminal rows (``path_at_terminal``, ``terminal_constraints``, ``terminal_equality``) are
    linearised at the plan's last node and treated alike (an equality as a row with equal bounds),
    on the kernel as on the NumPy path. On the kernel they sit on stage ``N - 1`` with the last
    interval substituted, ``dx_N = A dx_{N-1} + B du_{N-1} + b``, which is exact for the QP.
    A least-squares OCP (``stage_residual``) gets the Gauss-Newton Hessian ``2 J^T J``; a
    :class:`~ocrl.ocp.cost.QuadraticCost` or general ``stage_cost`` its exact one.

    Notes
    -----
    ``stats`` per call, on every call of both paths (failed ones too): ``status`` (``"solved"``
    or ``"qp_failed:<qp_status>"``), ``success``, ``iterations`` (= ``qp_iterations``, of all
    the QPs tried), ``restored``, ``deadline_miss``, ``feedback_ms`` / ``feedback_cpu_ms`` (wall /
    CPU time from the measured state to the control), ``preparation_ms`` / ``preparation_cpu_ms``
    (restoration, shift, linearisation and condensing for the next sample; reported with the call
    that did it), ``rti_status`` (an :class:`RTIStatus`), ``qp_status``, ``soft``, ``slack_max``,
    ``terminal_slack_max``, ``fallback_qp``, ``plan_lost``, ``iteration_cap`` (the deadline's cap,
    0 without one), ``state_outside_bounds`` and ``start_clipped``.
    A failed step falls back to the shifted previous plan's control (the last applied control
    where that is not finite, clipped) and is reported (``success=False``, counted in
    :attr:`failures`), never hidden and never raised.

    **No NLP solve after** :meth:`reset`. IPOPT (``init_solver``) runs only there. A plan that is
    lost (its linearisation not finite, or the NumPy path's plan not finite) gets no QP: the
    feedback returns the fallback control at once (``RTIStatus.NONFINITE_DATA``,
    ``stats["plan_lost"]``), and the preparation that follows restores the plan from the measured
    state without an NLP solve: the model's rollout under the plan's controls, or, if that is not
    finite, a constant plan at the measured state with held controls (``stats["restored"]``,
    ``stats["restoration"]``; counted in :attr:`restorations` and, for lost plans, :attr:`reinits`).
    After an ordinary failed step the same restoration runs there with ``on_failure="rollout"``.

    **A start outside the state bounds.** An :class:`~ocrl.ocp.problem.OCP` refuses such an
    ``x0``; :meth:`reset` does not: its initial NLP plans from ``x0`` clipped into the bounds
    (:attr:`start_clipped`), and the first feedbacks from the measured state, whose bounds the QP
    softens in its slack fallback. Every call reports ``stats["state_outside_bounds"]`` (the
    measured state outside the OCP's state bounds) so that a closed loop can count such samples.

    :meth:`predicted_state` is the plan's first node after the last preparation: the model's
    prediction of the next measured state (e.g. to fill a measurement that has NaN entries).
    """

    def __init__(
        self,
        ocp: OCP,
        qp: str = "auto",
        codegen: bool | str = "auto",
        init_solver=None,
        soft_state_bounds: str = "fallback",
        slack_weights: tuple[float, float] = (1e3, 1e1),
        init_multistart: bool = True,
        condensing: int | str = "auto",
        deadline_ms: float | None = None,
        qp_iter_max: int = 50,
        qp_tol: float = 1e-8,
        backend: str = "auto",
        on_failure: str = "rollout",
        soft_terminal: bool = False,
        terminal_slack_weights: tuple[float, float] = (1e3, 1e1),
    ) -> None:
        if backend not in ("auto", "kernel", "python"):
            raise ValueError(f"backend must be 'auto', 'kernel' or 'python', got {backend!r}")
        if qp not in RTI_QP_BACKENDS:
            raise ValueError(f"unknown RTI QP backend {qp!r}; choose one of {RTI_QP_BACKENDS}")
        if soft_state_bounds not in ("fallback", "always", "never"):
            raise ValueError(f"soft_state_bounds must be 'fallback', 'always' or 'never', got {soft_state_bounds!r}")
        if deadline_ms is not None and not (np.isfinite(deadline_ms) and deadline_ms > 0):
            raise ValueError(f"deadline_ms must be a positive number of milliseconds, got {deadline_ms!r}")
        if on_failure not in ("rollout", "keep"):
            raise ValueError(f"on_failure must be 'rollout' or 'keep', got {on_failure!r}")
        if int(qp_iter_max) < 1:
            raise ValueError(f"qp_iter_max must be >= 1, got {qp_iter_max!r}")
        tw = np.asarray(terminal_slack_weights, float)
        if tw.shape != (2,) or not np.all(np.isfinite(tw)) or tw[0] <= 0 or tw[1] < 0:
            raise ValueError("terminal_slack_weights must be (l1 > 0, l2 >= 0), got "
                             f"{terminal_slack_weights!r}")
        super().__init__(ocp.nu, ocp.nx, ocp.u_min, ocp.u_max)
        self.ocp = ocp
        self.ms = MultipleShooting(ocp)
        self.soft_terminal = bool(soft_terminal) and self.ms.ng_terminal > 0
        self.terminal_slack_weights = (float(tw[0]), float(tw[1]))
        self.qp_name = qp
        self.p = ocp.p.copy()
        #: time of the sample the prepared QP is for (where a time-varying reference is read)
        self._t_prep = 0.0
        self._init_solver = init_solver
        self.init_multistart = bool(init_multistart)
        self.deadline_ms = None if deadline_ms is None else float(deadline_ms)
        self.qp_iter_max = int(qp_iter_max)
        self.qp_tol = float(qp_tol)
        self.slack_weights = slack_weights
        #: largest accepted state change of one QP step; larger steps count as failures
        self.max_step = 1e3
        self._bounded = np.nonzero(np.isfinite(ocp.x_min) | np.isfinite(ocp.x_max))[0]
        self._x_lo, self._x_hi = ocp.x_min.copy(), ocp.x_max.copy()
        self.failures = 0
        self.reinits = 0
        self.deadline_misses = 0
        self.restorations = 0
        self.start_clipped = False
        self.on_failure = on_failure
        self.init_time_s = 0.0
        self._kernel = None
        #: the kernel evaluates the learned residual itself (batched over the intervals)
        self.kernel_residual = False
        self._w = None
        #: the kernel's measured ms per interior point iteration of its hard, uncondensed and slack QPs
        self.qp_iteration_ms: np.ndarray | None = None
        self._prep_status = 0
        self._prep_ok = True
        self._lost = False
        self._pending_restore = False
        self._cap = 0
        #: ms of the deadline kept for the feedback's Python work after the QPs
        self._margin_ms = 0.1
        self._x_pred: np.ndarray | None = None
        self._u0 = np.zeros(ocp.nu)
        self._u_last = np.clip(np.zeros(ocp.nu), ocp.u_min, ocp.u_max)
        from ocrl.ocp.kernel import kernel_available

        can = qp in ("auto", "hpipm") and codegen_enabled(codegen) and ocp.integrator == "rk4" and kernel_available()
        if backend == "kernel" and not can:
            raise ValueError("backend='kernel' needs qp='auto' or 'hpipm', RK4, code generation and a C compiler "
                             "(and CasADi's HPIPM)")
        # the plan's restoration after failed steps and lost plans (always built: a lost plan is
        # restored whatever on_failure says)
        self._rollout = self._build_rollout(can or codegen_enabled(codegen))
        if can and backend != "python":
            self._build_kernel(soft_state_bounds, condensing)
            return
        if deadline_ms is not None:
            raise ValueError("deadline_ms needs the compiled kernel (qp='auto' or 'hpipm' with a C compiler and RK4)")
        if self.soft_terminal:
            raise ValueError("soft_terminal needs the compiled kernel (qp='auto' or 'hpipm' with a C compiler and "
                             "RK4); the NumPy path softens the terminal rows only in its slack QP")
        self._build_functions(codegen)
        N = ocp.N
        n_path = self._path_nodes.size * self.ms.ng_path + self.ms.ng_terminal
        if n_path and qp not in ("auto", "proxsuite", "osqp"):
            raise ValueError(
                f"RTI QP backend {qp!r} does not handle path or terminal constraints without the compiled kernel; "
                "use a condensed one ('auto', 'proxsuite', 'osqp')"
            )
        self.soft_mode = soft_state_bounds if len(self._bounded) + n_path > 0 else "never"
        n_s = N * len(self._bounded) + n_path
        n_u = N * ocp.nu
        dense = {"proxsuite": DenseProxQP, "osqp": _DenseOSQP, "auto": DenseProxQP}.get(qp)
        self._fallback_hpipm = qp == "auto" and not n_path
        if self._fallback_hpipm:
            self.soft_mode = "never"  # the fallback is HPIPM on the sparse QP
            self._hpipm = None
        if dense is not None:
            self._qp = dense(n_u, n_s + n_u, max_iter=100) if qp == "auto" else dense(n_u, n_s + n_u)
            soft_iter = {"max_iter": 100} if qp == "auto" else {}  # "auto" is the real-time mode
            self._qp_soft = dense(n_u + n_s, 3 * n_s + n_u, **soft_iter) if self.soft_mode != "never" else None
        elif qp == "hpipm":
            self._sparse = "hpipm"
            self._hpipm = None
        else:
            self._sparse = make_qp(qp.split("-")[0])
        self._z = None
        self._y = None
        self._soft_used, self._slack_max, self._used_fallback = False, 0.0, False

    @property
    def backend(self) -> str:
        """``"kernel"`` (compiled, HPIPM) or ``"python"`` (the NumPy condensing)."""
        return "kernel" if self._kernel is not None else "python"

    @property
    def w(self) -> np.ndarray | None:
        """The current plan, packed ``[x_0, u_0, ..., x_N]`` (the linearisation point)."""
        if self._kernel is not None:
            return None if self._w is None else self._kernel.plan()
        return self._w

    @w.setter
    def w(self, value) -> None:
        self._w = None if value is None else np.asarray(value, float)
        if self._kernel is not None and self._w is not None:
            self._kernel.set_plan(self._w)

    # ------------------------------------------------------------------ set-up
    def _interval_linearisation(self, x, u, p, residual: bool = True, ode=None) -> ca.Function:
        """``(x, u, p) -> (x_next, dx_next/dx, dx_next/du)`` of one interval.

        For RK4 with several substeps, one substep and its Jacobians are an SX function that an MX
        function chains (``A = A_s ... A_1``, ``B = A_s (... B_1) + B_s``): the generated code holds
        the substep once, not ``substeps`` unrolled copies (for a Leo-sized model a 4x smaller file
        that compiles in a fraction of the time). ``residual=False``: without the OCP's learned
        residual (the nominal map, for :meth:`_nominal_linearisation`), whose ``ode`` (default
        the OCP's) may take other parameters ``p``.
        """
        ocp, ms = self.ocp, self.ms
        ode = ocp.ode if ode is None else ode
        from ocrl.models.system import chain_substeps, held_acceleration, rk4_steps

        if ocp.integrator != "rk4" or ocp.substeps == 1:
            if residual or ocp.residual is None:
                xn = ms.F(x, u, p)
            else:
                xn = rk4_steps(ode, x, u, p, ocp.dt, 1)
            return ca.Function("rti_lin", [x, u, p], [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)])
        x1 = rk4_steps(ode, x, u, p, ocp.dt / ocp.substeps, 1)
        step = ca.Function("rti_substep", [x, u, p], [x1, ca.jacobian(x1, x), ca.jacobian(x1, u)], ["x", "u", "p"],
                           ["x1", "A", "B"])
        lin = chain_substeps(step, ocp.substeps, "rti_lin")
        if ocp.residual is None or not residual:
            return lin
        # the learned residual, once per interval (not per substep): its value and Jacobians added
        d = held_acceleration(ocp.residual(x, u, p), ocp.dt)
        res = ca.Function("rti_residual", [x, u, p], [d, ca.jacobian(d, x), ca.jacobian(d, u)])
        xm, um, pm = (ca.MX.sym(n, s.sparsity()) for n, s in zip("xup", (x, u, p), strict=True))
        (xn, A, B), (dn, dA, dB) = lin(xm, um, pm), res(xm, um, pm)
        return ca.Function("rti_lin", [xm, um, pm], [xn + dn, A + dA, B + dB])

    def _kernel_residual(self):
        """The :class:`~ocrl.models.residual.MLPSpec` of the OCP's learned residual when the kernel
        can evaluate it itself (batched over the intervals, its weights runtime data), else ``None``
        (no residual, or a residual function without one: the generated linearisation holds it)."""
        from ocrl.models.residual import mlp_spec

        ocp = self.ocp
        spec = None if ocp.residual is None else mlp_spec(ocp.residual)
        if spec is None or 2 * spec.widths[-1] != ocp.nx or spec.theta_offset + spec.n_theta > ocp.np \
                or max(spec.inputs) >= ocp.nx + ocp.nu:
            return None
        return spec

    def _nominal_linearisation(self, x, u, p, spec):
        """The interval's linearisation without the learned residual (which the kernel evaluates
        for all intervals at once, ``spec``: :meth:`_kernel_residual`), and the indices of ``p`` it
        takes: all but ``theta`` when the nominal model does not read it (thousands of entries that
        mapping the function over the intervals would otherwise copy into every interval), else
        ``None`` (all of ``p``)."""
        ocp = self.ocp
        th = np.arange(spec.theta_offset, spec.theta_offset + spec.n_theta)
        rest = np.setdiff1d(np.arange(ocp.np), th)
        if ca.depends_on(ocp.ode(x, u, p), p[th.tolist()]):
            return self._interval_linearisation(x, u, p, residual=False), None
        pa = ca.SX.sym("p", rest.size)
        p_full = ca.SX.zeros(ocp.np)
        p_full[rest.tolist()] = pa
        ode = ca.Function("ode", [x, u, pa], [ocp.ode(x, u, p_full)], ["x", "u", "p"], ["xdot"])
        return self._interval_linearisation(x, u, pa, residual=False, ode=ode), rest

    def _add_batched_residual(self, Fk, Ak, Bk, spec):
        """The learned residual held over each interval added to the nominal maps and Jacobians of
        all ``N`` intervals (``nx x N``, ``nx x nx N``, ``nx x nu N``), from its values ``r``
        (``nv x N``) and Jacobians ``dr/dz`` (``nv x n_in N``) that the kernel computes (two new
        inputs, returned): ``[dt^2 / 2 r; dt r]`` and its Jacobians, in whole-matrix operations."""
        from ocrl.models.system import held_acceleration

        ocp = self.ocp
        N, nx, nu, n_in, nv = ocp.N, ocp.nx, ocp.nu, spec.widths[0], spec.widths[-1]
        R, J = ca.MX.sym("r", nv, N), ca.MX.sym("drdz", nv, n_in * N)
        # dr/dx and dr/du of every node: the columns of dr/dz at the inputs' places, a zero column
        # (the last) where a state or control is not an input
        col = {c: i for i, c in enumerate(spec.inputs)}
        Jz = ca.horzcat(J, ca.MX.zeros(nv, 1))

        def gather(cols):
            idx = [n * n_in + col[c] if c in col else n_in * N for n in range(N) for c in cols]
            return Jz[:, idx]

        dt = ocp.dt
        Fk = Fk + held_acceleration(R, dt)
        Ak = Ak + held_acceleration(gather(range(nx)), dt)
        Bk = Bk + held_acceleration(gather(range(nx, nx + nu)), dt)
        return Fk, Ak, Bk, [R, J]

    def _build_rollout(self, compiled: bool) -> ca.Function:
        """``(x0, U, p) -> X``: the model's states at nodes 1..N under the controls ``U``.

        Compiled when the interval map is small; a large model's (a 6-DoF arm's: 1.5 MB of C, 47 s
        of gcc) runs in CasADi's virtual machine: it is evaluated only after a failed step."""
        from ocrl.ocp.ipopt import CODEGEN_MAX_INSTRUCTIONS

        fn = self.ms.rollout_function()
        if compiled and self.ocp.integrator == "rk4" and self.ms.F.n_instructions() <= CODEGEN_MAX_INSTRUCTIONS:
            (fn,) = compile_functions([fn], tag="rti_rollout")
        return fn

    def _restore(self, x: np.ndarray, u_held: np.ndarray, lost: bool) -> str:
        """The plan for the current sample from the measured ``x``, without an NLP solve (in the
        preparation, after a failed step or at a lost plan): the model's rollout from ``x`` under
        the plan's controls (a control that is not finite replaced by the held ``u_held``), or,
        when that rollout is not finite (or beyond ``1e6``), a constant plan at ``x`` with held
        controls. Counted in :attr:`restorations`, and in :attr:`reinits` when the plan was lost.
        Returns ``"rollout"`` or ``"constant"``."""
        ms = self.ms
        u_held = self.clip(u_held)
        _, us = ms.unpack(self.w)
        us = np.where(np.all(np.isfinite(us), axis=1, keepdims=True), us, u_held)
        us = np.clip(us, self.ocp.u_min, self.ocp.u_max)
        with np.errstate(all="ignore"):
            X = np.asarray(self._rollout(x, us.T, self.p), float)
        if np.all(np.isfinite(X)) and np.max(np.abs(X), initial=0.0) <= 1e6:
            self.w, how = ms.pack(np.vstack([x, X.T]), us), "rollout"
        else:
            self.w, how = ms.pack(np.tile(x, (ms.N + 1, 1)), np.tile(u_held, (ms.N, 1))), "constant"
        self.restorations += 1
        if lost:
            self.reinits += 1
        if self._kernel is None:  # the next preparation linearises the restored plan, cold
            self._z = self._y = None
        return how

    def _stage_functions(self, residual_spec=None):
        """SX functions of one interval: the map and its Jacobians, the stage cost's Hessian and
        gradient (Gauss-Newton for least squares), the terminal cost's, the path constraints'.
        With ``residual_spec`` the map is the nominal one (:meth:`_nominal_linearisation`), its
        parameters those at :attr:`_lin_p`."""
        ocp, ms = self.ocp, self.ms
        nx, nu = ocp.nx, ocp.nu
        x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", ocp.np)
        self._lin_p = None
        if residual_spec is None:
            lin = self._interval_linearisation(x, u, p)
        else:
            lin, self._lin_p = self._nominal_linearisation(x, u, p, residual_spec)
        z = ca.vertcat(x, u)
        res = ocp.stage_residual(x, u) if ocp.cost is None and ocp.stage_residual is not None else None
        if res is not None:
            # Gauss-Newton: L = r^T r, Hessian 2 J^T J (positive semidefinite), gradient 2 J^T r
            Jr = ca.jacobian(res, z)
            Hl, gl = 2 * ca.mtimes(Jr.T, Jr), 2 * ca.mtimes(Jr.T, res)
        elif ms.n_ref:
            xr, ur = ca.SX.sym("xr", nx), ca.SX.sym("ur", nu)
            Hl, gl = ca.hessian(ms.Lr(x, u, xr, ur), z)
        else:
            Lz = ms.L(x, u)
            Hl, gl = ca.hessian(Lz, z)
        self.gauss_newton = res is not None
        if ms.n_ref:  # the references are inputs: (x, u, x_ref, u_ref) and (x_N, x_ref_N)
            cost = ca.Function("rti_cost", [x, u, xr, ur], [ca.densify(Hl), ca.densify(gl)])
            Hv, gv = ca.hessian(ms.Vfr(x, xr), x)
            term = ca.Function("rti_term", [x, xr], [ca.densify(Hv), ca.densify(gv)])
        else:
            cost = ca.Function("rti_cost", [x, u], [ca.densify(Hl), ca.densify(gl)])
            Vf = ms.Vf(x)
            Hv, gv = ca.hessian(Vf, x)
            term = ca.Function("rti_term", [x], [ca.densify(Hv), ca.densify(gv)])
        path = None
        self._path_nodes = np.zeros(0, int)
        self._path0 = False
        if ms.ng_path:
            gp = ms.G(x, u)
            path = ca.Function("rti_path", [x, u], [ca.densify(gp), ca.densify(ca.jacobian(gp, x)),
                                                     ca.densify(ca.jacobian(gp, u))])
            # linearised at nodes 1..N-1, and at node 0 when they depend on the control (a
            # state-only constraint at the measured x_0 is data, not a choice)
            self._path0 = bool(ca.depends_on(gp, u))
            self._path_nodes = np.arange(0 if self._path0 else 1, ocp.N)
        self._term_rows = None
        if ms.ng_terminal:
            # the terminal rows g_N(x_N, u_{N-1}) in [lbg, ubg] (equalities: lbg = ubg), linearised
            gt = ms.GN(x, u)
            self._term_rows = ca.Function("rti_terminal_rows", [x, u], [
                ca.densify(gt), ca.densify(ca.jacobian(gt, x)), ca.densify(ca.jacobian(gt, u))])
            self._term_lo, self._term_hi = ms.lbg[-ms.ng_terminal:], ms.ubg[-ms.ng_terminal:]
        return lin, cost, term, path

    def _build_kernel(self, soft_mode: str, condensing) -> None:
        """The compiled kernel: the linearisation of the whole plan as one generated function."""
        from ocrl.ocp.kernel import RTIKernel

        ocp = self.ocp
        nx, nu, N, npar = ocp.nx, ocp.nu, ocp.N, ocp.np
        nz = nx + nu
        # a learned MLP residual is evaluated by the kernel for all intervals at once (batched
        # dense products in C, its weights read from p), its values and Jacobians inputs of lin
        spec = self._kernel_residual()
        self.kernel_residual = spec is not None
        lin, cost, term, path = self._stage_functions(spec)
        # MX keeps the maps as loops (small generated code that compiles in seconds)
        n_ref = self.ms.n_ref
        W, Pall, S = ca.MX.sym("w", N * nz + nx), ca.MX.sym("p", npar + n_ref), ca.MX.sym("shift")
        P, XR, UR = self.ms.split_parameters(Pall)
        XU = ca.reshape(W[: N * nz], nz, N)
        X, U, xN_in = XU[:nx, :], XU[nx:, :], W[N * nz :]
        extra_in = []
        Pl = P if self._lin_p is None else P[self._lin_p.tolist()]
        Fk, Ak, Bk = lin.map(N)(X, U, ca.repmat(Pl, 1, N))
        if spec is not None:
            Fk, Ak, Bk, extra_in = self._add_batched_residual(Fk, Ak, Bk, spec)
        if n_ref:
            Hk, gk = cost.map(N)(X, U, XR[:, :N], UR)
        else:
            Hk, gk = cost.map(N)(X, U)
        disc = ocp.gamma ** np.arange(N) * ocp.dt
        Hk = Hk * ca.DM(np.kron(disc, np.ones((nz, nz))))
        gk = gk * ca.DM(np.tile(disc, (nz, 1)))
        # after a shift the new last node is the model's prediction from the old one
        xN = ca.if_else(S > 0.5, Fk[:, N - 1], xN_in)
        HN, gN = term(xN, XR[:, N]) if n_ref else term(xN)
        outs = [Fk, Ak, Bk, Hk, gk, HN * ocp.gamma**N, gN * ocp.gamma**N, xN]
        ng = self.ms.ng_path
        if path is not None:
            outs += list(path.map(N)(X, U))
        if self._term_rows is not None:  # at the (shifted) last node and the last control
            outs += list(self._term_rows(xN, U[:, N - 1]))
        fn = ca.Function("ocrl_rti_lin", [W, Pall, S, *extra_in], [ca.densify(o) for o in outs])
        #: the kernel's generated linearisation (w, p, shift[, r, dr/dz]) -> (F, A, B, H, g, ...)
        self.kernel_linearisation = fn
        if condensing == "auto":
            # block inputs ~ block state; measured flat around it on the swing-up (nx/nu = 4) and
            # best on the squat (nx/nu = 3), where blocks of 12 intervals took 1.6x longer
            N2 = max(1, int(np.ceil(N / max(1, int(np.ceil(nx / nu))))))
        else:
            N2 = int(condensing)
            if not 1 <= N2 <= N:
                raise ValueError(f"condensing must be 'auto' or a number of blocks in 1..{N}, got {condensing!r}")
        n_soft = len(self._bounded) + len(self._path_nodes) * ng + self.ms.ng_terminal
        self.soft_mode = soft_mode if n_soft else "never"
        term = {}
        if self.ms.ng_terminal:
            term = dict(terminal_lo=self._term_lo, terminal_hi=self._term_hi, soft_terminal=self.soft_terminal,
                        terminal_slack_weights=self.terminal_slack_weights)
        self._kernel = RTIKernel(
            fn, N, nx, nu, npar + n_ref, ng, self._path0, ocp.x_min, ocp.x_max, ocp.u_min, ocp.u_max, N2=N2,
            soft_mode=self.soft_mode, slack_weights=self.slack_weights, iter_max=self.qp_iter_max,
            tol=self.qp_tol, max_step=self.max_step, residual=spec, tag="rti_kernel", **term,
        )
        self.condensing_blocks = self._kernel.N2
        self.codegen = True
        self._kernel.set_parameters(self._parameters())

    def _build_functions(self, codegen) -> None:
        ocp = self.ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        lin, cost, term, path = self._stage_functions()
        lin_m, cost_m = lin.map(N), cost.map(N)
        # MX keeps the maps as loops (small generated code that compiles in seconds); SX would
        # unroll all N intervals into one huge function.
        n_ref = self.ms.n_ref
        X, U, Pall = ca.MX.sym("X", nx, N), ca.MX.sym("U", nu, N), ca.MX.sym("P", ocp.np + n_ref)
        P, XR, UR = self.ms.split_parameters(Pall)
        xN = ca.MX.sym("xN", nx)
        Fk, Ak, Bk = lin_m(X, U, ca.repmat(P, 1, N))
        if n_ref:
            Hk, gk = cost_m(X, U, XR[:, :N], UR)
            HN, gN = term(xN, XR[:, N])
        else:
            Hk, gk = cost_m(X, U)
            HN, gN = term(xN)
        # one flat output: a single call and a single conversion per preparation
        parts = [Fk, Ak, Bk, Hk, gk, HN, gN]
        if path is not None:
            parts += list(path.map(N)(X, U))
        if self._term_rows is not None:
            parts += list(self._term_rows(xN, U[:, N - 1]))
        self._sizes = [int(a.numel()) for a in parts]
        fn = ca.Function("rti_eval", [X, U, Pall, xN], [ca.vertcat(*[ca.vec(a) for a in parts])])
        self.codegen = codegen_enabled(codegen) and ocp.integrator == "rk4"
        if self.codegen:
            (fn,) = compile_functions([fn], tag="rti")
        self._eval = fn
        self._disc = ocp.gamma ** np.arange(N) * ocp.dt

    def set_parameters(self, p) -> None:
        """Model parameters for the next preparation (e.g. an estimate from MHE)."""
        self.p = self.ms.check_p(p)
        if self._kernel is not None:
            self._kernel.set_parameters(self._parameters())

    def _parameters(self) -> np.ndarray:
        """The linearisation's parameters: ``p`` and the references of the prepared sample's nodes."""
        return self.ms.nlp_parameters(self.p, self._t_prep)

    # ------------------------------------------------------------------ protocol hooks
    def predicted_state(self) -> np.ndarray | None:
        """The model's prediction of the current sample's state: the plan's first node after the
        last preparation (after :meth:`reset`: the start state), ``None`` before :meth:`reset`.

        Returns
        -------
        numpy.ndarray or None
            A copy, shape ``(nx,)``; finite (a lost plan is replaced by the one-step prediction
            from the last measured state under the applied control).
        """
        return None if self._x_pred is None else self._x_pred.copy()

    def _reset(self, x0) -> None:
        x0 = self.ocp.x0 if x0 is None else x0
        t0 = time.perf_counter()
        self.failures = 0
        self.reinits = 0
        self.deadline_misses = 0
        self.restorations = 0
        self._t_prep = 0.0
        self._lost = self._pending_restore = False
        # the initial NLP needs a start inside the state bounds: plan from x0 clipped into them
        x0 = np.asarray(x0, float)
        x0c = np.clip(x0, self.ocp.x_min, self.ocp.x_max)
        self.start_clipped = bool(np.any(x0c != x0))
        self._initialise(x0c)
        w = self.w
        u_first = w[self.ms.nx : self.ms.nx + self.ms.nu]
        self._u_last = self.clip(u_first) if np.all(np.isfinite(u_first)) else self.clip(np.zeros(self.ms.nu))
        if self._kernel is not None and self.deadline_ms is not None:
            self._calibrate(x0c)
        self._x_pred = x0.copy()
        self.init_time_s = time.perf_counter() - t0

    def _initialise(self, x0) -> None:
        """The plan from the initial NLP solve (IPOPT with the structured multistart, or
        ``init_solver``): the only NLP solve of a run, in :meth:`reset`."""
        from ocrl.ocp.guesses import solve_multistart
        from ocrl.ocp.ipopt import IpoptSolver

        if self._init_solver is None:
            self._init_solver = IpoptSolver(self.ocp)
        t = self._t_prep
        if self.init_multistart:
            sol = solve_multistart(self._init_solver, x0=x0, p=self.p, t0=t)
        else:
            sol = self._init_solver.solve(x0=x0, p=self.p, t0=t)
        self.init_solution = sol
        self.w = sol.w.copy()
        self._prepare_plan(shift=False)

    def _calibrate(self, x0) -> None:
        """The time per interior point iteration of each of the kernel's QPs before the first sample
        (a deadline's budget needs them): each solved at ``x0`` on the initial plan, twice (the
        second with warm caches), the steps not taken."""
        for _ in range(2):
            self.qp_iteration_ms = self._kernel.calibrate(x0)

    def _prepare_plan(self, shift: bool) -> None:
        """Linearise and prepare the QP at the plan (shifted by one sample first when ``shift``)."""
        if self._kernel is not None:
            if self.ms.n_ref:
                self._kernel.set_parameters(self._parameters())
            self._prep_status = self._kernel.prepare(shift=shift)
            return
        if shift:
            self.w = self.ms.shift(self.w)
            if self._z is not None:
                nu = self.ms.nu
                self._z = np.concatenate([self._z[nu:], self._z[-nu:]])
                self._y = None
        else:
            self._z = self._y = None
        self._prepare_qp()

    def _plan_lost(self) -> bool:
        """No QP can be built at the plan: its linearisation is not finite (or the NumPy path's
        plan is not finite or beyond ``1e6``)."""
        if self._kernel is not None:
            return self._prep_status != 0
        w = self._w
        return not self._prep_ok or not np.all(np.isfinite(w)) or np.max(np.abs(w)) > 1e6

    def _outside(self, x: np.ndarray) -> bool:
        """The measured state is outside the OCP's state bounds (the kernel checks it in C)."""
        return bool(((x < self._x_lo) | (x > self._x_hi)).any())

    def _fallback_control(self) -> np.ndarray:
        """A failed step's control: the shifted plan's first control if finite, else the last
        applied control, clipped."""
        nx, nu = self.ms.nx, self.ms.nu
        u = self.w[nx : nx + nu]
        return self.clip(u if np.all(np.isfinite(u)) else self._u_last)

    def _compute(self, x: np.ndarray, t: float) -> np.ndarray:
        call = self._call
        call["start_clipped"] = self.start_clipped
        self._x_meas = x
        lost = self._lost = self._plan_lost()
        if lost:
            # no QP at a lost plan, and no NLP solve here: the fallback control at once; the
            # preparation restores the plan (outside this timed feedback)
            self._pending_restore = True
            ok, status, iters = False, RTIStatus.NONFINITE_DATA.value, 0
            call.update(soft=False, slack_max=0.0, terminal_slack_max=0.0, fallback_qp=False,
                        state_outside_bounds=self._outside(x))
            u = self._fallback_control()
        elif self._kernel is not None:
            ok, status, iters = self._feedback(None)
            # [status, iterations, soft, slack_max, residuals (4), uncondensed, terminal slack, budget hit,
            #  granted, outside the state bounds]
            i = self._info.tolist()
            call.update(soft=bool(i[2]), slack_max=i[3], terminal_slack_max=i[9], fallback_qp=bool(i[8]),
                        qp_residual=max(i[4:8]), state_outside_bounds=bool(i[12]))
            u = self._u0 if ok else self._fallback_control()  # the kernel's control is inside its bounds
        else:
            nx, nu = self.ms.nx, self.ms.nu
            ok, status, iters = self._feedback(x - self._w[:nx])
            call.update(soft=self._soft_used, slack_max=self._slack_max, terminal_slack_max=0.0,
                        fallback_qp=self._used_fallback, state_outside_bounds=self._outside(x))
            u = self.clip(self._w[nx : nx + nu]) if ok else self._fallback_control()
        if not ok:
            self._pending_restore = self._pending_restore or self.on_failure == "rollout"
        call["plan_lost"] = lost
        call["iteration_cap"] = self._cap
        self._report(ok, status, iters)
        return u

    def _report(self, ok: bool, status: str, iters: int) -> None:
        miss = status == "deadline"
        if miss:
            self.deadline_misses += 1
        self._call.update(qp_status=status, qp_iterations=iters, deadline_miss=miss, restored=False)
        if ok:
            self.set_status("solved", True, iters, rti_status=RTIStatus.SOLVED)
        else:
            # Fallback: the plan of the previous sample (already shifted), reported as a failure.
            self.failures += 1
            rti_status = _STATUS_OF.get(status, RTIStatus.QP_FAILED)
            self.set_status(f"qp_failed:{status}", False, iters, rti_status=rti_status, reinits=self.reinits,
                            deadline_misses=self.deadline_misses)

    def _prepare(self, x: np.ndarray, t: float, u: np.ndarray) -> None:
        if self._pending_restore:
            # after a failed step (on_failure="rollout") or at a lost plan: the plan for this
            # sample from the measured state, without an NLP solve (reported with this call)
            self._call["restored"] = True
            self._call["restoration"] = self._restore(x, self._u_last, self._lost)
            self._pending_restore = False
        self._t_prep = float(t) + self.ocp.dt  # the next sample's QP
        self._prepare_plan(shift=True)
        xp = self.w[: self.ms.nx]
        if not np.all(np.isfinite(xp)):  # the plan is lost: the model's one step from x under u
            with np.errstate(all="ignore"):
                xp = np.asarray(self.ms.F(x, self._u_last, self.p), float).ravel()
            if not np.all(np.isfinite(xp)):
                xp = x
        self._x_pred = np.array(xp, float)

    def _budget_ms(self) -> float:
        """What is left of the deadline for the QPs of this feedback (0: no deadline; at least a
        microsecond: the first QP always gets an iteration)."""
        if self.deadline_ms is None:
            return 0.0
        spent = 1e3 * (time.perf_counter() - self._t_call)
        return max(1e-3, self.deadline_ms - spent - self._margin_ms)

    def _feedback_kernel(self, dx0) -> tuple[bool, str, int]:
        """One kernel feedback for the measured state of this call (``dx0`` is implied). With a
        deadline, the QPs it tries share what is left of it: each gets the interior point
        iterations that fit (from its own measured time per iteration; ``stats["iteration_cap"]``
        is their sum), and a fallback that does not fit is not tried (a ``DEADLINE`` step)."""
        k = self._kernel
        code, self._u0 = k.feedback(self._x_meas, self._budget_ms() if self.deadline_ms is not None else 0.0)
        info = self._info = k.last_info
        self._cap = int(info[11])  # the iterations granted
        status = _KERNEL_TO_STATUS[code]
        if status is not RTIStatus.SOLVED and self.deadline_ms is not None and info[10]:  # the budget stopped it
            status = RTIStatus.DEADLINE
        return status is RTIStatus.SOLVED, status.value, int(info[1])

    # ------------------------------------------------------------------ the two phases
    def _prepare_qp(self) -> None:
        """The NumPy path's preparation: linearise, then condense. Non-finite data (a lost plan's
        linearisation, or a condensing that overflows over a long unstable horizon) raises no
        warning: it is checked (``_prep_ok``: the linearisation, ``_cond_ok``: the condensed QP)
        and the feedback reports ``nonfinite_data``."""
        self._cond_ok = False
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            self._prepare_qp_data()

    def _prepare_qp_data(self) -> None:
        ms, ocp = self.ms, self.ocp
        nx, nu, N = ms.nx, ms.nu, ms.N
        xs, us = ms.unpack(self.w)
        flat = np.asarray(self._eval(xs[:-1].T, us.T, self._parameters(), xs[-1])).ravel()
        self._prep_ok = bool(np.all(np.isfinite(flat)))
        if not self._prep_ok:  # a lost plan: no QP (the feedback restores the plan, see _compute)
            return
        Fk, Ak, Bk, Hk, gk, HN, gN, *rest = np.split(flat, np.cumsum(self._sizes)[:-1])
        path = rest[:3] if ms.ng_path else []
        term_rows = rest[-3:] if ms.ng_terminal else []
        nz = nx + nu
        # CasADi is column-major: a (r, c) block comes back as its transpose when reshaped row-major
        A = Ak.reshape(N, nx, nx).transpose(0, 2, 1)  # (N, nx, nx)
        B = Bk.reshape(N, nu, nx).transpose(0, 2, 1)  # (N, nx, nu)
        c = Fk.reshape(N, nx) - xs[1:]  # defects (N, nx)
        H = Hk.reshape(N, nz, nz).transpose(0, 2, 1) * self._disc[:, None, None]
        g = gk.reshape(N, nz) * self._disc[:, None]
        HN = HN.reshape(nx, nx).T * ocp.gamma**N
        gN = gN * ocp.gamma**N
        if hasattr(self, "_sparse") or self._fallback_hpipm:
            if not hasattr(self, "_Jorder"):
                self._build_sparse_pattern()
            J = self._Jtemplate.copy()
            J.data = np.concatenate([-np.concatenate([A, B], axis=2).reshape(-1), np.ones(N * nx)])[self._Jorder]
            if not hasattr(self, "_Htemplate"):
                # full dense blocks (explicit zeros kept): CSC data = each block's columns in order
                self._Htemplate = sp.block_diag([np.ones((nz, nz))] * N + [np.ones((nx, nx))], format="csc")
                self._Htemplate.sort_indices()
                assert self._Htemplate.nnz == N * nz * nz + nx * nx
            Hs = self._Htemplate.copy()
            Hs.data = np.concatenate([H.transpose(0, 2, 1).reshape(-1), HN.T.reshape(-1)])
            self._sp = (Hs, np.concatenate([*g, gN]), J, c.ravel())
            if not self._fallback_hpipm:
                return
        # Condensing: dx_k = Phi_k dx0 + Gam_k dU + sig_k for k = 0..N
        nU = N * nu
        Phi = np.empty((N + 1, nx, nx))
        Gam = np.zeros((N + 1, nx, nU))
        sig = np.zeros((N + 1, nx))
        Phi[0] = np.eye(nx)
        for k in range(N):
            Phi[k + 1] = A[k] @ Phi[k]
            Gam[k + 1, :, : k * nu] = A[k] @ Gam[k, :, : k * nu]
            Gam[k + 1, :, k * nu : (k + 1) * nu] = B[k]
            sig[k + 1] = A[k] @ sig[k] + c[k]
        Hxx = np.concatenate([H[:, :nx, :nx], HN[None]], axis=0)  # (N+1, nx, nx)
        Hxu = H[:, :nx, nx:]  # (N, nx, nu)
        gx = np.concatenate([g[:, :nx], gN[None]], axis=0)
        G2 = Gam.reshape((N + 1) * nx, nU)
        QG = np.matmul(Hxx, Gam).reshape((N + 1) * nx, nU)
        QPhi = np.matmul(Hxx, Phi).reshape((N + 1) * nx, nx)
        Qsig = np.matmul(Hxx, sig[:, :, None])[:, :, 0] + gx
        Hc = G2.T @ QG
        # cross terms u_k x_k of the stage costs (zero for the usual separate weights)
        HuxT = Hxu.transpose(0, 2, 1)  # (N, nu, nx)
        cross = np.matmul(HuxT, Gam[:N]).reshape(nU, nU)
        cross_x0 = np.matmul(HuxT, Phi[:N]).reshape(nU, nx)
        cross_s = np.matmul(HuxT, sig[:N, :, None]).reshape(nU)
        Hc += cross + cross.T
        idx = np.arange(N)[:, None, None] * nu
        r = (idx + np.arange(nu)[None, :, None]).repeat(nu, axis=2)
        Hc[r, r.transpose(0, 2, 1)] += H[:, nx:, nx:]
        Hc = 0.5 * (Hc + Hc.T)
        Hc[np.diag_indices(nU)] += 1e-10
        self._Hc = Hc
        self._gc0 = G2.T @ Qsig.reshape(-1) + g[:, nx:].reshape(-1) + cross_s
        self._Gx0 = G2.T @ QPhi + cross_x0
        # inequality rows: bounded states at nodes 1..N, then the controls
        xs_b = xs[1:, self._bounded]  # (N, nb)
        Cx = Gam[1:, self._bounded, :].reshape(-1, nU)
        self._Cx_phi = Phi[1:, self._bounded, :].reshape(-1, nx)
        self._Cx_sig = sig[1:, self._bounded].reshape(-1)
        self._lx = (ocp.x_min[self._bounded] - xs_b).reshape(-1)
        self._ux = (ocp.x_max[self._bounded] - xs_b).reshape(-1)
        if path:
            # g_k + Gx_k dx_k + Gu_k du_k >= 0 with dx_k = Phi_k dx0 + Gam_k dU + sig_k, appended
            # to the state-bound rows (softened with them in the slack QP)
            ng, nodes = ms.ng_path, self._path_nodes
            gk_p = path[0].reshape(N, ng)[nodes]
            Gx = path[1].reshape(N, nx, ng).transpose(0, 2, 1)[nodes]
            Gu = path[2].reshape(N, nu, ng).transpose(0, 2, 1)[nodes]
            Cp = np.matmul(Gx, Gam[nodes])  # (n, ng, nU)
            for i, k in enumerate(nodes):
                Cp[i, :, k * nu : (k + 1) * nu] += Gu[i]
            Cx = np.vstack([Cx, Cp.reshape(-1, nU)])
            self._Cx_phi = np.vstack([self._Cx_phi, np.matmul(Gx, Phi[nodes]).reshape(-1, nx)])
            self._Cx_sig = np.concatenate([self._Cx_sig, np.matmul(Gx, sig[nodes, :, None]).reshape(-1)])
            self._lx = np.concatenate([self._lx, -gk_p.reshape(-1)])
            self._ux = np.concatenate([self._ux, np.full(gk_p.size, np.inf)])
        if term_rows:
            # lo <= g_N + Gx dx_N + Gu du_{N-1} <= hi with dx_N = Phi_N dx0 + Gam_N dU + sig_N
            nt = ms.ng_terminal
            gT = term_rows[0]
            GxT = term_rows[1].reshape(nx, nt).T
            GuT = term_rows[2].reshape(nu, nt).T
            Ct = GxT @ Gam[N]
            Ct[:, (N - 1) * nu :] += GuT
            Cx = np.vstack([Cx, Ct])
            self._Cx_phi = np.vstack([self._Cx_phi, GxT @ Phi[N]])
            self._Cx_sig = np.concatenate([self._Cx_sig, GxT @ sig[N]])
            self._lx = np.concatenate([self._lx, self._term_lo - gT])
            self._ux = np.concatenate([self._ux, self._term_hi - gT])
        self._C = np.vstack([Cx, np.eye(nU)])
        self._Cx = Cx
        self._soft_C = None
        self._lu = (ocp.u_min - us).reshape(-1)
        self._uu = (ocp.u_max - us).reshape(-1)
        self._Gam, self._Phi, self._sig = Gam, Phi, sig
        self._cond_ok = all(bool(np.all(np.isfinite(a))) for a in (Hc, self._gc0, self._Gx0, Cx, self._Cx_phi,
                                                                     self._Cx_sig, Phi, Gam, sig))

    def _feedback(self, dx0: np.ndarray) -> tuple[bool, str, int]:
        if self._kernel is not None:
            return self._feedback_kernel(dx0)
        if hasattr(self, "_sparse"):
            return self._feedback_sparse(dx0)
        with np.errstate(over="ignore", invalid="ignore"):
            return self._feedback_dense(dx0)

    def _feedback_dense(self, dx0: np.ndarray) -> tuple[bool, str, int]:
        """The condensed QP (with the sparse HPIPM QP as ``"auto"``'s fallback)."""
        if not self._cond_ok:  # the condensing overflowed (a long unstable horizon)
            if self._fallback_hpipm:
                self._z = self._y = None
                ok2, status2, it2 = self._feedback_hpipm(dx0)
                self._soft_used, self._slack_max, self._used_fallback = False, 0.0, ok2
                return ok2, f"{RTIStatus.NONFINITE_DATA.value}->hpipm:{status2}", it2
            return False, RTIStatus.NONFINITE_DATA.value, 0
        g = self._gc0 + self._Gx0 @ dx0
        off = self._Cx_phi @ dx0 + self._Cx_sig
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(off))):
            return False, RTIStatus.NONFINITE_DATA.value, 0
        soft = self.soft_mode == "always"
        if not soft:
            lo = np.concatenate([self._lx - off, self._lu])
            hi = np.concatenate([self._ux - off, self._uu])
            z, y, ok, status, it = self._qp.solve(self._Hc, g, self._C, lo, hi, self._z, self._y)
            if not ok or not np.all(np.isfinite(z)):
                self._qp.reset()
                if self._fallback_hpipm:
                    self._z = self._y = None
                    ok2, status2, it2 = self._feedback_hpipm(dx0)
                    self._soft_used, self._slack_max = False, 0.0
                    self._used_fallback = ok2
                    return ok2, f"{status}->hpipm:{status2}", it + it2
                soft = self.soft_mode == "fallback"
                if not soft:
                    self._z = self._y = None
                    return False, status, it
        if soft:
            z, y, ok, status, it = self._solve_soft(g, off)
            if not ok or not np.all(np.isfinite(z)):
                self._qp_soft.reset()
                self._z = self._y = None
                return False, status, it
            self._soft_used = True
            nU = self.ms.N * self.ms.nu
            self._slack_max = float(np.max(z[nU:], initial=0.0))
            z = z[:nU]
            y = None
        else:
            self._soft_used = False
            self._slack_max = 0.0
        self._used_fallback = False
        ms = self.ms
        dX = self._Phi @ dx0 + self._Gam @ z + self._sig  # (N+1, nx)
        if not np.all(np.isfinite(dX)) or np.max(np.abs(dX)) > self.max_step:
            # a "solved" QP whose step leaves any sensible region: do not take it
            self._qp.reset()
            self._z = self._y = None
            return False, "step_rejected", it
        self._z, self._y = z, y
        xs, us = ms.unpack(self.w)
        self.w = ms.pack(xs + dX, us + z.reshape(ms.N, ms.nu))
        return True, status, it

    def _solve_soft(self, g, off):
        """The condensed QP with slacks s >= 0 on the state bounds: l - s <= Cx dU + off <= u + s."""
        nU = self.ms.N * self.ms.nu
        Cx = self._Cx
        ns = Cx.shape[0]
        if self._soft_C is None:
            I = np.eye(ns)
            self._soft_C = np.block([[Cx, I], [Cx, -I], [np.eye(nU), np.zeros((nU, ns))], [np.zeros((ns, nU)), I]])
            r2 = self.slack_weights[1]
            Hs = np.zeros((nU + ns, nU + ns))
            Hs[:nU, :nU] = self._Hc
            Hs[nU:, nU:] = r2 * np.eye(ns)
            self._soft_H = Hs
        inf = np.full(ns, np.inf)
        gs = np.concatenate([g, self.slack_weights[0] * np.ones(ns)])
        lo = np.concatenate([self._lx - off, -inf, self._lu, np.zeros(ns)])
        hi = np.concatenate([inf, self._ux - off, self._uu, inf])
        z0 = None if self._z is None else np.concatenate([self._z[:nU], np.zeros(ns)])
        return self._qp_soft.solve(self._soft_H, gs, self._soft_C, lo, hi, z0, None)

    def _feedback_hpipm(self, dx0: np.ndarray) -> tuple[bool, str, int]:
        """The sparse QP with HPIPM (the "auto" fallback)."""
        return self._feedback_sparse(dx0, use_hpipm=True)

    def _feedback_sparse(self, dx0: np.ndarray, use_hpipm: bool | None = None) -> tuple[bool, str, int]:
        """The uncondensed QP: HPIPM, or the OSQP/ProxSuite backend of ``qp="*-sparse"``."""
        ms = self.ms
        Hs, gs, J, c = self._sp
        lbw, ubw = ms.bounds(self.w[: ms.nx] + dx0)
        if use_hpipm is None:
            use_hpipm = self._sparse == "hpipm"
        if use_hpipm:
            x, ok, status, it = self._solve_hpipm(Hs, gs, J, c, lbw - self.w, ubw - self.w)
        else:
            Afull = sp.vstack([J, sp.eye(ms.nw, format="csc")], format="csc")
            res = self._sparse.solve(
                Hs, gs, Afull, np.concatenate([c, lbw - self.w]), np.concatenate([c, ubw - self.w])
            )
            x, ok, status, it = res.x, res.success, res.status, res.iterations
            if not ok:
                self._sparse.reset()
        if not ok or not np.all(np.isfinite(x)) or np.max(np.abs(x)) > self.max_step:
            return False, status if not ok else "step_rejected", it
        self.w = self.w + x
        return True, status, it

    def _solve_hpipm(self, H, g, J, c, lbx, ubx):
        ms = self.ms
        nx, nu, N = ms.nx, ms.nu, ms.N
        if self._hpipm is None:

            def spars(M):
                return ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist())

            self._hp_sp = (spars(H), spars(J))
            opts = {
                "N": N,
                "nx": [nx] * (N + 1),
                "nu": [nu] * N + [0],
                "ng": [0] * (N + 1),
                "hpipm": {"iter_max": 100},
                "error_on_fail": False,
            }
            self._hpipm = ca.conic("rti_hpipm", "hpipm", {"h": self._hp_sp[0], "a": self._hp_sp[1]}, opts)
        big = 1e10  # HPIPM wants finite box bounds
        data = (H.data, g, J.data, c, lbx, ubx)
        if not all(np.all(np.isfinite(np.clip(a, -big, big))) for a in data):
            # NaN/inf in the QP (a lost linearisation point): a failed QP, not an exception
            return np.full(self.ms.nw, np.nan), False, RTIStatus.NONFINITE_DATA.value, 0
        try:
            r = self._hpipm(
                h=ca.DM(self._hp_sp[0], H.data),
                g=g,
                a=ca.DM(self._hp_sp[1], J.data),
                lba=c,
                uba=c,
                lbx=np.clip(lbx, -big, big),
                ubx=np.clip(ubx, -big, big),
            )
        except RuntimeError as exc:  # CasADi's HPIPM interface refusing the data
            return np.full(self.ms.nw, np.nan), False, f"hpipm_error:{str(exc).splitlines()[-1][:80]}", 0
        st = self._hpipm.stats()
        return (
            np.array(r["x"]).ravel(),
            bool(st.get("success", False)),
            str(st.get("return_status")),
            int(st.get("iter_count", -1)),
        )

    def _build_sparse_pattern(self) -> None:
        ms = self.ms
        nx, nu, N = ms.nx, ms.nu, ms.N
        rows, cols = [], []
        for k in range(N):
            base = k * (nx + nu)
            for i in range(nx):
                for j in range(nx + nu):
                    rows.append(k * nx + i)
                    cols.append(base + j)
        for k in range(N):
            nxt = (k + 1) * (nx + nu)
            for i in range(nx):
                rows.append(k * nx + i)
                cols.append(nxt + i)
        rows, cols = np.array(rows), np.array(cols)
        # entry i of the value list lands at position p of the CSC data: remember the map
        J = sp.csc_matrix((np.arange(len(rows), dtype=float) + 1, (rows, cols)), shape=(N * nx, ms.nw))
        self._Jorder = (J.data - 1).astype(int)
        self._Jtemplate = J
