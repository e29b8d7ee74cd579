"""The compiled real-time iteration: a C kernel with HPIPM and the problem's generated linearisation.

:class:`RTIKernel` holds one compiled library per problem structure: the CasADi-generated
linearisation of every interval (``ocrl_rti_lin``) and the kernel of ``csrc/rti_kernel.c``,
linked against the HPIPM and BLASFEO libraries that ship with CasADi. Each phase of a sample is
one call into it through :mod:`ctypes`, on buffers allocated once:

* :meth:`RTIKernel.prepare`: shift the plan, linearise, fill the structured QP, condense it
  partially (``N2`` blocks);
* :meth:`RTIKernel.feedback`: the measured state in, HPIPM's interior point method (a Riccati
  recursion over the blocks), the step applied, the first control out.

A learned residual (:meth:`ocrl.models.System.with_residual`, an :class:`~ocrl.models.MLPResidual`)
is not in the generated code: ``csrc/mlp_residual.c`` evaluates it and its Jacobian for all
intervals at once in the preparation (dense matrix products over the batch of nodes, reverse
mode for the Jacobian), reading its weights from the parameters, and hands both to the
linearisation, which adds ``[dt^2 / 2 r; dt r]`` and its derivatives to the nominal intervals'.
The build then takes the nominal problem's seconds whatever the network's size.

The library is compiled once per machine and cached like :mod:`ocrl.models.codegen` (a build
takes a few seconds and is logged); :func:`kernel_available` says whether a compiler and
CasADi's HPIPM are there.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import subprocess
import tempfile
import time
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from ocrl.models.codegen import FLAGS, cache_dir, codegen_enabled, compile_flags, compiler_available

__all__ = ["RTIKernel", "kernel_available", "KERNEL_STATUS"]

log = logging.getLogger(__name__)

#: Kernel status codes (``csrc/rti_kernel.c``) and their names.
KERNEL_STATUS = {
    0: "solved",
    1: "max_iter",
    2: "min_step",
    3: "nan_solution",
    4: "inconsistent_equalities",
    5: "nonfinite_data",
    6: "step_rejected",
    7: "linearisation_failed",
}



def _casadi_dir() -> Path:
    return Path(ca.__file__).resolve().parent


def kernel_available() -> bool:
    """A C compiler, code generation enabled, and CasADi's HPIPM (headers and libraries)."""
    d = _casadi_dir()
    return (
        codegen_enabled("auto")
        and (d / "include" / "hpipm_d_ocp_qp_ipm.h").exists()
        and any((d / n).exists() for n in ("libhpipm.so", "libhpipm.dylib"))
    )


def _kernel_source(name: str = "rti_kernel.c") -> str:
    return resources.files("ocrl.ocp").joinpath(f"csrc/{name}").read_text()


def _vector_flags() -> list[str]:
    """Flags of the batched residual's translation unit: -O3, -fno-trapping-math (its tanh's clamp
    vectorises; NaN still propagates) and the CPU's AVX2/FMA where it has them (x86-64 Linux; they
    enter the cache key, so a library is not reused on a CPU without them)."""
    flags = ["-O3", "-fno-trapping-math"]
    try:
        cpu = Path("/proc/cpuinfo").read_text()
    except OSError:
        return flags
    words = set(cpu.split())
    if {"avx2", "fma"} <= words:
        flags += ["-mavx2", "-mfma"]
    return flags


def _build(lin: ca.Function, tag: str, residual: bool = False) -> Path:
    """The cached library of ``lin`` and the kernel (compiled when absent); with ``residual`` the
    batched MLP (``csrc/mlp_residual.c``) too, in its own translation unit."""
    src = _kernel_source()
    mlp_src = _kernel_source("mlp_residual.c") if residual else ""
    vflags = _vector_flags() if residual else []
    h = hashlib.sha256()
    # the CasADi folder is part of the key: the library is linked to its HPIPM by path (rpath), and
    # one cache serves several environments (a library of a removed venv cannot load)
    for part in (ca.__version__, str(_casadi_dir()), *FLAGS, src, mlp_src, *vflags, lin.serialize()):
        h.update(part.encode())
        h.update(b"\0")
    so = cache_dir() / f"{tag}_{h.hexdigest()[:24]}.so"
    if so.exists():
        return so
    cc = compiler_available()
    if cc is None:
        raise RuntimeError("the RTI kernel needs a C compiler (set CC or install gcc)")
    cdir = _casadi_dir()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as td:
        tdp = Path(td)
        cwd = os.getcwd()
        try:
            os.chdir(td)
            gen = ca.CodeGenerator("ocrl_rti_lin.c", {"with_header": False})
            gen.add(lin)
            gen.generate()
        finally:
            os.chdir(cwd)
        (tdp / "rti_kernel.c").write_text(src)
        tmp = so.with_suffix(f".{os.getpid()}.tmp.so")
        size = (tdp / "ocrl_rti_lin.c").stat().st_size
        flags = compile_flags(size)
        extra = []
        if residual:
            (tdp / "mlp_residual.c").write_text(mlp_src)
            obj = tdp / "mlp_residual.o"
            base = [cc, *vflags, "-fPIC", "-c", str(tdp / "mlp_residual.c"), "-o", str(obj)]
            out = subprocess.run(base, capture_output=True, text=True)
            if out.returncode:
                raise RuntimeError(f"compiling the batched residual failed:\n{' '.join(base)}\n"
                                   f"{out.stderr[-4000:]}")
            extra = ["-DOCRL_WITH_MLP", str(obj)]
        cmd = [cc, *flags, str(tdp / "rti_kernel.c"), str(tdp / "ocrl_rti_lin.c"), *extra, "-o", str(tmp),
               f"-I{cdir / 'include'}", f"-L{cdir}", "-lhpipm", "-lblasfeo", "-lm", f"-Wl,-rpath,{cdir}"]
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode:
            raise RuntimeError(f"compiling the RTI kernel failed:\n{' '.join(cmd)}\n{out.stderr[-4000:]}")
        os.replace(tmp, so)
    took = time.perf_counter() - t0
    (log.warning if took > 5.0 else log.info)(
        "compiled the RTI kernel of %s (the problem's linearisation, %.1f MB of C at %s, and HPIPM) in %.1f s; "
        "cached as %s; codegen=False or OCRL_CODEGEN=0 turns compilation off", tag, size / 1e6, flags[0], took, so)
    return so


#: the batched residual's activations (csrc/mlp_residual.c)
_ACTS = {"tanh": 0, "softplus": 1}

_P = ctypes.POINTER(ctypes.c_double)
_I = ctypes.POINTER(ctypes.c_int)


def _declare(lib) -> None:
    c_int, c_double, c_void_p = ctypes.c_int, ctypes.c_double, ctypes.c_void_p
    lib.ocrl_rti_create.restype = c_void_p
    lib.ocrl_rti_create.argtypes = [c_int, c_int, c_int, c_int, c_int, c_int, c_int, _I, c_int, _I, _P, _P, _P, _P,
                                    c_int, c_int, c_double, c_double, c_int, c_double, c_double, c_int, _P, _P,
                                    c_int, c_double, c_double]
    lib.ocrl_rti_free.argtypes = [c_void_p]
    for name in ("ocrl_rti_set_w", "ocrl_rti_get_w", "ocrl_rti_set_p", "ocrl_rti_info"):
        getattr(lib, name).argtypes = [c_void_p, _P]
    lib.ocrl_rti_prepare.argtypes = [c_void_p, c_int]
    lib.ocrl_rti_prepare.restype = c_int
    lib.ocrl_rti_feedback.argtypes = [c_void_p, _P, c_double, _P, _P]
    lib.ocrl_rti_calibrate.argtypes = [c_void_p, _P, _P]
    lib.ocrl_rti_feedback.restype = c_int
    lib.ocrl_rti_set_residual.argtypes = [c_void_p, c_int, _I, c_int, c_double, c_int, _I]
    lib.ocrl_rti_set_residual.restype = c_int
    lib.ocrl_rti_residual.argtypes = [c_void_p, _P, _P]
    lib.ocrl_rti_residual.restype = c_int


def _dptr(a: np.ndarray):
    return a.ctypes.data_as(_P)


class RTIKernel:
    """The compiled RTI of one problem (see the module docstring).

    Parameters
    ----------
    lin : casadi.Function
        ``(w, p, shift) -> (F, A, B, H, g, HN, gN, xN[, G, Gx, Gu][, GT, GxT, GuT])``: the
        linearisation at the packed plan ``w`` (shifted first when ``shift`` is 1), dense,
        column-major blocks per interval, costs already discounted; path constraints when
        ``ng > 0``; the terminal rows ``g_N(x_N, u_{N-1})`` and their Jacobians when ``nt > 0``.
    N, nx, nu, np, ng : int
        Sizes; ``ng`` path constraints per node (nodes 1..N-1, node 0 too when ``path0``).
    x_min, x_max, u_min, u_max : array_like
        Absolute bounds (``+-inf`` where absent).
    N2 : int
        Blocks of the partial condensing (``N``: none, ``1``: full).
    soft_mode : {"never", "fallback", "always"}
        Slacks on the state bounds and path constraints: never, in a second QP when the hard one
        fails, or always.
    slack_weights : (float, float)
        Linear (exact l1) and quadratic weights of the slacks.
    iter_max : int
        Interior point iterations of a QP (a call may cap them lower).
    tol : float
        HPIPM's tolerances (stationarity, equalities, inequalities, complementarity).
    max_step : float
        A larger step of any variable is rejected (the plan is kept).
    terminal_lo, terminal_hi : array_like, optional
        Bounds of the ``nt`` terminal rows, ``lo <= g_N <= hi`` (``+-inf`` where a side is absent,
        ``lo = hi`` for an equality). The kernel places them on stage ``N - 1`` with the linearised
        last interval substituted (HPIPM has no control at stage ``N``): exact for the QP.
    soft_terminal : bool
        The terminal rows carry slacks in every QP (weights ``terminal_slack_weights``); otherwise
        they are hard, and softened with the state bounds in the slack QP.
    terminal_slack_weights : (float, float)
        Linear (exact l1) and quadratic weights of the terminal slacks with ``soft_terminal``.
    residual : ocrl.models.residual.MLPSpec, optional
        A learned residual evaluated by the kernel for all intervals at once (batched dense
        products, ``csrc/mlp_residual.c``) before ``lin``, which then takes two more inputs: the
        residuals ``r`` (``n_out x N``) and their Jacobians ``dr/dz`` (``n_out x n_in`` per node,
        side by side). Its weights are read from the parameters at every preparation.
    tag : str
        Name prefix of the cached library.
    """

    def __init__(self, lin: ca.Function, N: int, nx: int, nu: int, np_: int, ng: int, path0: bool, x_min, x_max,
                 u_min, u_max, N2: int, soft_mode: str = "fallback", slack_weights=(1e3, 1e1), iter_max: int = 50,
                 tol: float = 1e-8, max_step: float = 1e3, terminal_lo=None, terminal_hi=None,
                 soft_terminal: bool = False, terminal_slack_weights=(1e3, 1e1), residual=None,
                 tag: str = "rti_kernel") -> None:
        modes = {"never": 0, "fallback": 1, "always": 2}
        if soft_mode not in modes:
            raise ValueError(f"soft_mode must be one of {list(modes)}, got {soft_mode!r}")
        if residual is not None:
            if lin.n_in() != 5:
                raise ValueError(f"with a residual lin takes (w, p, shift, r, dr/dz), got {lin.n_in()} inputs")
            if residual.theta_offset + residual.n_theta > np_ or residual.activation not in _ACTS:
                raise ValueError(f"residual {residual} does not fit {np_} parameters or has an unknown activation")
        t0 = time.perf_counter()
        self.path = _build(lin, tag, residual=residual is not None)
        try:
            ctypes.CDLL(str(self.path))
        except OSError as exc:
            # a damaged or unloadable cached library: said in one line, removed and built again
            log.warning("the cached RTI kernel %s does not load (%s); building it again", self.path, exc)
            self.path.unlink(missing_ok=True)
            self.path = _build(lin, tag, residual=residual is not None)
        self.build_time_s = time.perf_counter() - t0
        self._lib = ctypes.CDLL(str(self.path))
        _declare(self._lib)
        self.N, self.nx, self.nu, self.np, self.ng = int(N), int(nx), int(nu), int(np_), int(ng)
        self.N2 = int(min(max(int(N2), 1), self.N))
        self.nw = self.N * (self.nx + self.nu) + self.nx
        x_min, x_max = np.asarray(x_min, float), np.asarray(x_max, float)
        u_min, u_max = np.asarray(u_min, float), np.asarray(u_max, float)
        idxbx = np.nonzero(np.isfinite(x_min) | np.isfinite(x_max))[0].astype(np.int32)
        idxbu = np.nonzero(np.isfinite(u_min) | np.isfinite(u_max))[0].astype(np.int32)
        t_lo = np.zeros(0) if terminal_lo is None else np.asarray(terminal_lo, float).reshape(-1)
        t_hi = np.zeros(0) if terminal_hi is None else np.asarray(terminal_hi, float).reshape(-1)
        if t_lo.shape != t_hi.shape or np.any(np.isnan(t_lo)) or np.any(np.isnan(t_hi)) or np.any(t_lo > t_hi):
            raise ValueError(f"terminal bounds must be of one size, without NaN, lo <= hi; got {t_lo} and {t_hi}")
        self.nt = int(t_lo.size)
        if self.nt and not lin.n_out() == 8 + 3 * (self.ng > 0) + 3:
            raise ValueError(f"lin has {lin.n_out()} outputs; the terminal rows need GT, GxT and GuT last")
        t_lo_c = np.ascontiguousarray(np.where(np.isfinite(t_lo), t_lo, -np.inf))
        t_hi_c = np.ascontiguousarray(np.where(np.isfinite(t_hi), t_hi, np.inf))
        keep = [x_min, x_max, u_min, u_max, idxbx, idxbu, t_lo_c, t_hi_c]
        self._handle = self._lib.ocrl_rti_create(
            self.N, self.nx, self.nu, self.np, self.ng, int(bool(path0)), len(idxbx), idxbx.ctypes.data_as(_I),
            len(idxbu), idxbu.ctypes.data_as(_I), *(_dptr(np.ascontiguousarray(a)) for a in keep[:4]), self.N2,
            modes[soft_mode], float(slack_weights[0]), float(slack_weights[1]), int(iter_max), float(tol),
            float(max_step), self.nt, _dptr(t_lo_c), _dptr(t_hi_c), int(bool(soft_terminal)),
            float(terminal_slack_weights[0]), float(terminal_slack_weights[1]))
        if not self._handle:
            raise MemoryError("the RTI kernel could not allocate its workspace")
        self.residual = residual
        if residual is not None:
            widths = np.asarray(residual.widths, np.int32)
            idx = np.asarray(residual.inputs, np.int32)
            keep += [widths, idx]
            if self._lib.ocrl_rti_set_residual(self._handle, len(widths) - 1, widths.ctypes.data_as(_I),
                                               _ACTS[residual.activation], float(residual.bound),
                                               int(residual.theta_offset), idx.ctypes.data_as(_I)):
                raise ValueError(f"the kernel could not take the residual {residual} (at most 64 layers)")
        self._keep = keep
        self._x = np.zeros(self.nx)
        self._u = np.zeros(self.nu)
        self._w = np.zeros(self.nw)
        self._p = np.zeros(max(self.np, 1))
        self._info = np.zeros(13)
        self._xp, self._up, self._wp, self._pp, self._ip = (_dptr(a) for a in (self._x, self._u, self._w, self._p,
                                                                               self._info))

    def __del__(self) -> None:
        lib, h = getattr(self, "_lib", None), getattr(self, "_handle", None)
        if lib is not None and h:
            lib.ocrl_rti_free(h)
            self._handle = None

    # ------------------------------------------------------------------ state
    def set_plan(self, w) -> None:
        """The linearisation point (packed ``[x_0, u_0, ..., x_N]``)."""
        self._w[:] = np.asarray(w, float).reshape(self.nw)
        self._lib.ocrl_rti_set_w(self._handle, self._wp)

    def plan(self) -> np.ndarray:
        """The current plan (a copy)."""
        self._lib.ocrl_rti_get_w(self._handle, self._wp)
        return self._w.copy()

    def plan_x0(self) -> np.ndarray:
        """The plan's first state (what the measured state is compared with)."""
        return self.plan()[: self.nx]

    def set_parameters(self, p) -> None:
        """Model parameters of the next preparations."""
        self._p[: self.np] = np.asarray(p, float).reshape(self.np)
        self._lib.ocrl_rti_set_p(self._handle, self._pp)

    def residual_at_plan(self) -> tuple[np.ndarray, np.ndarray]:
        """The learned residual's values ``(N, n_out)`` and Jacobians ``dr/dz`` ``(N, n_out, n_in)``
        at the plan's nodes ``0..N-1``, as the kernel computes them (to check it)."""
        if self.residual is None:
            raise ValueError("this kernel has no residual")
        n_in, n_out = self.residual.widths[0], self.residual.widths[-1]
        R, J = np.zeros(n_out * self.N), np.zeros(n_out * n_in * self.N)
        self._lib.ocrl_rti_residual(self._handle, _dptr(R), _dptr(J))
        return R.reshape(self.N, n_out), J.reshape(self.N, n_in, n_out).transpose(0, 2, 1)

    # ------------------------------------------------------------------ phases
    def prepare(self, shift: bool) -> int:
        """The preparation phase; returns a :data:`KERNEL_STATUS` code (0: the QP is ready)."""
        return int(self._lib.ocrl_rti_prepare(self._handle, int(bool(shift))))

    def calibrate(self, x) -> np.ndarray:
        """Solve each QP (hard, uncondensed, slack: those there are) once at the measured state
        ``x`` without taking its step, and return their times per interior point iteration (ms;
        0 for a QP the kernel does not have). The feedback's time budget uses them."""
        self._x[:] = x
        t = np.zeros(3)
        self._lib.ocrl_rti_calibrate(self._handle, self._xp, _dptr(t))
        return t

    def feedback(self, x, budget_ms: float = 0.0) -> tuple[int, np.ndarray]:
        """The feedback phase for the measured state ``x``. ``budget_ms`` (0: none) is the time its
        QPs may take: each QP it tries (the hard one, then the uncondensed and slack fallbacks) gets
        the interior point iterations that fit in what is left, from its own measured time per
        iteration (see :meth:`calibrate`), at most ``iter_max``. Returns the status code and the first control of the
        plan (the new one on success, the shifted previous one on failure), inside the control
        bounds; the call's info is in :attr:`last_info` (no second call into the library)."""
        self._x[:] = x
        st = int(self._lib.ocrl_rti_feedback(self._handle, self._xp, float(budget_ms), self._up, self._ip))
        return st, self._u.copy()

    @property
    def last_info(self) -> np.ndarray:
        """The raw info of the last :meth:`feedback` (the kernel's buffer, overwritten by the next
        call), as :meth:`info_array` describes it."""
        return self._info

    def last_iterations(self) -> int:
        """Interior point iterations of the last feedback (all QPs it tried)."""
        self._lib.ocrl_rti_info(self._handle, self._ip)
        return int(self._info[1])

    def info_array(self) -> np.ndarray:
        """The raw info of the last feedback (the kernel's own buffer, overwritten by the next call):
        ``[status, iterations, soft, slack_max, res_stat, res_eq, res_ineq, res_comp, uncondensed,
        terminal_slack_max, budget_hit, granted, outside]`` (see :meth:`info`; ``outside``: the
        measured state was outside the state bounds)."""
        self._lib.ocrl_rti_info(self._handle, self._ip)
        return self._info

    def info(self) -> dict:
        """Of the last feedback: ``status``, ``iterations`` (of all QPs tried), ``soft`` (the slack QP
        answered), ``uncondensed`` (the uncondensed fallback answered), ``slack_max`` (the largest
        slack of the answering QP), ``terminal_slack_max`` (the largest slack of its terminal rows),
        ``budget_hit`` (the time budget stopped a QP or left none for a fallback), ``granted`` (the
        iterations the budget gave the QPs tried, summed; 0 without a budget) and HPIPM's residuals
        of the last QP."""
        self._lib.ocrl_rti_info(self._handle, self._ip)
        i = self._info
        return {"status": int(i[0]), "iterations": int(i[1]), "soft": bool(i[2]), "slack_max": float(i[3]),
                "res_stat": float(i[4]), "res_eq": float(i[5]), "res_ineq": float(i[6]), "res_comp": float(i[7]),
                "uncondensed": bool(i[8]), "terminal_slack_max": float(i[9]), "budget_hit": bool(i[10]),
                "granted": int(i[11])}
