"""Figures of Leo's squat: the root height against the setpoints, and a stick-figure animation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

__all__ = ["leo_stick_points", "plot_squat", "animate_squat"]

#: The chain drawn as the stick figure (Pinocchio frames of the squat model).
_CHAIN = ("heel", "toe", "ankle", "knee", "hip", "root", "shoulder")


def leo_stick_points(system, q) -> dict[str, np.ndarray]:
    """World (x, z) of Leo's heel, toe, joints, root point, arm end and centre of mass at ``q``
    (Pinocchio forward kinematics)."""
    model = system.pin_model
    data = model.createData()
    q = np.asarray(q, float)
    pin.framesForwardKinematics(model, data, q)
    out = {}
    for name in _CHAIN:
        if model.existFrame(name):
            out[name] = data.oMf[model.getFrameId(name)].translation[[0, 2]].copy()
    if model.existFrame("arm"):
        M = data.oMf[model.getFrameId("arm")]
        lever = model.inertias[model.getJointId("shoulder")].lever
        out["hand"] = (M.translation + M.rotation @ (2.0 * lever))[[0, 2]]
    out["com"] = pin.centerOfMass(model, data, q)[[0, 2]].copy()
    return out


def plot_squat(result, path: str | Path, system=None, title: str = "", reference=None) -> Path:
    """Root height, setpoints and voltages of a :class:`~.episode.SquatResult` (``reference``: a
    second result drawn dashed, e.g. NMPC on the ideal plant)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ocrl.ocp.plotting import save_figure
    from ocrl.ocp.problems.squat import squat_functions, squat_system

    system = system or squat_system()
    height = squat_functions(system)["height"]
    fig, (ax, axu) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    runs = [(result, "-", "run")] + ([(reference, "--", "reference")] if reference is not None else [])
    for res, style, label in runs:
        h = np.array([float(height(x[: system.nq])) for x in res.x])
        ax.plot(res.t, h, style, label=f"{label} ({res.squats:g} squats)")
    ax.step(result.t, result.h_bar, ":", where="post", color="k", label="setpoint")
    ax.set_ylabel("root height [m]")
    ax.legend(fontsize="small")
    for j in range(result.u.shape[1]):
        axu.step(result.t[:-1], result.u[:, j], where="post", label=system.control_names[j])
    axu.set_ylabel("voltage [V]")
    axu.set_xlabel("t [s]")
    axu.legend(fontsize="small", ncol=3)
    for a in (ax, axu):
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def animate_squat(result, path: str | Path, system=None, fps: int = 15, title: str = "") -> Path:
    """A stick-figure animation (GIF through Pillow) of a squat episode, every ``30 / fps``-th
    sample drawn (real time at the task's 33.3 ms sampling)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    from ocrl.ocp.problems.squat import squat_system

    system = system or squat_system()
    dt = float(result.t[1] - result.t[0]) if len(result.t) > 1 else 1 / 30
    stride = max(1, int(round(1.0 / (fps * dt))))
    frames = list(range(0, len(result.x), stride))
    fig, ax = plt.subplots(figsize=(4, 5))
    ax.set_xlim(-0.25, 0.3)
    ax.set_ylim(-0.02, 0.6)
    ax.set_aspect("equal")
    ax.axhline(0.0, color="0.5", lw=1)
    (leg,) = ax.plot([], [], "o-", lw=3, color="tab:blue")
    (arm,) = ax.plot([], [], "o-", lw=2, color="tab:orange")
    (com,) = ax.plot([], [], "x", ms=8, color="tab:red")
    target = ax.axhline(0.0, ls=":", color="k")
    text = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)

    def draw(i):
        k = frames[i]
        pts = leo_stick_points(system, result.x[k, : system.nq])
        chain = [pts[n] for n in ("toe", "heel", "ankle", "knee", "hip", "root", "shoulder") if n in pts]
        leg.set_data([p[0] for p in chain], [p[1] for p in chain])
        if "hand" in pts:
            arm.set_data([pts["shoulder"][0], pts["hand"][0]], [pts["shoulder"][1], pts["hand"][1]])
        com.set_data([pts["com"][0]], [pts["com"][1]])
        target.set_ydata([result.h_bar[k]] * 2)
        text.set_text(f"t = {result.t[k]:.2f} s   setpoint {result.h_bar[k]:.2f} m")
        return leg, arm, com, target, text

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=True)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path
