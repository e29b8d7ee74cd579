"""IPOPT (exact Hessian) on the multiple-shooting NLP."""

from __future__ import annotations

import logging
import time

import casadi as ca
import numpy as np

from ocrl.models.codegen import codegen_enabled, compile_nlpsol
from ocrl.ocp.problem import OCP
from ocrl.ocp.solution import OCPSolution
from ocrl.ocp.transcription import MultipleShooting

__all__ = ["IpoptSolver", "CODEGEN_MAX_INSTRUCTIONS"]

log = logging.getLogger(__name__)

#: With ``codegen="auto"``, NLPs whose interval map has more instructions than this are solved
#: uncompiled (a UR5 with a payload parameter, 15 239, did not finish generating and compiling in
#: 15 minutes; the squat's Leo, 7 987, stays compiled as before).
CODEGEN_MAX_INSTRUCTIONS = 10_000


class IpoptSolver:
    """Solve an OCP with IPOPT; build once, solve for any ``x0``, ``p`` and initial guess.

    Parameters
    ----------
    ocp : OCP or MultipleShooting
    tol : float
        IPOPT's KKT tolerance (the thesis's Ch. 3.4: 1e-7).
    max_iter : int
    codegen : bool or "auto"
        Compile the NLP functions to C (cached on disk; see :mod:`ocrl.models.codegen`). ``"auto"``: when
        a compiler exists, the integrator is RK4 and the interval map is at most
        :data:`CODEGEN_MAX_INSTRUCTIONS` long (a larger one is logged and not compiled). Otherwise
        CasADi's virtual machine evaluates it.
    print_level : int
        IPOPT verbosity (0: silent).
    options : dict, optional
        Extra ``nlpsol`` options (e.g. ``{"ipopt.mu_strategy": "monotone"}``).
    warm_start : bool
        Start the interior point close to the guess (small initial barrier, guess multipliers):
        for guesses that are (nearly) optimal, as in receding horizons or refinements.
    """

    name = "ipopt"

    def __init__(
        self,
        ocp: OCP | MultipleShooting,
        tol: float = 1e-7,
        max_iter: int = 3000,
        codegen: bool | str = "auto",
        print_level: int = 0,
        options: dict | None = None,
        warm_start: bool = False,
    ) -> None:
        self.ms = ocp if isinstance(ocp, MultipleShooting) else MultipleShooting(ocp)
        self.ocp = self.ms.ocp
        opts = {
            "ipopt.tol": tol,
            "ipopt.max_iter": int(max_iter),
            "ipopt.print_level": int(print_level),
            "ipopt.sb": "yes",
            "print_time": False,
            "error_on_fail": False,
        }
        if warm_start:
            opts.update(
                {
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.mu_init": 1e-6,
                    "ipopt.warm_start_bound_push": 1e-9,
                    "ipopt.warm_start_mult_bound_push": 1e-9,
                }
            )
        opts.update(options or {})
        t0 = time.perf_counter()
        use_cg = self.ms.expandable and codegen_enabled(codegen)
        size = self.ms.F.n_instructions() if self.ms.expandable else 0
        if use_cg and codegen == "auto" and size > CODEGEN_MAX_INSTRUCTIONS:
            # the exact Hessian of a large model's interval map is generated once but is huge:
            # for a UR5 (13 719 instructions per interval) generating and compiling took > 15 min
            log.warning("not compiling the IPOPT NLP: the interval map has %d instructions (> %d), whose "
                        "derivatives would take many minutes to compile; solving with CasADi's virtual machine "
                        "(codegen=True compiles anyway)", size, CODEGEN_MAX_INSTRUCTIONS)
            use_cg = False
        if use_cg and codegen == "auto" and self.ms.ocp.residual is not None:
            # a learned residual's exact Hessian in SX (second derivatives of an MLP whose weights are
            # symbols) is what explodes: an acrobot with a 16x16 residual generated 92 MB of C that had
            # not compiled after 15 min, although its interval map is below the limit above
            log.info("not compiling the IPOPT NLP of an OCP with a learned residual (its exact Hessian's C "
                     "is huge); solving with CasADi's virtual machine (codegen=True compiles anyway)")
            use_cg = False
        if use_cg:
            self.solver = compile_nlpsol("ocp_ipopt", "ipopt", self.ms.nlp, opts, tag="ocp_ipopt")
        else:
            # No "expand": the mapped SX interval functions keep their derivatives per interval,
            # which builds in milliseconds and evaluates faster than the expanded graph.
            self.solver = ca.nlpsol("ocp_ipopt", "ipopt", self.ms.nlp, opts)
        self.codegen = use_cg
        self.build_time_s = time.perf_counter() - t0

    def solve(self, x0=None, p=None, guess=None, lam_g=None, lam_x=None, options: dict | None = None,
              t0: float = 0.0) -> OCPSolution:
        """Solve from ``x0`` (default: the OCP's) with parameters ``p`` (default: the OCP's).

        Parameters
        ----------
        guess : OCPSolution, array ``w`` or ``(x, u)`` tuple, optional
            Initial guess; a previous solution also warm-starts the multipliers.
        t0 : float
            Time of the first node (where a time-varying ``reference`` is read from).
        """
        ms = self.ms
        x0 = ms.check_x0(x0)
        p = ms.nlp_parameters(p, t0)
        lbw, ubw = ms.bounds(x0)
        args = {"lbx": lbw, "ubx": ubw, "lbg": ms.lbg, "ubg": ms.ubg, "p": p}
        if isinstance(guess, OCPSolution):
            args["x0"] = guess.w
            lam_g = guess.lam_g if lam_g is None else lam_g
            lam_x = guess.lam_x if lam_x is None else lam_x
        elif isinstance(guess, tuple):
            args["x0"] = ms.pack(*guess)
        elif guess is not None:
            args["x0"] = np.asarray(guess, float).ravel()
        else:
            args["x0"] = ms.pack(np.tile(x0, (ms.N + 1, 1)), np.zeros((ms.N, ms.nu)))
        args["x0"] = np.clip(args["x0"], lbw, ubw)
        if lam_g is not None:
            args["lam_g0"] = lam_g
        if lam_x is not None:
            args["lam_x0"] = lam_x
        t0 = time.perf_counter()
        r = self.solver(**args)
        dt = time.perf_counter() - t0
        st = self.solver.stats()
        w = np.array(r["x"]).ravel()
        x, u = ms.unpack(w)
        return OCPSolution(
            status=str(st.get("return_status", "unknown")),
            success=bool(st.get("success", False)),
            cost=float(r["f"]),
            t=ms.t,
            x=x,
            u=u,
            iterations=int(st.get("iter_count", -1)),
            solve_time_s=dt,
            solver=self.name,
            w=w,
            lam_g=np.array(r["lam_g"]).ravel(),
            lam_x=np.array(r["lam_x"]).ravel(),
            info={"codegen": self.codegen},
        )
