"""Moving horizon estimation of states and model parameters (multiple shooting in CasADi).

Over the last ``N`` samples, with the applied controls fixed, the estimator solves the
least-squares problem

``min  ||x_0 - xbar||^2_{Px} + ||p - pbar||^2_{Pp} + sum_i rho(W_i (y_i - h(x_i)))
       + sum_i ||x_{i+1} - F(x_i, u_i, p)||^2_{Q^-1}``

subject to bounds on the estimated parameters (by default the System's declared ones,
``System.p_min`` / ``p_max``: a friction ``mu >= 0``). ``W_i`` holds the measurement weights
``1 / meas_std`` per node and entry (zero for a missing entry) and ``rho`` is the square
(``loss="l2"``) or Huber's loss (``loss="huber"``). The first two terms are the arrival cost,
a Gaussian prior on ``z_0 = [x_0; p]`` with a full covariance. Once the window slides, the prior
is moved forward with an extended-Kalman step (Rao, Rawlings & Lee 2003): mean = this window's
estimate of its second node and of ``p``; covariance = the EKF prediction from node 0 (process
noise plus a parameter random walk ``param_walk_std``) and its correction with the measured
entries of node 1. Without that, information about ``p`` gathered during excitation is
forgotten and the estimate drifts while the system rests. Process noise may be zero for exact
dynamics (then the defects are hard constraints). Measurements are the full state or the
positions only.

Two modes solve that problem:

* ``"ideal"``: IPOPT to convergence every sample;
* ``"rti"``: the real-time iteration of Kuehl, Diehl et al. (2011), *A real-time algorithm for
  moving horizon state and parameter estimation*: per sample **one** Gauss-Newton step on the
  same problem, linearised at the previous window's solution shifted by one sample. The step
  solves the QP ``min 1/2 ||r + J d||^2  s.t.  g + G d = 0,  lb <= w + d <= ub`` (residuals
  ``r``, hard defects ``g``). One CasADi SX function of the full window, compiled to C when
  ``codegen`` is on and evaluated on preallocated buffers, returns that QP *condensed*: the
  hard defects eliminated exactly by forward substitution (as in :mod:`ocrl.ocp.rti`), which
  leaves the first state, the parameters and the soft-defect states. ProxSuite's dense ProxQP
  solves the condensed QP with the parameter bounds, warm-started.

Measurements as data, and robustness to bad ones (see :class:`MovingHorizonEstimator`):

* a NaN or inf entry of ``y``, or a ``False`` entry of ``mask``, is *missing*: its weight is
  zero in that node for as long as the node is in the window. A sample without any valid entry
  is not solved for: the estimate is the model's prediction from the previous one. What happened
  is ``MHEResult.measurement`` (:data:`MEASUREMENT_STATUS`).
* **covariance and NIS**: the estimator keeps the covariance of its current estimate
  ``[x_hat; p_hat]`` (:attr:`MovingHorizonEstimator.covariance`), an EKF covariance carried
  along the MHE's own estimates: predicted through each interval's sensitivities (process
  noise and the parameter random walk added, as in the arrival cost) and corrected with the
  entries the update used. Every update reports the normalised innovation squared
  ``nis = nu' S^-1 nu`` of those entries against the prediction from the previous estimate,
  ``S = H P_pred H' + R``.
* **gating** (``gate=True``): a sample whose ``nis`` exceeds the ``gate_probability`` quantile of
  the chi-square distribution with as many degrees of freedom as valid entries is *rejected*
  (treated as missing), once the gate is armed: the window's recent innovations together
  consistent, so that a model error is not taken for outliers. After ``gate_reopen``
  consecutive rejections the plant is taken to have changed (a push, a parameter jump): the
  window restarts at the first rejected sample, with a fresh state prior there and the
  parameters' covariance inflated, so that a real change is not rejected forever. A rejected
  sample that repeats the previous one exactly (a frozen sensor) does not count towards that.
* **recovery**: an estimate at which the model itself gives non-finite numbers (a damping its
  integrator cannot resolve) fails every later update; after :data:`LOST_AFTER` such failures
  in a row the estimator starts again from the next measurement with its initial parameters
  (``restarts``).
* **Huber's loss** (``loss="huber"``): quadratic within ``huber_threshold`` standard deviations,
  linear outside (``mode="ideal"`` in the NLP; ``mode="rti"`` by reweighting ``W`` from the
  residuals at the linearisation point, one reweighting per sample).
* **bounded change** (``param_rate_max``): ``|p_k - p_{k-1}| <= param_rate_max`` per sample, a
  hard limit on the estimate's step (off by default).
* **the arrival cost's mean** (``arrival_update``): the estimate made when the window's second
  node was the newest (``"filtered"``, default), which keeps the estimate consistent with its
  covariance, or the window's smoothed estimate of that node (``"smoothed"``, the thesis's and
  Kuehl et al.'s), which counts the window's later data twice (see the class Notes).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from ocrl.estimation.defaults import check_estimate, default_substeps, estimate_bounds
from ocrl.models.system import System
from ocrl.ocp.qp import DenseProxQP, QPResult

__all__ = ["MovingHorizonEstimator", "MHEResult", "MHETrajectory", "MEASUREMENT_STATUS"]

_BIG = 1e20  # ProxSuite's infinity
#: Failed updates in a row on non-finite numbers after which the estimator starts again (see
#: :meth:`MovingHorizonEstimator._recover`).
LOST_AFTER = 2
#: Interval maps longer than this (in CasADi instructions) are differentiated one RK4 substep at a
#: time (see :meth:`MovingHorizonEstimator._step_sensitivities`).
CHAIN_INSTRUCTIONS = 10_000
#: The gate is armed once the window holds this many innovations of used samples, together
#: consistent (see :meth:`MovingHorizonEstimator._gate_armed`).
GATE_MIN_SAMPLES = 3

#: The values of ``MHEResult.measurement``: what an update (of the MHE, the EKF or the UKF) did with
#: its measurement. Defined here once.
MEASUREMENT_STATUS: dict[str, str] = {
    "ok": "every entry valid and used",
    "partial": "some entries missing (NaN, inf or mask False): the valid ones used, the others not",
    "missing": "no valid entry: the estimate is the prediction from the previous one, without an update",
    "rejected": "the innovation failed the chi-square gate: the sample is treated as missing",
}


@dataclass
class MHEResult:
    """One estimator update.

    ``iterations`` counts IPOPT iterations (``mode="ideal"``) or the QP iterations of the one
    Gauss-Newton step (``mode="rti"``), 0 for an update without a solve; ``info`` of an RTI
    update holds ``qp_status``, ``qp_iterations`` and the times ``linearise_ms`` and ``qp_ms``.
    ``measurement`` is one of :data:`MEASUREMENT_STATUS`. ``nis`` is the normalised innovation
    squared ``nu' S^-1 nu`` of the entries the update used, against the prediction from the
    previous estimate (``S = H P_pred H' + R``), with ``nis_dof`` (their number) degrees of
    freedom; NaN with 0 when no entry was used or there was no prediction (the first sample,
    whose prior is the measurement itself). ``info`` of a gated update also holds ``gate_nis``
    (the statistic the gate saw, also when it rejected), ``gate_threshold`` and ``gate_reopened``.
    """

    x_hat: np.ndarray
    p_hat: np.ndarray
    success: bool
    status: str
    iterations: int
    time_ms: float
    window: int
    info: dict = field(default_factory=dict)
    measurement: str = "ok"
    nis: float = float("nan")
    nis_dof: int = 0


@dataclass
class MHETrajectory:
    """Estimates over a recorded sequence: row ``k`` is the estimate after measurement ``k``."""

    x_hat: np.ndarray  # (K+1, nx), NaN where no state estimate exists yet
    p_hat: np.ndarray  # (K+1, number of estimated parameters)
    success: np.ndarray  # (K+1,) bool
    time_ms: np.ndarray  # (K+1,)
    window: np.ndarray  # (K+1,) intervals in the window
    failures: int
    results: list[MHEResult]
    measurement: np.ndarray = field(default_factory=lambda: np.array([], dtype=object))  # (K+1,) str
    nis: np.ndarray = field(default_factory=lambda: np.array([]))  # (K+1,)
    nis_dof: np.ndarray = field(default_factory=lambda: np.array([], dtype=int))  # (K+1,)


def _diag(value, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, arr.item())
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be {n} non-negative finite numbers (a diagonal), got {value!r}")
    return arr


def check_measurement(y, mask, ny: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """``(y, valid)``: the measurement with its missing entries set to 0, and which entries are valid.

    An entry is missing when it is NaN or inf or ``mask`` (booleans, True = valid) says so. Wrong
    shapes and types raise at once.

    Raises
    ------
    TypeError
        ``y`` is None or not numbers; ``mask`` is not booleans.
    ValueError
        ``y`` or ``mask`` does not have ``ny`` entries.
    """
    if y is None:
        raise TypeError(f"measurement y must be {ny} numbers ({what}), got None (a missing sample is NaNs)")
    try:
        arr = np.asarray(y, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"measurement y must be {ny} numbers ({what}), got {type(y).__name__} {y!r}") from exc
    arr = arr.reshape(-1)
    if arr.shape != (ny,):
        raise ValueError(f"measurement y must have {ny} entries ({what}), got shape {np.shape(y)}")
    valid = np.isfinite(arr)
    if mask is not None:
        m = np.asarray(mask)
        if m.dtype != bool:
            raise TypeError(f"mask must be {ny} booleans (True = valid), got dtype {m.dtype}: {mask!r}")
        if m.reshape(-1).shape != (ny,):
            raise ValueError(f"mask must have {ny} entries ({what}), got shape {m.shape}")
        valid &= m.reshape(-1)
    return np.where(valid, arr, 0.0), valid


def measurement_status(valid: np.ndarray, accepted: np.ndarray) -> str:
    """The :data:`MEASUREMENT_STATUS` of an update with these valid and accepted entries."""
    if not accepted.any():
        return "rejected" if valid.any() else "missing"
    return "ok" if accepted.all() else "partial"


@lru_cache(maxsize=64)
def chi2_quantile(probability: float, dof: int) -> float:
    """The ``probability`` quantile of the chi-square distribution with ``dof`` degrees of freedom."""
    from scipy.stats import chi2

    return float(chi2.ppf(probability, dof))


def _huber_root_weights(r: np.ndarray, c: float) -> np.ndarray:
    """Residual weights ``w = sqrt(min(1, c / |r|))`` of iteratively reweighted least squares for
    Huber's loss: with ``w`` held, ``(w r)^2`` has the gradient of Huber's ``rho(r)`` at ``r``
    (``2 r`` within ``c``, ``2 c sign(r)`` outside), so the fixed point is the Huber estimate."""
    a = np.abs(r)
    return np.sqrt(np.where(a > c, c / np.maximum(a, c), 1.0))


class _Buffered:
    """A CasADi Function evaluated in place on preallocated NumPy buffers (no conversions).

    CasADi's ordinary call converts every argument and result (measured: 50-90 ns per entry
    each way), which costs more than evaluating the compiled code itself.
    """

    def __init__(self, fn: ca.Function) -> None:
        self._fn = fn
        self._buf, self._eval = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.out = np.zeros(fn.nnz_out(0))
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self.out))

    def __call__(self, *args: np.ndarray) -> np.ndarray:
        """Evaluate on flat (column-major) inputs; returns a copy of the first output's nonzeros."""
        for dst, src in zip(self.args, args, strict=True):
            dst[:] = src
        self._eval()
        if self._buf.ret() != 0:
            raise RuntimeError(f"evaluation of {self._fn.name()} failed (return code {self._buf.ret()})")
        return self.out.copy()


class _DenseQP(DenseProxQP):
    """:class:`ocrl.ocp.qp.DenseProxQP` (PrimalDualLDLT) whose ``solve`` returns a timed ``QPResult``
    (``y``: the multipliers of the ``C`` rows); warm-started when ``x0`` is given."""

    name = "proxsuite-dense"

    def __init__(self, n: int, n_in: int, eps_abs: float = 1e-9, max_iter: int = 200) -> None:
        super().__init__(n, n_in, eps_abs=eps_abs, max_iter=max_iter, backend="primal_dual")

    def solve(self, H, f, C, l, u, x0=None, z0=None) -> QPResult:
        t0 = time.perf_counter()
        x, z, ok, status, it = super().solve(H, f, C, l, u, x0, z0)
        return QPResult(x, z, ok, status, it, time.perf_counter() - t0)


class MovingHorizonEstimator:
    """MHE of the state and chosen parameters of a :class:`ocrl.models.System`.

    Parameters
    ----------
    system : System
        The model (its ``rk4`` interval map is the prediction model).
    dt : float
        Sampling time of the measurements and controls.
    horizon : int
        Window length ``N`` in samples (``N + 1`` measurements).
    estimate : sequence of str
        Names of the parameters to estimate (e.g. ``("mu",)``; required); the others stay at
        ``p_init``.
    measure : {"state", "positions"}
        What ``y`` contains: the full state or ``q`` only.
    meas_std : float or array_like
        Standard deviation of the measurement noise (per measured entry).
    process_std : float or array_like
        Standard deviation of the process noise per state; 0 makes the dynamics exact.
    prior_state_std, prior_param_std : float or array_like
        Standard deviations of the arrival cost on the first state and the parameters (and of
        the initial covariance of the estimate).
    p_bounds : dict name -> (lo, hi), optional
        Bounds of the estimated parameters. Default: the System's declared bounds
        (:meth:`ocrl.models.System.param_bounds`, e.g. the cart-pendulum's ``mu >= 0``); the
        entries given here win.
    p_init : array_like, optional
        Initial parameter guess (default: ``system.p0``), inside the bounds.
    substeps : int, optional
        RK4 substeps per sample of the prediction model (default: the system's resolution,
        ``ceil(dt / system.substep)``). A prediction coarser than the controller's or the
        plant's model biases the parameters it estimates; :class:`AdaptiveController` warns when
        it differs from its controller's.
    mode : {"ideal", "rti"}
        ``"ideal"`` solves every window to convergence with IPOPT. ``"rti"`` takes one
        Gauss-Newton step per sample (see Notes).
    max_iter : int
        IPOPT iteration cap of ``mode="ideal"``.
    param_walk_std : float or array_like
        Random-walk standard deviation of the parameters per sample in the arrival-cost update
        and the covariance of the estimate (how fast old information about ``p`` is forgotten).
    codegen : bool or "auto"
        Compile the full-window NLP (``"ideal"``; the shorter windows of the first samples use
        CasADi's virtual machine) or the Gauss-Newton linearisation (``"rti"``) to C, cached on
        disk (see :mod:`ocrl.models.codegen`).
    qp_max_iter : int
        ProxSuite iteration cap of one RTI step; a QP that needs more is a failure.
    loss : {"l2", "huber"}
        The measurement loss: least squares (default; the estimator of the thesis) or Huber's,
        quadratic within ``huber_threshold`` standard deviations and linear outside, which
        bounds the pull of a single bad entry.
    huber_threshold : float
        Huber's threshold in units of ``meas_std`` (default 3: a Gaussian residual is beyond it
        0.3 % of the time, so clean data are weighted as by least squares).
    gate : bool
        Chi-square gating of each new sample against the prediction from the previous estimate
        (default on; see Notes).
    gate_probability : float
        The gate's quantile (default 0.999: one consistent sample in a thousand is rejected; a
        rejected sample only costs its information).
    gate_reopen : int
        After this many consecutive rejections the gate re-opens: the plant is taken to have
        changed (see Notes). Default 3: the longest sensor fault (a run of repeated or wrong
        samples) the gate rides through; a real change of the plant waits that long.
    param_rate_max : float or array_like, optional
        Largest change of each estimated parameter per sample (a hard bound on the step, the
        random-walk prior taken as a limit); default None: unlimited.
    arrival_update : {"filtered", "smoothed"}
        The mean of the arrival cost once the window slides: the estimate made when the window's
        second node was the newest (``"filtered"``, default: the filtering update of Rao, Rawlings
        & Lee 2003), or this window's estimate of that node (``"smoothed"``: Kuehl et al.'s
        real-time MHE and the thesis's). The covariance is the EKF step either way, a filtering
        covariance; with the smoothed mean it counts the window's later data twice, and the
        estimate is overconfident (its NEES above the chi-square band) while the system rests
        (see Notes).

    Attributes
    ----------
    covariance : numpy.ndarray or None
        Covariance of ``[x_hat; p_hat]`` (see Notes); None before the first estimate.
    failures : int
        Updates whose solve failed (the previous estimate kept).
    rejections, gate_reopenings : int
        Samples the gate rejected, and times it re-opened after ``gate_reopen`` rejections.

    Notes
    -----
    ``mode="rti"`` (Kuehl, Diehl et al. 2011): the decision variables ``w = [x_0..x_N; p]``
    are linearised at the previous sample's solution shifted by one node, whose new last node
    is the model simulated from the previous last estimate with the applied control. The same
    residuals as the ideal mode (measurements weighted by ``W``, the arrival cost
    ``Lz (z_0 - zbar)`` with ``Lz' Lz = P^-1``, the defects weighted by ``1/process_std``
    where it is positive) and the hard defects (where it is zero) define one QP for the full
    step ``d``: ``min 1/2 ||r + J d||^2  s.t.  g + G d = 0,  lb <= w + d <= ub``. It is solved
    condensed (see :meth:`_build_gn`): ``d = t + T v`` satisfies the linearised hard defects
    for every ``v = [dx_0; dp; soft parts of dx_1..N]``, and ProxSuite's dense QP in ``v``
    (5 variables for the cart-pendulum with exact dynamics) has the bounds on ``dp``. It is
    warm-started with a zero step and the previous bound multipliers. The step is taken in
    full, as in the real-time iteration; ``iterations`` reports the QP's iterations.

    While the window grows (fewer than ``N + 1`` measurements) the same full-window function
    is used with the nodes after the last measurement *padded*: their measurement weights are
    zero and they only follow the (linearised) model, so they cost nothing and the step of the
    measured part is exactly the Gauss-Newton step of the shorter window. So every sample,
    from the first on, costs one function evaluation and one QP of fixed size.

    A failed QP (or a non-finite linearisation or step) keeps the previous estimate, counts in
    ``failures`` and returns ``success=False`` with the status; the shifted linearisation
    point is kept as the next guess and, once the window is full, the arrival cost is moved
    forward at it so that the prior stays one sample behind the window (a failed IPOPT solve
    of ``mode="ideal"`` likewise).

    **The covariance of the estimate** is an EKF covariance carried along the MHE's estimates:
    ``P_pred = A P A' + Q`` with ``A`` the interval's sensitivities at the previous estimate
    (``Q``: the arrival cost's process noise, at least ``1e-6``, and parameter random walk),
    then Joseph's correction with the entries the update used (with Huber's loss their variance
    divided by the final weight squared). It is chosen over the Laplace covariance of the
    Gauss-Newton QP because it is the same in both modes (the ideal mode has no Gauss-Newton
    Hessian), is the prediction covariance a gate needs before the solve, and is what the
    arrival cost already assumes one window earlier; for a linear-Gaussian system with
    ``arrival_update="filtered"`` the MHE is the Kalman filter and the two agree. Where the
    MHE's estimate differs from what the recursion assumes (the smoothed arrival cost, an active
    parameter bound, data far from the model) it is optimistic or pessimistic; a caller who knows
    the truth measures that with NEES (``ocrl.benchmarks.perf_mhe_consistency``, below).

    **The gate** tests ``nis`` of the valid entries against ``chi2.ppf(gate_probability,
    dof)``; a rejected sample enters the window with zero weights (status ``"rejected"``)
    and its values kept. A model error (a parameter still far off, a prediction coarser than
    the plant) makes consistent data look like outliers, so the gate is only *armed* while the
    prediction has been right: at least :data:`GATE_MIN_SAMPLES` innovations of used samples in
    the window and their NIS sum within its ``gate_probability`` chi-square quantile
    (``info["gate_armed"]``). Until then, and for good when the model stays inconsistent, the
    estimator is plain least squares; after a start from a wrong parameter the gate arms once
    those first innovations have left the window. After ``gate_reopen`` consecutive
    rejections the estimator assumes the plant, not the sensor, changed (:meth:`_reopen`): the
    window restarts at the first rejected sample (the older data leave it), the arrival cost
    sits there with the initial state prior and the parameters' covariance plus the initial
    prior's, the covariance of the estimate gets the prior covariance added, and samples are
    accepted until one passes the test again. So ``gate_reopen`` is a trade: an outlier of up
    to that many samples is ridden through, a longer one is taken for a change, and a real
    change (a push, a parameter jump) waits that long. A rejected sample equal to the previous
    one in every valid entry (a frozen sensor: a noisy one never repeats exactly) is rejected
    without counting towards re-opening, however long the sensor stays frozen.
    Measured on the swing-up (``ocrl.benchmarks.perf_mhe_consistency``, a friction jump 0 -> 0.2
    and a sensor frozen for 3 or 6 samples, at 0.5 s and 1 s, 4 seeds): median cost 23.3-23.5 for
    the jump with ``gate_reopen`` 1 to 3, 33.1 with 5, 33.4 with 8 (no gate 23.4); the frozen
    sensor costs nothing at any ``gate_reopen`` (20.9, as without a fault).

    **Consistency** (the same benchmark, 50 closed swing-ups, Bar-Shalom's averaged tests). The
    smoothed arrival cost's mean already used the window's later data while its covariance is a
    filtering one: those data count twice, and the estimate is overconfident once the window
    slides and the system rests (run-averaged NEES 9.3 on 5 degrees of freedom while balancing,
    the band 4.2-5.9). With the default filtered update and a constant-parameter model (the
    truth's: ``param_walk_std=1e-6``) the NIS is in its band (3.92 on 4) and the NEES during the
    swing-up too (4.7); while balancing the estimate is conservative (state part 3.1 on 4, as the
    EKF's). The default random walk 1e-3 per sample, which a constant plant lacks, makes it
    conservative throughout (NEES 3.1). The record is in ``benchmarks/records/perf_mhe_consistency``.
    """

    def __init__(
        self,
        system: System,
        dt: float,
        horizon: int = 20,
        estimate=None,
        measure: str = "state",
        meas_std=1e-3,
        process_std=0.0,
        prior_state_std=0.1,
        prior_param_std=0.1,
        p_bounds: dict | None = None,
        p_init=None,
        substeps: int | None = None,
        mode: str = "ideal",
        max_iter: int = 100,
        param_walk_std=1e-3,
        codegen: bool | str = "auto",
        qp_max_iter: int = 200,
        loss: str = "l2",
        huber_threshold: float = 3.0,
        gate: bool = True,
        gate_probability: float = 0.999,
        gate_reopen: int = 3,
        param_rate_max=None,
        arrival_update: str = "filtered",
    ) -> None:
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1 sample, got {horizon!r}")
        if measure not in ("state", "positions"):
            raise ValueError(f"measure must be 'state' or 'positions', got {measure!r}")
        if mode not in ("ideal", "rti"):
            raise ValueError(f"mode must be 'ideal' or 'rti', got {mode!r}")
        if arrival_update not in ("smoothed", "filtered"):
            raise ValueError(f"arrival_update must be 'smoothed' or 'filtered', got {arrival_update!r}")
        self.arrival_update = arrival_update
        if loss not in ("l2", "huber"):
            raise ValueError(f"loss must be 'l2' or 'huber', got {loss!r}")
        if not (np.isfinite(huber_threshold) and huber_threshold > 0):
            raise ValueError(f"huber_threshold must be a positive number (of meas_std), got {huber_threshold!r}")
        if not 0.0 < float(gate_probability) < 1.0:
            raise ValueError(f"gate_probability must be in (0, 1), got {gate_probability!r}")
        if int(gate_reopen) != gate_reopen or int(gate_reopen) < 1:
            raise ValueError(f"gate_reopen must be a whole number of samples >= 1, got {gate_reopen!r}")
        estimate = check_estimate(system, estimate)
        substeps = default_substeps(system, dt, substeps)
        self.substeps = substeps
        self.system = system
        self.dt = float(dt)
        self.N = int(horizon)
        self.estimate = tuple(estimate)
        self.idx = [system.param_names.index(n) for n in estimate]
        self.measure = measure
        nx, nq = system.nx, system.nq
        npe = len(self.idx)
        self.ny = nx if measure == "state" else nq
        self.meas_std = _diag(meas_std, self.ny, "meas_std")
        if np.any(self.meas_std <= 0):
            raise ValueError("meas_std must be positive")
        self.process_std = _diag(process_std, nx, "process_std")
        self.prior_state_std = _diag(prior_state_std, nx, "prior_state_std")
        self.prior_param_std = _diag(prior_param_std, npe, "prior_param_std")
        self.p_full = system.p0.copy() if p_init is None else system.check_params(p_init).copy()
        self.p_lo, self.p_hi = estimate_bounds(system, estimate, p_bounds, self.p_full, self.idx)
        self._p_init = self.p_full.copy()
        self.mode = mode
        self.max_iter = int(max_iter)
        self.qp_max_iter = int(qp_max_iter)
        self.param_walk_std = _diag(param_walk_std, npe, "param_walk_std")
        self.loss, self.huber_threshold = loss, float(huber_threshold)
        self.gate, self.gate_probability, self.gate_reopen = bool(gate), float(gate_probability), int(gate_reopen)
        if param_rate_max is None:
            self.param_rate_max = np.full(npe, np.inf)
        else:
            rate = np.asarray(param_rate_max, float).reshape(-1)
            rate = np.full(npe, rate.item()) if rate.size == 1 else rate
            if rate.shape != (npe,) or np.any(np.isnan(rate)) or np.any(rate <= 0):
                raise ValueError(f"param_rate_max must be {npe} positive numbers (inf: no limit), got "
                                 f"{param_rate_max!r}")
            self.param_rate_max = rate
        from ocrl.models.codegen import codegen_enabled

        self.codegen = codegen_enabled(codegen)
        self._F = system.rk4(self.dt, substeps)
        self._step = self._step_sensitivities()
        self._H = np.eye(nx + npe)[: self.ny]
        self._Qz = np.diag(np.concatenate([np.maximum(self.process_std, 1e-6), self.param_walk_std]) ** 2)
        self._P0 = np.diag(np.concatenate([self.prior_state_std, np.maximum(self.prior_param_std, 1e-12)]) ** 2)
        # the arrival cost's EKF update and its weight Lz (Lz' Lz = P^-1) as one function: the
        # update in SX on the augmented map's Jacobian dz+/dz (z = [x; p_est]), which the
        # interval's sensitivities give. The measurement of node 1 enters with its valid entries
        # m (0 or 1) and their variances r: S = M (H Pm H' + R) M + (I - M) keeps the missing
        # entries out of the gain exactly (for m = 1 it is the plain update, bit for bit).
        nz = nx + npe
        Ps, A = ca.SX.sym("P", nz, nz), ca.SX.sym("A", nz, nz)
        ms, rs = ca.SX.sym("m", self.ny), ca.SX.sym("r", self.ny)
        M = ca.diag(ms)
        Pm = A @ Ps @ A.T + self._Qz
        S = M @ (self._H @ Pm @ self._H.T + ca.diag(rs)) @ M + ca.diag(1 - ms)
        K = ca.solve(S, M @ self._H @ Pm).T
        # Joseph's form: symmetric and positive by construction, and it does not lose the small
        # updated covariance to the cancellation of (I - K H) Pm (measured: 5 % on the acrobot)
        IKH = ca.DM.eye(nz) - K @ self._H
        Pn = IKH @ Pm @ IKH.T + K @ ca.diag(rs) @ K.T
        Pn = 0.5 * (Pn + Pn.T) + 1e-15 * ca.DM.eye(nz)
        Pinv = ca.inv(Pn)
        Lz = ca.chol(0.5 * (Pinv + Pinv.T))  # upper triangular
        out = ca.vertcat(ca.vec(ca.densify(Pn)), ca.vec(ca.densify(Lz)))
        update = ca.Function("mhe_ekf_update", [A, Ps, ms, rs], [out])
        z, u = ca.MX.sym("z", nz), ca.MX.sym("u", system.nu)
        pf, Pm_ = ca.MX.sym("pf", system.np), ca.MX.sym("P", nz, nz)
        mm, rm = ca.MX.sym("m", self.ny), ca.MX.sym("r", self.ny)
        _, Ax, Ap = self._step(z[:nx], u, z[nx:], pf)
        Az = ca.vertcat(ca.horzcat(Ax, Ap), ca.horzcat(ca.DM.zeros(npe, nx), ca.DM.eye(npe)))
        self._arrival_fn = ca.Function("mhe_arrival", [z, u, pf, Pm_, mm, rm], [update(Az, Pm_, mm, rm)])
        self._arrival = _Buffered(self._arrival_fn)
        # the covariance of the estimate, every sample, compiled (three NumPy linear-algebra calls on
        # 5x5 matrices cost about as much as the window's whole Gauss-Newton step):
        # the prediction (x+, vec(A P A' + Q)), flat
        xm, pem = ca.MX.sym("x", nx), ca.MX.sym("pe", npe)
        xn, Axm, Bpm = self._step(xm, u, pem, pf)
        Azm = ca.vertcat(ca.horzcat(Axm, Bpm), ca.horzcat(ca.DM.zeros(npe, nx), ca.DM.eye(npe)))
        self._predict_fn = ca.Function("mhe_predict", [xm, u, pem, pf, Pm_],
                                       [ca.vertcat(xn, ca.vec(Azm @ Pm_ @ Azm.T + self._Qz))])
        # the NIS of the valid entries m (the others zeroed in y0) and Joseph's correction with the
        # used entries m of variances r (the masked S of the arrival update above)
        y0s, xps = ca.SX.sym("y0", self.ny), ca.SX.sym("xp", nx)
        Sn = M @ (self._H @ Ps @ self._H.T + ca.diag(self.meas_std**2)) @ M + ca.diag(1 - ms)
        nu = M @ (y0s - xps[: self.ny])
        nis = ca.Function("mhe_nis", [Ps, y0s, xps, ms], [ca.dot(nu, ca.solve(Sn, nu))])
        Sc = M @ (self._H @ Ps @ self._H.T + ca.diag(rs)) @ M + ca.diag(1 - ms)
        Kc = ca.solve(Sc, M @ self._H @ Ps).T
        IKc = ca.DM.eye(nz) - Kc @ self._H
        Pc = IKc @ Ps @ IKc.T + Kc @ ca.diag(rs) @ Kc.T
        correct = ca.Function("mhe_correct", [Ps, ms, rs], [ca.vec(ca.densify(0.5 * (Pc + Pc.T)))])
        self._Lz_of: np.ndarray | None = None  # the P_arrival whose weight _Lz is
        self._solvers: dict[int, ca.Function] = {}
        if mode == "rti":
            self._build_gn()  # compiles the arrival update and the prediction with the window
            if self.codegen:
                from ocrl.models.codegen import compile_functions

                nis, correct = compile_functions([nis, correct], tag="mhe_cov")
        else:
            if self.codegen:
                from ocrl.models.codegen import compile_functions

                self._predict_fn, nis, correct = compile_functions([self._predict_fn, nis, correct],
                                                                   tag="mhe_predict")
            self._pred = _Buffered(self._predict_fn)
        self._nis_eval, self._correct_eval = _Buffered(nis), _Buffered(correct)
        self.reset()

    def _step_sensitivities(self) -> ca.Function:
        """``(x, u, p_est, p_fixed) -> (x+, dx+/dx, dx+/dp_est)`` of one sample.

        A small interval map is one SX function with its Jacobians. A large one (more than
        :data:`CHAIN_INSTRUCTIONS` instructions, a 6-DoF arm's RK4 with several substeps) is one
        RK4 substep and its Jacobians in SX, chained in MX (``A = A_s ... A_1``, ``B = A_s (...
        B_1) + B_s``): the generated code holds the substep once (a UR5's arrival-cost update was
        94 MB of C with the whole RK4 step in SX).
        """
        sys_, nx, npe = self.system, self.system.nx, len(self.idx)
        xs, us, pes, pfs = (ca.SX.sym("x", nx), ca.SX.sym("u", sys_.nu), ca.SX.sym("pe", npe),
                            ca.SX.sym("pfix", sys_.np))
        p = self._with_estimates(pfs, pes)
        if self.substeps == 1 or self._F.n_instructions() <= CHAIN_INSTRUCTIONS:
            fs = self._F(xs, us, p)
            return ca.Function("mhe_step", [xs, us, pes, pfs],
                               [fs, ca.densify(ca.jacobian(fs, xs)), ca.densify(ca.jacobian(fs, pes))])
        from ocrl.models.system import chain_substeps, rk4_steps

        x1 = rk4_steps(sys_.ode, xs, us, p, self.dt / self.substeps, 1)
        sub = ca.Function("mhe_substep", [xs, us, pes, pfs],
                          [x1, ca.densify(ca.jacobian(x1, xs)), ca.densify(ca.jacobian(x1, pes))],
                          ["x", "u", "pe", "pfix"], ["x1", "A", "B"])
        step = chain_substeps(sub, self.substeps, "mhe_step")
        residual = sys_.discrete_residual(self.dt)
        if residual is None:
            return step
        # a learned residual acts once per interval (System.with_residual): added after the chain
        d = residual(xs, us, p)
        res = ca.Function("mhe_residual", [xs, us, pes, pfs],
                          [d, ca.densify(ca.jacobian(d, xs)), ca.densify(ca.jacobian(d, pes))])
        ins = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for f in (sub,) for i in range(f.n_in())]
        (xn, A, B), (dn, dA, dB) = step(*ins), res(*ins)
        return ca.Function("mhe_step", ins, [xn + dn, A + dA, B + dB])

    def _with_estimates(self, pfix, pe):
        """The full parameter vector (symbolic): ``pfix`` with the estimated entries ``pe`` in place."""
        entries = [pfix[i] for i in range(self.system.np)]
        for j, i in enumerate(self.idx):
            entries[i] = pe[j]
        return ca.vertcat(*entries)

    def set_fixed_parameters(self, p) -> None:
        """New values of the parameters it does not estimate (e.g. a retrained residual's weights,
        :meth:`ocrl.models.System.with_residual`), for this run and the next ones (``p_init``);
        the estimated entries of ``p`` are ignored. No rebuild: they are data of the window."""
        p = self.system.check_params(p)
        fixed = np.ones(self.system.np, bool)
        fixed[self.idx] = False
        self.p_full[fixed] = p[fixed]
        self._p_init[fixed] = p[fixed]

    # ------------------------------------------------------------------ data
    def reset(self, x0=None, p0=None) -> None:
        """Forget the data; set the arrival-cost prior (``x0``: first measured state by default) and
        the parameters to start from (``p0``: by default the constructor's ``p_init``, so that a new
        run does not start from the last run's estimate)."""
        self.ys: deque = deque(maxlen=self.N + 1)
        self.us: deque = deque(maxlen=self.N)
        self.ms: deque = deque(maxlen=self.N + 1)  # per node: the entries used (valid and accepted)
        self.vs: deque = deque(maxlen=self.N + 1)  # per node: the valid entries
        self.ns: deque = deque(maxlen=self.N + 1)  # per node: (nis, dof, used) of its innovation, dof 0 if none
        self.p_full = (self._p_init if p0 is None else self.system.check_params(p0)).copy()
        self.p_hat = self.p_full[self.idx].copy()
        self.p_prior = self.p_hat.copy()
        self.x_prior = None if x0 is None else self.system.check_state(x0).copy()
        self.x_hat = self.x_prior
        self.P_arrival = self._P0.copy()
        self._cov: np.ndarray | None = None
        self._x_now: np.ndarray | None = None  # the state at the last sample the next is predicted from
        self._filtered: deque = deque(maxlen=self.N + 1)  # per sample: (x, p) as estimated then
        self._w = None
        self._w_n = -1
        self.failures = 0
        self.rejections = 0
        self.gate_reopenings = 0
        self.restarts = 0
        self._lost_run = 0  # consecutive failed updates on non-finite numbers
        self._rejected_run = 0  # consecutive rejections (gate_reopen + 1: re-opened, until a sample passes)
        # RTI: linearisation point (nodes, parameters), its window and the QP multipliers
        self._X: np.ndarray | None = None
        self._pe = self.p_hat.copy()
        self._X_n = -1
        self._z_qp: np.ndarray | None = None
        if self.mode == "rti":
            self._qp.reset()

    @property
    def covariance(self) -> np.ndarray | None:
        """Covariance of the current estimate ``[x_hat; p_hat]`` (a copy; None before the first).

        An EKF covariance along the MHE's estimates (see the class Notes). With the truth
        ``[x; p]`` a caller gets the normalised estimation error squared
        ``e' covariance^-1 e`` (NEES), ``e = [x_hat - x; p_hat - p]``.
        """
        return None if self._cov is None else self._cov.copy()

    def _check_y(self, y, mask=None) -> tuple[np.ndarray, np.ndarray]:
        return check_measurement(y, mask, self.ny, self.measure)

    def _arrival_weight(self) -> np.ndarray:
        """Upper-triangular ``Lz`` with ``Lz' Lz = P_arrival^-1`` (kept with the update that made it)."""
        if self._Lz_of is not self.P_arrival:
            Pinv = np.linalg.inv(self.P_arrival)
            self._Lz = np.linalg.cholesky(0.5 * (Pinv + Pinv.T)).T
            self._Lz_of = self.P_arrival
        return self._Lz

    def _node_weights(self, j: int, x: np.ndarray) -> np.ndarray:
        """Residual weights of node ``j`` (deque index) at the state ``x``: 0 for an entry not
        used, else 1, or Huber's ``sqrt(min(1, c / |r|))`` of its normalised residual ``r``."""
        m = self.ms[j].astype(float)
        if self.loss == "huber":
            m = m * _huber_root_weights((self.ys[j] - x[: self.ny]) / self.meas_std, self.huber_threshold)
        return m

    def _move_arrival_cost(self, x0: np.ndarray, x1: np.ndarray) -> None:
        """Slide the prior to node 1: EKF prediction from node 0 and correction with the used
        entries of ``y_1`` (one compiled call: the covariance and the new weight ``Lz``)."""
        pf = self.p_full.copy()
        pf[self.idx] = self.p_hat
        nz = len(self.P_arrival)
        w1 = self._node_weights(1, x1)
        used = w1 > 0
        r1 = np.where(used, self.meas_std**2 / np.where(used, w1, 1.0) ** 2, 1.0)
        out = self._arrival(np.concatenate([x0, self.p_hat]), self.us[0], pf, self.P_arrival.ravel(),
                            used.astype(float), r1)
        self.P_arrival = out[: nz * nz].reshape(nz, nz)  # symmetric: column-major is row-major
        self._Lz = out[nz * nz :].reshape(nz, nz).T  # column-major
        self._Lz_of = self.P_arrival
        self.x_prior, self.p_prior = x1.copy(), self.p_hat.copy()
        # node 1 is N - 1 samples before the newest; its estimate from when it was the newest
        back = self.N - 1
        if self.arrival_update == "filtered" and 1 <= back <= len(self._filtered):
            x_f, p_f = self._filtered[-back]
            if x_f is not None:
                self.x_prior, self.p_prior = x_f.copy(), p_f.copy()

    # ------------------------------------------------------------------ covariance of the estimate
    def _predict_covariance(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model's prediction from ``(x, p_hat)`` over one interval and the covariance of
        ``[x+; p]``: ``A P A' + Q`` with the interval's sensitivities."""
        nx = self.system.nx
        P = self._P0 if self._cov is None else self._cov
        out = self._pred(x, u, self.p_hat, self.p_full, P.ravel())
        nz = len(P)
        return out[:nx], out[nx:].reshape(nz, nz)  # symmetric: column-major is row-major

    def _correct_covariance(self, P_pred: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Joseph's correction of ``P_pred`` with the entries of weight ``w > 0`` (variance
        ``meas_std^2 / w^2``); ``P_pred`` itself when none."""
        used = w > 0
        if not used.any():
            return P_pred
        r = np.where(used, self.meas_std**2 / np.where(used, w, 1.0) ** 2, 1.0)
        P = self._correct_eval(P_pred.ravel(), used.astype(float), r).reshape(P_pred.shape)
        return P if np.all(np.isfinite(P)) else P_pred  # a covariance that lost its meaning: no update

    def _innovation(self, y: np.ndarray, valid: np.ndarray, x_pred: np.ndarray,
                    P_pred: np.ndarray) -> tuple[float, int]:
        """NIS ``nu' S^-1 nu`` of the valid entries of ``y`` against ``x_pred`` and their number."""
        dof = int(valid.sum())
        if dof == 0:
            return float("nan"), 0
        nis = float(self._nis_eval(P_pred.ravel(), np.where(valid, y, 0.0), x_pred, valid.astype(float))[0])
        return (nis, dof) if np.isfinite(nis) else (float("nan"), 0)  # a lost covariance: no test

    # ------------------------------------------------------------------ ideal: IPOPT per window length
    def _measurement_loss(self, r):
        """The loss of the weighted residuals ``r`` (CasADi): least squares or Huber's."""
        if self.loss == "l2":
            return ca.sumsqr(r)
        c = self.huber_threshold
        a = ca.fabs(r)
        return ca.sum1(ca.vec(ca.if_else(a <= c, r * r, 2 * c * a - c * c)))

    def _solver(self, n: int) -> ca.Function:
        if n in self._solvers:
            return self._solvers[n]
        sys_, nx = self.system, self.system.nx
        npe, npf = len(self.idx), self.system.np
        X = ca.MX.sym("X", nx, n + 1)
        pe = ca.MX.sym("pe", npe)
        Y = ca.MX.sym("Y", self.ny, n + 1)
        Wy = ca.MX.sym("Wy", self.ny, n + 1)  # 1 / meas_std, 0 for an entry not used
        U = ca.MX.sym("U", sys_.nu, max(n, 1))
        xbar, pbar = ca.MX.sym("xbar", nx), ca.MX.sym("pbar", npe)
        Lz = ca.MX.sym("Lz", nx + npe, nx + npe)  # arrival cost ||Lz (z0 - zbar)||^2, Lz'Lz = P^-1
        pfix = ca.MX.sym("pfix", npf)
        p = self._with_estimates(pfix, pe)
        h = X if self.measure == "state" else X[: sys_.nq, :]
        J = self._measurement_loss(Wy * (Y - h))
        J += ca.sumsqr(ca.mtimes(Lz, ca.vertcat(X[:, 0], pe) - ca.vertcat(xbar, pbar)))
        g = []
        if n > 0:
            Xn = self._F.map(n)(X[:, :-1], U[:, :n], ca.repmat(p, 1, n))
            defect = Xn - X[:, 1:]
            soft = self.process_std > 0
            if np.any(soft):
                J += ca.sumsqr(defect[np.nonzero(soft)[0].tolist(), :] / ca.DM(self.process_std[soft]))
            hard = np.nonzero(~soft)[0].tolist()
            if hard:
                g.append(ca.vec(defect[hard, :]))
        w = ca.vertcat(ca.vec(X), pe)
        prm = ca.vertcat(ca.vec(Y), ca.vec(U), ca.vec(Wy), xbar, pbar, ca.vec(Lz), pfix)
        nlp = {"x": w, "f": J, "g": ca.vertcat(*g) if g else ca.MX(0, 1), "p": prm}
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.tol": 1e-8,
            "ipopt.max_iter": self.max_iter,
            "error_on_fail": False,
        }
        if n == self.N and self.codegen:
            from ocrl.models.codegen import compile_nlpsol

            self._solvers[n] = compile_nlpsol(f"mhe_{n}", "ipopt", nlp, opts, tag="mhe")
        else:
            self._solvers[n] = ca.nlpsol(f"mhe_{n}", "ipopt", nlp, opts)
        return self._solvers[n]

    def _param_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of this sample's parameter estimate: the bounds, and ``param_rate_max`` about the
        previous estimate."""
        lo = np.maximum(self.p_lo, self.p_hat - self.param_rate_max)
        hi = np.minimum(self.p_hi, self.p_hat + self.param_rate_max)
        return lo, hi

    def _filled_measurements(self) -> np.ndarray:
        """The window's measurements ``(n+1, ny)`` with the unused entries taken from the prior."""
        Y, M = np.array(self.ys), np.array(self.ms)
        return np.where(M, Y, self.x_prior[: self.ny])

    def _shift_ideal(self, n: int, x_pred: np.ndarray) -> np.ndarray | None:
        """The previous window's solution moved to window ``n`` with ``x_pred`` as its new last
        node (the guess of an update without a solve, or after a failed one); None without one."""
        nx = self.system.nx
        if self._w is None:
            return None
        X = self._w[: nx * (self._w_n + 1)].reshape(self._w_n + 1, nx)
        if n == self._w_n == self.N:  # sliding
            X = np.vstack([X[1:], x_pred])
        elif n == self._w_n + 1:  # growing
            X = np.vstack([X, x_pred])
        else:
            return None
        self._w, self._w_n = np.concatenate([X.ravel(), self.p_hat]), n
        return X

    def _update_ideal(self, n: int, x_pred: np.ndarray | None) -> MHEResult:
        solver = self._solver(n)
        nx = self.system.nx
        Y = np.array(self.ys).T
        U = np.array(self.us).T if n > 0 else np.zeros((self.system.nu, 1))
        W = np.array(self.ms) / self.meas_std
        Lz = self._arrival_weight()
        prm = np.concatenate([Y.T.ravel(), U.T.ravel(), W.ravel(), self.x_prior, self.p_prior, Lz.ravel(order="F"),
                              self.p_full])
        # initial guess: the previous window's estimate shifted, else the prior propagated
        if self._w is not None and self._w_n == n:
            Xg = self._w[: nx * (n + 1)].reshape(n + 1, nx)
            Xg = np.vstack([Xg[1:], Xg[-1:]]) if len(self.ys) == self.N + 1 else Xg
        else:
            Xg = np.tile(self.x_prior, (n + 1, 1))
            Xg[:, : self.ny] = self._filled_measurements()
        w0 = np.concatenate([Xg.ravel(), self.p_hat])
        p_lo, p_hi = self._param_box()
        lbw = np.concatenate([np.full(nx * (n + 1), -np.inf), p_lo])
        ubw = np.concatenate([np.full(nx * (n + 1), np.inf), p_hi])
        ng = solver.size_in("lbg")[0]
        t0 = time.perf_counter()
        r = solver(x0=w0, p=prm, lbx=lbw, ubx=ubw, lbg=np.zeros(ng), ubg=np.zeros(ng))
        dt_ms = 1e3 * (time.perf_counter() - t0)
        st = solver.stats()
        w = np.array(r["x"]).ravel()
        ok = bool(st.get("success", False)) and bool(np.all(np.isfinite(w)))
        if ok:
            w[nx * (n + 1) :] = np.clip(w[nx * (n + 1) :], p_lo, p_hi)  # IPOPT may leave a bound by its tolerance
            X = w[: nx * (n + 1)].reshape(n + 1, nx)
            self.x_hat, self.p_hat = X[-1].copy(), w[nx * (n + 1) :].copy()
            self._w, self._w_n = w, n
        else:
            self.failures += 1  # keep the previous estimate, counted; its prediction is the next guess
            X = None if x_pred is None else self._shift_ideal(n, x_pred)
        if len(self.ys) == self.N + 1 and X is not None:
            self._move_arrival_cost(X[0], X[1])
        return MHEResult(
            x_hat=None if self.x_hat is None else self.x_hat.copy(),
            p_hat=self.p_hat.copy(),
            success=ok,
            status=str(st.get("return_status", "unknown")),
            iterations=int(st.get("iter_count", -1)),
            time_ms=dt_ms,
            window=n,
            info={"solve_ms": dt_ms},
        )

    # ------------------------------------------------------------------ rti: one Gauss-Newton step
    def _build_gn(self) -> None:
        """The Gauss-Newton QP of the full window, condensed, as one SX function.

        Residuals ``r(w)`` (measurements, arrival cost, soft defects) and hard defects ``g(w)``
        of ``w = [vec(X); p_est]``, with their Jacobians ``J`` and ``G``, define the QP
        ``min 1/2 ||r + J d||^2  s.t.  g + G d = 0``. Forward substitution of the linearised
        hard defects, ``dx_{k+1}[hard] = g_k + dg_k/dx_k dx_k + dg_k/dp dp``, gives every ``d``
        that satisfies them as ``d = t + T v`` with ``v = [dx_0; dp; dx_1..N[soft]]``; the
        function returns the condensed ``Hc = (JT)'(JT)``, ``fc = (JT)'(r + Jt)`` and ``T``,
        ``t``. The inputs ``prm = [vec(Y); vec(U); vec(Wy); ws; zbar; vec(Lz); p_full]`` hold
        the measurement weights ``Wy`` (``1/meas_std``, zero on padded nodes and for entries not
        used, Huber's reweighting applied) and soft-defect
        weights ``ws`` (``1/process_std``), so one compiled library serves all noise levels.
        """
        sys_, N, ny = self.system, self.N, self.ny
        nx, nu, npe = sys_.nx, sys_.nu, len(self.idx)
        nz = nx + npe
        soft = np.nonzero(self.process_std > 0)[0].tolist()
        # one interval, its map and its sensitivities as a small SX function; the window in MX
        # calls it (a whole-window SX graph inlines the model N times: for a double pendulum
        # 9 MB of C and minutes of compilation)
        step = self._step
        X, pe = ca.MX.sym("X", nx, N + 1), ca.MX.sym("pe", npe)
        Y, U, Wy = ca.MX.sym("Y", ny, N + 1), ca.MX.sym("U", nu, N), ca.MX.sym("Wy", ny, N + 1)
        ws = ca.MX.sym("ws", len(soft))
        zbar, Lz, pfix = ca.MX.sym("zbar", nz), ca.MX.sym("Lz", nz, nz), ca.MX.sym("pfix", sys_.np)
        Fk, Ak, Bk = step.map(N)(X[:, :N], U, ca.repmat(pe, 1, N), ca.repmat(pfix, 1, N))
        defect = Fk - X[:, 1:]
        h = X if self.measure == "state" else X[: sys_.nq, :]
        r = [ca.vec(Wy * (Y - h)), ca.mtimes(Lz, ca.vertcat(X[:, 0], pe) - zbar)]
        if soft:
            r.append(ca.vec(ca.mtimes(ca.diag(ws), defect[soft, :])))
        r = ca.vertcat(*r)
        w = ca.vertcat(ca.vec(X), pe)
        J = ca.jacobian(r, w)
        # condensing: the step of every node from v by the linearised hard defects
        nv = nz + N * len(soft)
        v = ca.MX.sym("v", nv)
        dp, dX = v[nx:nz], [v[:nx]]
        for k in range(N):
            A_k, B_k = Ak[:, k * nx : (k + 1) * nx], Bk[:, k * npe : (k + 1) * npe]
            pred = defect[:, k] + ca.mtimes(A_k, dX[-1]) + ca.mtimes(B_k, dp)
            comps = ca.vertsplit(pred)
            for j, i in enumerate(soft):
                comps[i] = v[nz + k * len(soft) + j]
            dX.append(ca.vertcat(*comps))
        d = ca.vertcat(*dX, dp)
        T = ca.densify(ca.jacobian(d, v))
        t = ca.densify(ca.substitute(d, v, ca.DM.zeros(nv)))
        JT = ca.mtimes(J, T)
        Hc, fc = ca.densify(ca.mtimes(JT.T, JT)), ca.densify(ca.mtimes(JT.T, r + ca.mtimes(J, t)))
        parts = [ca.vec(Y), ca.vec(U), ca.vec(Wy), ws, zbar, ca.vec(Lz), pfix]
        fn = ca.Function("mhe_gn", [w, ca.vertcat(*parts)], [ca.vertcat(ca.vec(Hc), fc, ca.vec(T), t)])
        if self.substeps > 1 and self._F.n_instructions() > CHAIN_INSTRUCTIONS:
            x, u, pf = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("pf", sys_.np)
            one = System.rk4(sys_, self.dt / self.substeps, 1)  # one nominal substep, called substeps times
            xk = x
            for _ in range(self.substeps):
                xk = one(xk, u, pf)
            residual = sys_.discrete_residual(self.dt)  # a learned residual, once per interval
            sim = ca.Function("mhe_sim", [x, u, pf], [xk if residual is None else xk + residual(x, u, pf)])
        else:
            x, u, pf = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("pf", sys_.np)
            sim = ca.Function("mhe_sim", [x, u, pf], [self._F(x, u, pf)])
        if self.codegen:
            from ocrl.models.codegen import compile_functions

            fn, sim, arrival, self._predict_fn = compile_functions(
                [fn, sim, self._arrival_fn, self._predict_fn], tag="mhe_gn"
            )
            self._arrival = _Buffered(arrival)
        self._gn, self._sim = _Buffered(fn), _Buffered(sim)
        self._pred = _Buffered(self._predict_fn)
        # the parameter vector, filled in place through views of its parts
        self._prm = np.zeros(sum(a.numel() for a in parts))
        cuts = np.cumsum([a.numel() for a in parts])[:-1]
        pY, pU, pW, pws, self._prm_zbar, pL, self._prm_pfix = np.split(self._prm, cuts)
        self._prm_Y, self._prm_U, self._prm_W = pY.reshape(N + 1, ny), pU.reshape(N, nu), pW.reshape(N + 1, ny)
        self._prm_LzT = pL.reshape(nz, nz)  # vec(Lz) is column-major: the rows of this view are Lz's columns
        pws[:] = 1.0 / self.process_std[soft]
        nw = nx * (N + 1) + npe
        self._gn_sizes = np.cumsum([nv * nv, nv, nw * nv])
        self._nv, self._nw = nv, nw
        self._C = np.zeros((npe, nv))
        self._C[:, nx:nz] = np.eye(npe)
        self._qp_scale = float(np.min(self.meas_std)) ** 2  # measurement residuals of order 1
        self._qp = _DenseQP(nv, npe, max_iter=self.qp_max_iter)

    def _predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        pf = self.p_full.copy()
        pf[self.idx] = self._pe
        return self._sim(x, u, pf)

    def _shift(self, n: int, u_prev: np.ndarray | None) -> None:
        """Linearisation point of window ``n``: the previous solution shifted (or grown) by one node.

        The new last node is the model simulated from the previous last node with the applied
        control; the padded nodes after it (growing window) are copies of it.
        """
        if self._X is None:  # first sample (or lost): the measurements, the prior elsewhere
            X = np.tile(self.x_prior, (self.N + 1, 1))
            X[: n + 1, : self.ny] = self._filled_measurements()
            X[n + 1 :] = X[n]
        elif self._X_n == self.N:  # sliding window
            X = np.vstack([self._X[1:], self._predict(self._X[-1], u_prev)])
        else:  # growing window
            X = self._X.copy()
            X[n] = self._predict(X[n - 1], u_prev)
            X[n + 1 :] = X[n]
        self._X, self._X_n = X, n

    def _gn_parameters(self, n: int) -> np.ndarray:
        """The function's parameters for window ``n`` (zero data and weights on padded nodes and
        unused entries; with Huber's loss the weights reweighted at the linearisation point)."""
        self._prm_Y[: n + 1] = self.ys
        self._prm_Y[n + 1 :] = 0.0
        if n > 0:
            self._prm_U[:n] = self.us
        self._prm_U[n:] = 0.0
        W = np.array(self.ms) / self.meas_std
        if self.loss == "huber":
            W *= _huber_root_weights((np.array(self.ys) - self._X[: n + 1, : self.ny]) / self.meas_std,
                                     self.huber_threshold)
        self._prm_W[: n + 1] = W
        self._prm_W[n + 1 :] = 0.0
        self._prm_LzT[:] = self._arrival_weight().T
        self._prm_zbar[: self.system.nx] = self.x_prior
        self._prm_zbar[self.system.nx :] = self.p_prior
        self._prm_pfix[:] = self.p_full
        return self._prm

    def _gn_step(self, w: np.ndarray, prm: np.ndarray) -> tuple[np.ndarray | None, QPResult | None, str, float]:
        """One Gauss-Newton step ``d`` (None when it failed), the QP result, status, linearisation ms."""
        t0 = time.perf_counter()
        flat = self._gn(w, prm)
        lin_ms = 1e3 * (time.perf_counter() - t0)
        if not np.all(np.isfinite(flat)):
            return None, None, "nonfinite_linearisation", lin_ms
        Hc, fc, T, t = np.split(flat, self._gn_sizes)
        nv, s = self._nv, self._qp_scale
        pe = w[-len(self.idx) :]
        p_lo, p_hi = self._param_box()
        lo = np.clip(p_lo - pe, -_BIG, _BIG)
        hi = np.clip(p_hi - pe, -_BIG, _BIG)
        x0 = None if self._z_qp is None else np.zeros(nv)
        res = self._qp.solve(s * Hc.reshape(nv, nv), s * fc, self._C, lo, hi, x0, self._z_qp)
        if not res.success:
            return None, res, f"qp_failed:{res.status}", lin_ms
        d = t + T.reshape(nv, self._nw).T @ res.x
        if not np.all(np.isfinite(d)):
            return None, res, "nonfinite_step", lin_ms
        return d, res, "solved", lin_ms

    def _update_rti(self, n: int, u_prev: np.ndarray | None) -> MHEResult:
        t0 = time.perf_counter()
        nx = self.system.nx
        self._shift(n, u_prev)
        w = np.concatenate([self._X.ravel(), self._pe])
        d, res, status, lin_ms = self._gn_step(w, self._gn_parameters(n))
        ok = d is not None
        if ok:
            w = w + d
            self._X = w[: -len(self.idx)].reshape(self.N + 1, nx)
            # the QP keeps the bounds to its tolerance; the estimate keeps them exactly
            self._pe = np.clip(w[-len(self.idx) :], *self._param_box())
            self._z_qp = res.y
            self.x_hat, self.p_hat = self._X[n].copy(), self._pe.copy()
        else:
            self.failures += 1  # keep the previous estimate, counted; the shifted point stays the guess
            self._qp.reset()
            self._z_qp = None
            if not np.all(np.isfinite(self._X)):
                self._X = None  # lost: start again from the measurements at the next sample
        if n == self.N and self._X is not None:
            self._move_arrival_cost(self._X[0], self._X[1])
        return MHEResult(
            x_hat=None if self.x_hat is None else self.x_hat.copy(),
            p_hat=self.p_hat.copy(),
            success=ok,
            status=status,
            iterations=-1 if res is None else res.iterations,
            time_ms=1e3 * (time.perf_counter() - t0),
            window=n,
            info={
                "qp_status": None if res is None else res.status,
                "qp_iterations": -1 if res is None else res.iterations,
                "linearise_ms": lin_ms,
                "qp_ms": 0.0 if res is None else 1e3 * res.time_s,
            },
        )

    def _update_without_data(self, n: int, u_prev: np.ndarray | None, x_pred: np.ndarray | None) -> MHEResult:
        """A sample without a used entry: the estimate is the prediction, the window's guess moves."""
        if self.mode == "rti":
            self._shift(n, u_prev)
            self.x_hat = self._X[n].copy()
            X = self._X
        else:
            X = None if x_pred is None else self._shift_ideal(n, x_pred)
            self.x_hat = self.x_prior.copy() if x_pred is None else x_pred.copy()
        if len(self.ys) == self.N + 1 and X is not None:
            self._move_arrival_cost(X[0], X[1])
        return MHEResult(x_hat=None if self.x_hat is None else self.x_hat.copy(), p_hat=self.p_hat.copy(),
                         success=True, status="predicted", iterations=0, time_ms=0.0, window=n)

    # ------------------------------------------------------------------ update
    def update(self, y, u_prev=None, mask=None) -> MHEResult:
        """Add the measurement ``y`` (taken after ``u_prev`` was applied) and re-estimate.

        Parameters
        ----------
        y : array_like, shape (ny,)
            The measurement; NaN or inf entries are missing.
        u_prev : array_like, shape (nu,), optional
            The control applied since the previous measurement (not needed for the first).
        mask : array_like of bool, shape (ny,), optional
            Which entries are valid (True); an entry is used when it is valid and finite.

        Returns
        -------
        MHEResult
            The estimate; ``measurement`` says what was done with ``y`` (:data:`MEASUREMENT_STATUS`),
            ``nis`` / ``nis_dof`` its innovation. Before any valid entry has arrived (and without a
            prior ``x0``) there is nothing to estimate from: ``x_hat`` is None, ``window`` -1,
            ``status`` ``"not_started"``.

        Raises
        ------
        TypeError, ValueError
            ``y`` or ``mask`` of the wrong type or shape; a missing ``u_prev`` after the first sample.
        """
        t0 = time.perf_counter()
        y, valid = self._check_y(y, mask)
        started = bool(self.ys)
        if started:
            if u_prev is None:
                raise ValueError("update() needs u_prev, the control applied since the previous measurement")
            u_prev = self.system.check_control(u_prev)
        elif not valid.any() and self.x_prior is None:
            return MHEResult(x_hat=None, p_hat=self.p_hat.copy(), success=True, status="not_started", iterations=0,
                             time_ms=1e3 * (time.perf_counter() - t0), window=-1, measurement="missing")
        # the prediction from the previous estimate and its covariance
        if started and self._x_now is not None:
            x_pred, P_pred = self._predict_covariance(self._x_now, u_prev)
            if np.all(np.isfinite(x_pred)) and np.all(np.isfinite(P_pred)):
                nis, dof = self._innovation(y, valid, x_pred, P_pred)
            else:  # the model blows up at the estimate: no prediction to test against
                x_pred, P_pred = None, self._P0.copy()
                nis, dof = float("nan"), 0
        elif started:  # no estimate yet (every solve so far failed): nothing to predict from
            x_pred, P_pred = None, self._P0.copy()
            nis, dof = float("nan"), 0
        else:
            x_pred, P_pred = None, self._P0.copy()
            if self.x_prior is None:  # the prior is the measurement itself: no innovation
                x0 = np.zeros(self.system.nx)
                x0[: self.ny] = y
                self.x_prior = x0
                nis, dof = float("nan"), 0
            else:
                nis, dof = self._innovation(y, valid, self.x_prior, P_pred)
        # a sample equal to the last one in every valid entry: a frozen sensor (a noisy one never
        # repeats exactly), which no change of the plant explains while the gate finds it far off
        repeated = bool(started and valid.any() and np.array_equal(valid, self.vs[-1])
                        and np.array_equal(y[valid], self.ys[-1][valid]))
        accepted, gate_info = self._gate(valid, nis, dof, x_pred is not None, repeated)
        if gate_info.get("gate_reopened"):
            P_pred = self._reopen(P_pred)
        if started:
            self.us.append(u_prev)
        self.ys.append(y)
        self.ms.append(accepted)
        self.vs.append(valid)
        self.ns.append((nis, dof, bool(accepted.any())))
        n = len(self.ys) - 1
        if not accepted.any():
            result = self._update_without_data(n, u_prev, x_pred)
        elif self.mode == "ideal":
            result = self._update_ideal(n, x_pred)
        else:
            result = self._update_rti(n, u_prev)
        self.p_full[self.idx] = self.p_hat
        # the state now: the estimate, or after a failed solve (which keeps the previous estimate)
        # its prediction; the next sample is predicted from it
        self._x_now = self.x_hat if result.success or x_pred is None else x_pred
        self._filtered.append((None if self._x_now is None else self._x_now.copy(), self.p_hat.copy()))
        if self.x_hat is not None:  # a failed solve used nothing: the prediction's covariance
            used = result.success and accepted.any()
            self._cov = self._correct_covariance(P_pred, self._node_weights(n, self.x_hat)) if used else P_pred
        result.measurement = measurement_status(valid, accepted)
        result.nis, result.nis_dof = (nis, dof) if accepted.any() else (float("nan"), 0)
        result.info.update(gate_info)
        nonfinite = not result.success and ("nonfinite" in result.status or "Invalid_Number" in result.status)
        self._lost_run = self._lost_run + 1 if nonfinite else 0
        if self._lost_run >= LOST_AFTER:
            self._recover()
            self._lost_run = 0
            result.info["restarted"] = True
        result.time_ms = 1e3 * (time.perf_counter() - t0)
        return result

    def _reopen(self, P_pred: np.ndarray) -> np.ndarray:
        """The gate re-opens after ``gate_reopen`` rejections: the plant changed, not the sensor.

        The window restarts at the first rejected sample (:meth:`_restart_window`): the rejected
        samples are used again, the older data, which the change made wrong, leave the window, and
        the arrival cost sits on that first sample with a fresh state prior (its measurement) and
        the parameters as estimated with the prior's spread added. A state jump (a push) can then
        be followed by exact dynamics from there, and a parameter jump is fitted on the new data
        alone. Returns the prediction covariance with the prior added. (Keeping the window and
        inflating its arrival cost made a push at one sample look like a damping 30 times the
        plant's: exact dynamics from before the push cannot reach the data after it.)
        """
        P_param = (self._cov if self._cov is not None else self._P0)[self.system.nx :, self.system.nx :]
        self._restart_window(self.gate_reopen, self.p_hat, P_param + self._P0[self.system.nx :, self.system.nx :])
        return P_pred + self._P0

    def _restart_window(self, keep: int, p: np.ndarray, P_param: np.ndarray) -> None:
        """Keep the last ``keep`` samples as a new, growing window (0: none; the next measurement
        starts it, as after :meth:`reset`), their valid entries all used; the arrival prior on its
        first sample: the measured entries there (the estimate of the others), the state
        covariance of the initial prior, the parameters ``p`` with covariance ``P_param``. The
        linearisation point is rebuilt from the measurements at the next update."""
        nx = self.system.nx
        keep = max(0, min(int(keep), len(self.ys)))
        first = None
        if keep:
            x_then = self._filtered[-keep][0] if len(self._filtered) >= keep else None
            first = np.array(self.x_hat if x_then is None else x_then, float)
            y0, v0 = self.ys[-keep], self.vs[-keep]
            first[: self.ny] = np.where(v0, y0, first[: self.ny])
        for dq in (self.ys, self.ms, self.vs, self.ns):
            while len(dq) > keep:
                dq.popleft()
        while len(self.us) > max(keep - 1, 0):
            self.us.popleft()
        for j in range(len(self.ms)):
            self.ms[j] = self.vs[j].copy()
            self.ns[j] = (float("nan"), 0, True)  # their innovations were against the old estimate
        self.x_prior = first
        self.p_hat = np.asarray(p, float).copy()
        self.p_prior = self.p_hat.copy()
        self._pe = self.p_hat.copy()
        self.p_full[self.idx] = self.p_hat
        P = np.zeros_like(self._P0)
        P[:nx, :nx] = self._P0[:nx, :nx]
        P[nx:, nx:] = P_param
        self.P_arrival = P
        self._X, self._X_n, self._w, self._w_n, self._z_qp = None, -1, None, -1, None
        if self.mode == "rti":
            self._qp.reset()

    def _recover(self) -> None:
        """After :data:`LOST_AFTER` failed updates in a row on non-finite numbers (an estimate at
        which the model itself blows up, e.g. a damping its integrator cannot resolve): start
        again from the next measurement with the initial parameters and prior (counted in
        ``restarts``): keeping the estimate would fail at every sample from then on."""
        self.restarts += 1
        self._restart_window(0, self._p_init[self.idx], self._P0[self.system.nx :, self.system.nx :])
        self._x_now = None
        self._cov = None
        self._rejected_run = 0

    def _gate_armed(self) -> bool:
        """Whether the prediction has earned the gate's trust: at least :data:`GATE_MIN_SAMPLES`
        innovations of used samples in the window, and together consistent (their NIS sum within
        the ``gate_probability`` quantile of its chi-square distribution). A model error (a
        wrong parameter at the start, a coarse prediction in fast motion) makes consistent data
        look like outliers; then the gate waits, and the estimator is least squares."""
        n, total, dofs = 0, 0.0, 0
        for v, d, used in self.ns:
            if used and d > 0 and v == v:  # v == v: not NaN
                n, total, dofs = n + 1, total + v, dofs + d
        return n >= GATE_MIN_SAMPLES and total <= chi2_quantile(self.gate_probability, dofs)

    def _gate(self, valid: np.ndarray, nis: float, dof: int, predicted: bool,
              repeated: bool = False) -> tuple[np.ndarray, dict]:
        """The entries to use and the gate's record: all valid ones unless the chi-square test
        rejects the sample (never the first, which has no prediction). After ``gate_reopen``
        consecutive rejections the gate re-opens (see :meth:`_reopen`) and stays open, accepting
        every sample, until one passes the test again. A rejected sample that repeats the last one
        exactly (``repeated``: a frozen sensor) is rejected without counting towards re-opening:
        re-opening assumes the plant changed, and no plant change freezes the measurement."""
        if not (self.gate and predicted and dof > 0):
            return valid.copy(), {}
        threshold = chi2_quantile(self.gate_probability, dof)
        info = {"gate_nis": nis, "gate_threshold": threshold, "gate_reopened": False, "gate_armed": True}
        if self._rejected_run == 0 and not self._gate_armed():
            info["gate_armed"] = False
            return valid.copy(), info
        if not nis > threshold:
            self._rejected_run = 0
            return valid.copy(), info
        if repeated:
            info["repeated"] = True
            self.rejections += 1
            return np.zeros_like(valid), info
        if self._rejected_run >= self.gate_reopen:  # open: re-opened now, or still catching up
            if self._rejected_run == self.gate_reopen:
                self.gate_reopenings += 1
                info["gate_reopened"] = True
                self._rejected_run += 1
            return valid.copy(), info
        self._rejected_run += 1
        self.rejections += 1
        return np.zeros_like(valid), info

    def estimate_batch(self, ys, us, x0=None, p0=None, masks=None) -> MHETrajectory:
        """Run the estimator afresh over a recorded sequence.

        Parameters
        ----------
        ys : array_like, shape (K+1, ny)
            The measurements; ``ys[k+1]`` was taken after ``us[k]`` was applied. NaN or inf
            entries are missing.
        us : array_like, shape (K, nu)
            The applied controls (shape ``(K,)`` is accepted for one input).
        x0 : array_like, optional
            Arrival-cost prior of the first state (default: the first measurement, see :meth:`reset`).
        p0 : array_like, optional
            Full parameter vector to start from (default: the constructor's ``p_init``, not the
            current estimate, so that every call gives the same result on the same data).
        masks : array_like of bool, shape (K+1, ny), optional
            Which entries are valid (see :meth:`update`).

        Returns
        -------
        MHETrajectory
            The estimate after every measurement, with the per-sample results.

        Raises
        ------
        ValueError
            When the shapes do not match or the window is longer than the data.
        """
        ys, us = self._check_batch(ys, us)
        if masks is not None:
            masks = np.asarray(masks)
            if masks.shape != ys.shape:
                raise ValueError(f"masks must have the shape of ys {ys.shape}, got {masks.shape}")
        self.reset(x0, self._p_init if p0 is None else p0)
        results = [self.update(ys[0], mask=None if masks is None else masks[0])]
        for k in range(len(us)):
            results.append(self.update(ys[k + 1], us[k], mask=None if masks is None else masks[k + 1]))
        nan = np.full(self.system.nx, np.nan)
        return MHETrajectory(
            x_hat=np.array([nan if r.x_hat is None else r.x_hat for r in results]),
            p_hat=np.array([r.p_hat for r in results]),
            success=np.array([r.success for r in results]),
            time_ms=np.array([r.time_ms for r in results]),
            window=np.array([r.window for r in results]),
            failures=self.failures,
            results=results,
            measurement=np.array([r.measurement for r in results], dtype=object),
            nis=np.array([r.nis for r in results]),
            nis_dof=np.array([r.nis_dof for r in results]),
        )

    def _check_batch(self, ys, us) -> tuple[np.ndarray, np.ndarray]:
        ys, us = np.asarray(ys, float), np.asarray(us, float)
        nu = self.system.nu
        if us.ndim == 1 and nu == 1:
            us = us[:, None]
        if ys.ndim != 2 or ys.shape[1] != self.ny or len(ys) < 1:
            raise ValueError(f"ys must have shape (K+1, {self.ny}) ({self.measure} measurements), got shape {ys.shape}")
        K = len(ys) - 1
        if us.shape != (K, nu):
            raise ValueError(f"us must have shape (K, nu) = ({K}, {nu}) for ys of shape {ys.shape}, got {us.shape}")
        if self.N > K:
            raise ValueError(f"horizon N={self.N} samples is longer than the data (K={K} samples)")
        return ys, us

    @property
    def p(self) -> np.ndarray:
        """The full parameter vector with the current estimates in place."""
        return self.p_full.copy()
