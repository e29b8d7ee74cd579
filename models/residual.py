"""Learned residual dynamics: a small MLP whose weights are model parameters.

:class:`MLPResidual` is a multilayer perceptron ``r(z)`` from a selection ``z`` of ``[x, u]`` to
the accelerations (the velocity rows of ``xdot``) that the nominal model misses, with input and
output normalisation and a bounded output::

    r(z) = m_out + s_out * b * tanh(net((z - m_in) * s_in) / b)

Its whole content (normalisation and weights) is one flat vector :attr:`MLPResidual.theta`. The
CasADi expression (:meth:`MLPResidual.casadi`) takes ``theta`` as a symbol, so
:meth:`ocrl.models.System.with_residual` appends it to the System's parameters: the OCP, the
real-time iteration (its compiled kernel included) and the moving horizon estimator see an
ordinary parameter vector, and a retrained network is a new parameter value, not a new
compilation. ``theta`` with a zero last layer and ``m_out = 0`` is exactly the nominal model
(:meth:`MLPResidual.zero_theta`).

Training (:meth:`MLPResidual.fit`) runs in PyTorch in float64, so the CasADi expression and the
network agree to rounding (``1e-12``). PyTorch is imported when fitting, not with this module.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

__all__ = ["MLPResidual", "MLPSpec", "FitReport", "ACTIVATIONS", "mlp_spec"]

#: Hidden-layer activations: name -> (numpy, casadi). Softplus as ``torch.nn.Softplus``: linear
#: above 20, where ``log(1 + e^a)`` equals ``a`` to 2e-9.
ACTIVATIONS = {
    "tanh": (np.tanh, ca.tanh),
    "softplus": (lambda a: np.where(a > 20, a, np.log1p(np.exp(np.minimum(a, 20.0)))),
                 lambda a: ca.if_else(a > 20, a, ca.log1p(ca.exp(ca.fmin(a, 20))))),
}


@dataclass(frozen=True)
class MLPSpec:
    """The structure of an :class:`MLPResidual` inside a parameter vector, for compiled evaluators
    that take its weights as runtime data (the RTI kernel's batched residual, ``ocrl.ocp.kernel``).

    Attributes
    ----------
    widths : tuple of int
        ``(n_in, *hidden, n_out)``.
    activation : str
        A key of :data:`ACTIVATIONS`.
    bound : float
        The output bound (:attr:`MLPResidual.bound`).
    inputs : tuple of int
        Indices into ``[x, u]`` of the inputs ``z``.
    theta_offset : int
        Where ``theta`` starts in the parameter vector ``p`` of the function it describes.
    """

    widths: tuple
    activation: str
    bound: float
    inputs: tuple
    theta_offset: int

    @property
    def n_theta(self) -> int:
        w = self.widths
        return 2 * w[0] + sum(w[k + 1] * (w[k] + 1) for k in range(len(w) - 1)) + 2 * w[-1]


#: the attribute of a residual ``casadi.Function`` that holds its :class:`MLPSpec`
_SPEC_ATTR = "_ocrl_mlp_spec"


def mlp_spec(fn) -> MLPSpec | None:
    """The :class:`MLPSpec` attached to a residual function ``(x, u, p) -> r`` (as
    :meth:`ocrl.models.ResidualSystem.acceleration_residual` builds it), or ``None`` (any other
    function: the callers then use the CasADi expression itself)."""
    spec = getattr(fn, _SPEC_ATTR, None)
    return spec if isinstance(spec, MLPSpec) else None


def attach_spec(fn, spec: MLPSpec):
    """Attach ``spec`` to the function ``fn`` (returned; see :func:`mlp_spec`)."""
    setattr(fn, _SPEC_ATTR, spec)
    return fn


@dataclass
class FitReport:
    """What a fit did: sizes, errors (RMSE in the targets' units, per output) and time."""

    samples: int
    epochs: int
    train_rmse: list[float]
    val_rmse: list[float]
    seconds: float
    baseline_rmse: list[float] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"samples": self.samples, "epochs": self.epochs, "train_rmse": self.train_rmse,
                "val_rmse": self.val_rmse, "baseline_rmse": self.baseline_rmse, "seconds": self.seconds}


class MLPResidual:
    """An MLP ``R^n_in -> R^n_out`` with normalisation and a bounded output, its state one vector.

    Parameters
    ----------
    n_in, n_out : int
        Input and output sizes (positive).
    hidden : sequence of int
        Hidden layer widths (default two layers of 64).
    activation : {"tanh", "softplus"}
        Hidden-layer activation.
    bound : float
        Output bound in units of the targets' standard deviation (``r`` stays within
        ``m_out +- bound * s_out``), positive.
    theta : array_like, optional
        The flat parameter vector (default: :meth:`zero_theta`, the zero residual).

    Attributes
    ----------
    theta : numpy.ndarray
        ``[m_in, s_in, W_1, b_1, ..., W_L, b_L, m_out, s_out]``, the ``W_k`` row-major
        ``(out, in)`` as in ``torch.nn.Linear``.
    """

    def __init__(self, n_in: int, n_out: int, hidden=(64, 64), activation: str = "tanh", bound: float = 3.0,
                 theta=None) -> None:
        if int(n_in) < 1 or int(n_out) < 1:
            raise ValueError(f"n_in and n_out must be positive, got {n_in}, {n_out}")
        hidden = tuple(int(h) for h in hidden)
        if any(h < 1 for h in hidden):
            raise ValueError(f"hidden widths must be positive, got {hidden}")
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; choose one of {sorted(ACTIVATIONS)}")
        if not np.isfinite(bound) or bound <= 0:
            raise ValueError(f"bound must be a positive number, got {bound!r}")
        self.n_in, self.n_out, self.hidden = int(n_in), int(n_out), hidden
        self.activation, self.bound = activation, float(bound)
        self.theta = self.zero_theta() if theta is None else self.check_theta(theta)

    # ------------------------------------------------------------------ layout
    @property
    def widths(self) -> tuple[int, ...]:
        return (self.n_in, *self.hidden, self.n_out)

    @property
    def n_theta(self) -> int:
        """Size of :attr:`theta`."""
        w = self.widths
        return 2 * self.n_in + sum(w[k + 1] * (w[k] + 1) for k in range(len(w) - 1)) + 2 * self.n_out

    def _split(self, theta):
        """``(m_in, s_in, [(W, b), ...], m_out, s_out)`` views of ``theta`` (numpy or CasADi)."""
        i = 0

        def take(n):
            nonlocal i
            out = theta[i : i + n]
            i += n
            return out

        m_in, s_in = take(self.n_in), take(self.n_in)
        layers = []
        w = self.widths
        for k in range(len(w) - 1):
            W = take(w[k + 1] * w[k])
            b = take(w[k + 1])
            layers.append((W, b, w[k + 1], w[k]))
        m_out, s_out = take(self.n_out), take(self.n_out)
        return m_in, s_in, layers, m_out, s_out

    def zero_theta(self) -> np.ndarray:
        """The zero residual: unit normalisation, small random hidden weights (seed 0), zero output."""
        rng = np.random.default_rng(0)
        parts = [np.zeros(self.n_in), np.ones(self.n_in)]
        w = self.widths
        for k in range(len(w) - 1):
            last = k == len(w) - 2
            W = np.zeros((w[k + 1], w[k])) if last else rng.normal(0, 1 / np.sqrt(w[k]), (w[k + 1], w[k]))
            parts += [W.ravel(), np.zeros(w[k + 1])]
        parts += [np.zeros(self.n_out), np.ones(self.n_out)]
        return np.concatenate(parts)

    def check_theta(self, theta) -> np.ndarray:
        """Validate a parameter vector (shape, finiteness, positive scales)."""
        th = np.asarray(theta, dtype=float).reshape(-1)
        if th.size != self.n_theta:
            raise ValueError(f"theta must have {self.n_theta} entries for widths {self.widths}, got {th.size}")
        if not np.all(np.isfinite(th)):
            raise ValueError("theta contains NaN or inf")
        _, s_in, _, _, s_out = self._split(th)
        if np.any(s_in <= 0) or np.any(s_out <= 0):
            raise ValueError("theta's input and output scales must be positive")
        return th

    # ------------------------------------------------------------------ evaluation
    def __call__(self, z, theta=None) -> np.ndarray:
        """The residual at ``z`` (shape ``(n_in,)`` or ``(n, n_in)``), in NumPy."""
        th = self.theta if theta is None else np.asarray(theta, float)
        z = np.asarray(z, dtype=float)
        single = z.ndim == 1
        Z = np.atleast_2d(z)
        if Z.shape[1] != self.n_in:
            raise ValueError(f"z must have {self.n_in} columns, got shape {z.shape}")
        m_in, s_in, layers, m_out, s_out = self._split(th)
        act = ACTIVATIONS[self.activation][0]
        h = (Z - m_in) * s_in
        for k, (W, b, no, ni) in enumerate(layers):
            h = h @ W.reshape(no, ni).T + b
            if k < len(layers) - 1:
                h = act(h)
        r = m_out + s_out * self.bound * np.tanh(h / self.bound)
        return r[0] if single else r

    def casadi(self, z, theta):
        """The residual as a CasADi expression of ``z`` (``n_in`` x 1) and ``theta`` (``n_theta`` x 1)."""
        m_in, s_in, layers, m_out, s_out = self._split(theta)
        act = ACTIVATIONS[self.activation][1]
        h = (z - m_in) * s_in
        for k, (W, b, no, ni) in enumerate(layers):
            # theta holds W row-major (torch's layout); CasADi reshapes column-major: W^T, transposed
            h = ca.mtimes(ca.reshape(W, ni, no).T, h) + b
            if k < len(layers) - 1:
                h = act(h)
        return m_out + s_out * self.bound * ca.tanh(h / self.bound)

    def spec(self, inputs, theta_offset: int) -> MLPSpec:
        """This network's :class:`MLPSpec` with its inputs at ``inputs`` of ``[x, u]`` and ``theta``
        at ``theta_offset`` of a parameter vector."""
        inputs = tuple(int(i) for i in inputs)
        if len(inputs) != self.n_in:
            raise ValueError(f"{self.n_in} inputs expected, got {len(inputs)}")
        return MLPSpec(self.widths, self.activation, self.bound, inputs, int(theta_offset))

    def function(self) -> ca.Function:
        """``casadi.Function`` ``residual(z, theta) -> r`` (SX)."""
        z, th = ca.SX.sym("z", self.n_in), ca.SX.sym("theta", self.n_theta)
        return ca.Function("residual", [z, th], [self.casadi(z, th)], ["z", "theta"], ["r"])

    def copy(self, theta=None) -> MLPResidual:
        """A residual of the same structure with ``theta`` (default: a copy of this one's)."""
        return MLPResidual(self.n_in, self.n_out, self.hidden, self.activation, self.bound,
                           self.theta.copy() if theta is None else theta)

    def to_dict(self) -> dict:
        """Structure and weights as plain JSON types (:meth:`from_dict` restores it exactly)."""
        return {"n_in": self.n_in, "n_out": self.n_out, "hidden": list(self.hidden), "activation": self.activation,
                "bound": self.bound, "theta": self.theta.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> MLPResidual:
        """The residual of :meth:`to_dict`'s output (validated)."""
        missing = {"n_in", "n_out", "hidden", "theta"} - set(d)
        if missing:
            raise ValueError(f"a residual's dict needs {sorted(missing)}")
        return cls(d["n_in"], d["n_out"], d["hidden"], d.get("activation", "tanh"), d.get("bound", 3.0), d["theta"])

    def __repr__(self) -> str:
        return (f"MLPResidual({self.n_in} -> {'x'.join(map(str, self.hidden))} {self.activation} -> {self.n_out}, "
                f"bound={self.bound:g}, {self.n_theta} parameters)")

    # ------------------------------------------------------------------ torch
    def to_torch(self, theta=None):
        """The network (without the normalisation) as a float64 ``torch.nn.Sequential``."""
        import torch

        th = self.theta if theta is None else np.asarray(theta, float)
        _, _, layers, _, _ = self._split(th)
        mods = []
        act = {"tanh": torch.nn.Tanh, "softplus": torch.nn.Softplus}[self.activation]
        for k, (W, b, no, ni) in enumerate(layers):
            lin = torch.nn.Linear(ni, no, dtype=torch.float64)
            with torch.no_grad():
                lin.weight.copy_(torch.as_tensor(W.reshape(no, ni)))
                lin.bias.copy_(torch.as_tensor(b))
            mods.append(lin)
            if k < len(layers) - 1:
                mods.append(act())
        return torch.nn.Sequential(*mods)

    def torch_forward(self, net, Z, theta=None):
        """The residual of the torch ``net`` (from :meth:`to_torch`) at the tensor ``Z`` (n, n_in),
        with this residual's normalisation: differentiable, the reference of the export tests."""
        import torch

        th = self.theta if theta is None else np.asarray(theta, float)
        m_in, s_in, m_out, s_out = (torch.as_tensor(np.asarray(a)) for a in _pick(self._split(th)))
        y = net((Z - m_in) * s_in)
        return m_out + s_out * self.bound * torch.tanh(y / self.bound)

    def _theta_from(self, net, m_in, s_in, m_out, s_out) -> np.ndarray:
        parts = [m_in, s_in]
        for mod in net:
            if hasattr(mod, "weight"):
                parts += [mod.weight.detach().numpy().ravel(), mod.bias.detach().numpy()]
        parts += [m_out, s_out]
        return np.concatenate([np.asarray(p, float).ravel() for p in parts])

    def fit(self, Z, R, *, epochs: int = 600, lr: float = 3e-3, weight_decay: float = 1e-6, batch_size: int = 256,
            val_fraction: float = 0.2, seed: int = 0, warm_start: bool = False, patience: int = 100,
            threads: int | None = 1) -> FitReport:
        """Fit to targets ``R`` (n, n_out) at inputs ``Z`` (n, n_in); sets :attr:`theta`.

        Adam on minibatches of the mean squared error in normalised units, the normalisation
        taken from the data (``s = 1 / std``, floored); ``val_fraction`` of the samples (shuffled
        with ``seed``) are held out and the weights of the best validation error are kept (early
        stopping after ``patience`` epochs without improvement). ``warm_start`` starts from the
        current weights instead of a fresh initialisation (seeded). Returns a :class:`FitReport`.
        """
        import torch

        Z, R = np.asarray(Z, float), np.asarray(R, float)
        if Z.ndim != 2 or Z.shape[1] != self.n_in or R.ndim != 2 or R.shape[1] != self.n_out or len(Z) != len(R):
            raise ValueError(f"fit needs Z (n, {self.n_in}) and R (n, {self.n_out}) of one length, "
                             f"got {Z.shape} and {R.shape}")
        if len(Z) < 10:
            raise ValueError(f"fit needs at least 10 samples, got {len(Z)}")
        if not (np.all(np.isfinite(Z)) and np.all(np.isfinite(R))):
            raise ValueError("fit: Z or R contains NaN or inf")
        t0 = time.perf_counter()
        prev_threads = torch.get_num_threads()
        if threads:
            torch.set_num_threads(int(threads))
        try:
            tr, val, (m_in, s_in, m_out, s_out) = split_and_normalise(Z, R, val_fraction, seed)
            n_val = len(val)
            torch.manual_seed(seed)
            if warm_start:
                net = self.to_torch()
            else:
                net = self.copy().to_torch()
                for mod in net:
                    if hasattr(mod, "reset_parameters"):
                        mod.reset_parameters()
            Zt = torch.as_tensor((Z - m_in) * s_in)
            Yt = torch.as_tensor((R - m_out) / s_out)
            opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
            b = self.bound

            def predict(idx):
                return b * torch.tanh(net(Zt[idx]) / b)

            best, best_state, since, done = np.inf, None, 0, 0
            gen = torch.Generator().manual_seed(seed)
            tr_t = torch.as_tensor(tr)
            val_t = torch.as_tensor(val if n_val else tr)
            for epoch in range(1, int(epochs) + 1):
                done = epoch
                order = tr_t[torch.randperm(len(tr_t), generator=gen)]
                for i in range(0, len(order), batch_size):
                    idx = order[i : i + batch_size]
                    opt.zero_grad()
                    loss = torch.mean((predict(idx) - Yt[idx]) ** 2)
                    loss.backward()
                    opt.step()
                with torch.no_grad():
                    v = float(torch.mean((predict(val_t) - Yt[val_t]) ** 2))
                if v < best - 1e-12:
                    best, since = v, 0
                    best_state = [p.detach().clone() for p in net.parameters()]
                else:
                    since += 1
                    if since >= patience:
                        break
            with torch.no_grad():
                for p, q in zip(net.parameters(), best_state, strict=True):
                    p.copy_(q)
        finally:
            torch.set_num_threads(prev_threads)
        self.theta = self.check_theta(self._theta_from(net, m_in, s_in, m_out, s_out))

        def rmse(idx):
            if len(idx) == 0:
                return [float("nan")] * self.n_out
            return np.sqrt(np.mean((self(Z[idx]) - R[idx]) ** 2, axis=0)).tolist()

        return FitReport(samples=len(Z), epochs=done, train_rmse=rmse(tr), val_rmse=rmse(val),
                         seconds=time.perf_counter() - t0,
                         baseline_rmse=np.sqrt(np.mean(R[val if n_val else tr] ** 2, axis=0)).tolist())


def split_and_normalise(Z, R, val_fraction: float, seed: int):
    """The fit's data split and normalisation: ``(train, val, (m_in, s_in, m_out, s_out))``, the
    held-out ``val_fraction`` of the rows shuffled with ``seed``, ``s_in = 1 / std`` (floored at
    1e-6) and ``s_out = std`` (floored at 1e-9) of the training rows."""
    perm = np.random.default_rng(seed).permutation(len(Z))
    n_val = int(round(val_fraction * len(Z)))
    val, tr = perm[:n_val], perm[n_val:]
    norm = (Z[tr].mean(0), 1.0 / np.maximum(Z[tr].std(0), 1e-6), R[tr].mean(0), np.maximum(R[tr].std(0), 1e-9))
    return tr, val, norm


def _pick(split):
    m_in, s_in, _, m_out, s_out = split
    return m_in, s_in, m_out, s_out
