"""Figures of trajectories (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_trajectory", "save_figure"]


def plot_trajectory(
    t,
    x,
    u,
    path: str | Path,
    title: str = "",
    state_names=None,
    control_names=None,
    reference: tuple | None = None,
    labels: tuple[str, str] = ("solution", "reference"),
) -> Path:
    """Write a figure with one panel per state and control (controls drawn as held steps).

    ``reference`` is an optional ``(t, x, u)`` drawn dashed for comparison (e.g. the OC solution).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, x, u = np.asarray(t), np.asarray(x), np.asarray(u).reshape(len(t) - 1, -1)
    nx, nu = x.shape[1], u.shape[1]
    state_names = state_names or [f"x{i}" for i in range(nx)]
    control_names = control_names or [f"u{i}" for i in range(nu)]
    fig, axes = plt.subplots(nx + nu, 1, figsize=(7, 1.6 * (nx + nu) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    for i in range(nx):
        axes[i].plot(t, x[:, i], label=labels[0])
        if reference is not None:
            axes[i].plot(reference[0], np.asarray(reference[1])[:, i], "--", label=labels[1])
        axes[i].set_ylabel(state_names[i])
    for j in range(nu):
        ax = axes[nx + j]
        ax.step(t[:-1], u[:, j], where="post", label=labels[0])
        if reference is not None:
            ax.step(
                reference[0][:-1], np.asarray(reference[2]).reshape(-1, nu)[:, j], "--", where="post", label=labels[1]
            )
        ax.set_ylabel(control_names[j])
    axes[-1].set_xlabel("t [s]")
    if reference is not None:
        axes[0].legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    for ax in axes:
        ax.grid(alpha=0.3)
    return save_figure(fig, path)


def save_figure(fig, path: str | Path, dpi: int = 110, metadata: dict | None = None) -> Path:
    """Lay out ``fig``, write it to ``path`` (parent folders created; atomically, so a reader or a
    rewrite during a run never sees half a file) with the PNG ``metadata`` text chunks, and close it."""
    import os
    import tempfile

    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, metadata=metadata)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    plt.close(fig)
    return path
