"""Text snippets of planar URDF models (links with one inertia, joints about +-y).

Shared by the generated Leo models (:mod:`ocrl.models.leo_squat`, :mod:`ocrl.models.leo_walk`), so both
are written from the same parameter set and in the same conventions.
"""

from __future__ import annotations

__all__ = ["urdf_link", "urdf_joint"]


def urdf_link(name: str, mass: float, com: tuple[float, float], iyy: float) -> str:
    """A link with mass ``mass`` at ``com`` = (x, z) and inertia ``iyy`` about the y axis.

    Planar robot: only ``I_yy`` matters; ``I_xx`` and ``I_zz`` are set equal to keep the tensor valid.
    """
    return (
        f'  <link name="{name}">\n'
        f'    <inertial>\n      <origin xyz="{com[0]:.9g} 0 {com[1]:.9g}" rpy="0 0 0"/>\n'
        f'      <mass value="{mass:.9g}"/>\n'
        f'      <inertia ixx="{iyy:.9g}" ixy="0" ixz="0" iyy="{iyy:.9g}" iyz="0" izz="{iyy:.9g}"/>\n'
        f"    </inertial>\n  </link>\n"
    )


def urdf_joint(
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz,
    pitch: float = 0.0,
    limits=None,
    axis: str = "0 1 0",
) -> str:
    """A ``fixed``, ``revolute`` or ``prismatic`` joint at ``xyz`` = (x, z) in the parent, rotated
    by ``pitch`` about y; ``limits`` (lower, upper) for the moving kinds."""
    s = f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
    s += f'    <origin xyz="{xyz[0]:.9g} 0 {xyz[1]:.9g}" rpy="0 {pitch:.9g} 0"/>\n'
    if kind in ("revolute", "prismatic"):
        s += f'    <axis xyz="{axis}"/>\n'
        s += f'    <limit lower="{limits[0]:.9g}" upper="{limits[1]:.9g}" effort="10" velocity="30"/>\n'
    return s + "  </joint>\n"
