"""Symbolic rigid-body algorithms in CasADi over any ``pinocchio.Model``.

The PyPI ``pin`` wheel ships no ``pinocchio.casadi``, so this module re-implements the
few algorithms the toolbox needs (forward kinematics, RNEA, CRBA, ABA, centre of mass)
on CasADi ``SX`` for kinematic trees made of 1-DoF revolute and prismatic joints.

Conventions follow Pinocchio exactly, so results can be compared one to one:

* spatial motion ``[v; w]`` (linear first), spatial force ``[f; n]``;
* ``liMi`` maps coordinates of joint frame ``i`` into its parent: ``x_p = R x_i + p``;
* every quantity of body ``i`` is expressed in its own joint frame (local);
* gravity is ``model.gravity`` (linear part), applied as a base acceleration ``-g``.

Tests compare every function here with ``pinocchio.rnea``, ``crba``, ``aba``,
``computeABADerivatives`` and ``centerOfMass`` on random states (agreement 1e-9).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

__all__ = ["SymbolicRigidBody", "UnsupportedJointError"]

_AXES = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]), "Z": np.array([0.0, 0.0, 1.0])}


class UnsupportedJointError(ValueError):
    """Raised for joint types the symbolic twin does not implement."""


@dataclass(frozen=True)
class _Joint:
    """One 1-DoF joint: kind ``"R"`` (revolute) or ``"P"`` (prismatic) about ``axis``."""

    kind: str
    axis: np.ndarray
    idx_q: int
    idx_v: int


def _parse_joint(jmodel: pin.JointModel) -> _Joint:
    name = jmodel.shortname()
    if jmodel.nq != 1 or jmodel.nv != 1:
        raise UnsupportedJointError(
            f"joint type {name} (nq={jmodel.nq}, nv={jmodel.nv}) is not supported by the symbolic "
            "twin; only 1-DoF revolute and prismatic joints are (use a bounded 'revolute' URDF joint "
            "instead of 'continuous')"
        )
    if name in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return _Joint("R", _AXES[name[-1]], jmodel.idx_q, jmodel.idx_v)
    if name in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return _Joint("P", _AXES[name[-1]], jmodel.idx_q, jmodel.idx_v)
    if name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(jmodel.extract().axis if hasattr(jmodel, "extract") else jmodel.axis, float)
        return _Joint("R" if "Revolute" in name else "P", axis / np.linalg.norm(axis), jmodel.idx_q, jmodel.idx_v)
    raise UnsupportedJointError(f"joint type {name} is not supported by the symbolic twin")


def _skew(w):
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]),
        ca.horzcat(w[2], 0, -w[0]),
        ca.horzcat(-w[1], w[0], 0),
    )


def _axis_rotation(axis: np.ndarray, q):
    """Rotation matrix of angle ``q`` about a unit ``axis`` (Rodrigues), exact for X/Y/Z."""
    c, s = ca.cos(q), ca.sin(q)
    K = ca.DM(np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]))
    return ca.DM.eye(3) + s * K + (1 - c) * ca.mtimes(K, K)


class SymbolicRigidBody:
    """CasADi twin of a Pinocchio model (kinematic tree of 1-DoF joints).

    Parameters
    ----------
    model : pinocchio.Model
        The model; its joints must be 1-DoF revolute or prismatic (aligned or unaligned).

    Notes
    -----
    The methods take CasADi symbols (``SX``/``MX``) or numbers and return expressions;
    wrap them in ``casadi.Function`` once and reuse the function.
    """

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        self.nq = model.nq
        self.nv = model.nv
        self.joints = [None] + [_parse_joint(model.joints[i]) for i in range(1, model.njoints)]
        self.parents = [int(p) for p in model.parents]
        self._placements = [(np.array(M.rotation), np.array(M.translation)) for M in model.jointPlacements]
        self._inertias = [(float(I.mass), np.array(I.lever), np.array(I.inertia)) for I in model.inertias]
        self.gravity = np.array(model.gravity.linear)
        #: Rotor inertia reflected to each joint (``model.armature``), added to the mass matrix's
        #: diagonal exactly as Pinocchio's ``rnea``, ``crba`` and ``aba`` do.
        self.armature = np.array(model.armature, float)
        self._extra: dict[int, object] = {}

    def with_inertia(self, extra: dict[int, object]) -> SymbolicRigidBody:
        """A twin whose body ``i`` has the spatial inertia ``model.inertias[i] + extra[i]``.

        ``extra`` maps joint (body) indices to 6x6 spatial inertias in the joint's frame
        (Pinocchio's ordering, linear part first), symbolic or numeric: e.g. a parameter times
        the inertia of a unit point mass, for masses the controller's model estimates.
        """
        import copy

        twin = copy.copy(self)
        twin._extra = {int(i): I for i, I in extra.items()}
        for i in twin._extra:
            if not 1 <= i < self.model.njoints:
                raise ValueError(f"no body {i} to add inertia to (bodies 1..{self.model.njoints - 1})")
        return twin

    # ------------------------------------------------------------------ spatial algebra
    def _joint_transform(self, i: int, q):
        """(R, p) of ``liMi(q)`` = placement * joint motion."""
        R0, p0 = self._placements[i]
        j = self.joints[i]
        qi = q[j.idx_q]
        if j.kind == "R":
            R = ca.mtimes(ca.DM(R0), _axis_rotation(j.axis, qi))
            p = ca.DM(p0)
        else:
            R = ca.DM(R0)
            p = ca.DM(p0) + ca.mtimes(ca.DM(R0), ca.DM(j.axis)) * qi
        return R, p

    @staticmethod
    def _act_inv_motion(R, p, v, w):
        """Parent-frame motion (v, w) expressed in the child frame."""
        Rt = R.T
        return ca.mtimes(Rt, v - ca.cross(p, w)), ca.mtimes(Rt, w)

    @staticmethod
    def _act_force(R, p, f, n):
        """Child-frame force (f, n) expressed in the parent frame."""
        fp = ca.mtimes(R, f)
        return fp, ca.mtimes(R, n) + ca.cross(p, fp)

    def _S(self, i: int):
        j = self.joints[i]
        a = ca.DM(j.axis)
        z = ca.DM.zeros(3)
        return (a, z) if j.kind == "P" else (z, a)

    def _inertia_times(self, i: int, v, w):
        if i in self._extra:
            h = ca.mtimes(self._inertia_matrix(i), ca.vertcat(v, w))
            return h[:3], h[3:]
        m, c, Ic = self._inertias[i]
        c = ca.DM(c)
        f = m * (v - ca.cross(c, w))
        n = ca.mtimes(ca.DM(Ic), w) + ca.cross(c, f)
        return f, n

    def _inertia_matrix(self, i: int):
        """6x6 spatial inertia of body ``i`` in its joint frame (Pinocchio ordering)."""
        m, c, Ic = self._inertias[i]
        C = np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])
        top = np.hstack([m * np.eye(3), -m * C])
        bot = np.hstack([m * C, Ic - m * C @ C])
        I6 = ca.DM(np.vstack([top, bot]))
        return I6 + self._extra[i] if i in self._extra else I6

    @staticmethod
    def _X_motion_inv(R, p):
        """6x6 matrix of ``liMi.actInv`` on motions (parent -> child)."""
        Rt = R.T
        top = ca.horzcat(Rt, -ca.mtimes(Rt, _skew(p)))
        bot = ca.horzcat(ca.DM.zeros(3, 3), Rt)
        return ca.vertcat(top, bot)

    # ------------------------------------------------------------------ algorithms
    def forward_kinematics(self, q):
        """World placements ``oMi`` of all joints as a list of ``(R, p)``."""
        out = [(ca.DM.eye(3), ca.DM.zeros(3))]
        for i in range(1, self.model.njoints):
            R, p = self._joint_transform(i, q)
            Ro, po = out[self.parents[i]]
            out.append((ca.mtimes(Ro, R), po + ca.mtimes(Ro, p)))
        return out

    def frame_position(self, q, frame: str | int):
        """World position of a Pinocchio frame's origin."""
        fid = self.model.getFrameId(frame) if isinstance(frame, str) else frame
        if fid >= self.model.nframes:
            raise ValueError(f"unknown frame {frame!r}")
        F = self.model.frames[fid]
        Ro, po = self.forward_kinematics(q)[F.parentJoint]
        return po + ca.mtimes(Ro, ca.DM(np.array(F.placement.translation)))

    def center_of_mass(self, q):
        """World centre of mass of the bodies attached to joints 1..n (as ``pin.centerOfMass``)."""
        oM = self.forward_kinematics(q)
        total = 0.0
        acc = 0
        for i in range(1, self.model.njoints):
            I6 = self._inertia_matrix(i)
            m, mC = I6[0, 0], I6[3:, :3]  # mass, m * skew(c)
            Ro, po = oM[i]
            acc = acc + m * po + ca.mtimes(Ro, ca.vertcat(mC[2, 1], mC[0, 2], mC[1, 0]))
            total = total + m
        return acc / total

    def rnea(self, q, v, a, fext=None):
        """Inverse dynamics ``tau = M(q) a + C(q, v) v + g(q)``.

        ``fext`` (optional) is a list of per-joint local spatial forces ``(f, n)`` acting on the
        bodies, like Pinocchio's ``fext`` argument.
        """
        nj = self.model.njoints
        vel = [(ca.DM.zeros(3), ca.DM.zeros(3))]
        acc = [(ca.DM(-self.gravity), ca.DM.zeros(3))]
        frc = [None] * nj
        X = [None] * nj
        for i in range(1, nj):
            R, p = self._joint_transform(i, q)
            X[i] = (R, p)
            j = self.joints[i]
            Sv, Sw = self._S(i)
            vp, wp = self._act_inv_motion(R, p, *vel[self.parents[i]])
            vi, wi = vp + Sv * v[j.idx_v], wp + Sw * v[j.idx_v]
            ap, awp = self._act_inv_motion(R, p, *acc[self.parents[i]])
            vJv, vJw = Sv * v[j.idx_v], Sw * v[j.idx_v]
            # a_i = X a_parent + S qdd + v_i x vJ
            ai = ap + Sv * a[j.idx_v] + ca.cross(wi, vJv) + ca.cross(vi, vJw)
            awi = awp + Sw * a[j.idx_v] + ca.cross(wi, vJw)
            vel.append((vi, wi))
            acc.append((ai, awi))
            hf, hn = self._inertia_times(i, vi, wi)
            ff, fn = self._inertia_times(i, ai, awi)
            # f_i = I a + v x* (I v)
            fi = ff + ca.cross(wi, hf)
            ni = fn + ca.cross(wi, hn) + ca.cross(vi, hf)
            if fext is not None and fext[i] is not None:
                fi, ni = fi - fext[i][0], ni - fext[i][1]
            frc[i] = [fi, ni]
        tau = [None] * self.nv
        for i in range(nj - 1, 0, -1):
            j = self.joints[i]
            Sv, Sw = self._S(i)
            fi, ni = frc[i]
            tau[j.idx_v] = ca.dot(Sv, fi) + ca.dot(Sw, ni)
            if self.armature[j.idx_v]:
                tau[j.idx_v] = tau[j.idx_v] + self.armature[j.idx_v] * a[j.idx_v]
            par = self.parents[i]
            if par > 0:
                fp, np_ = self._act_force(*X[i], fi, ni)
                frc[par][0] = frc[par][0] + fp
                frc[par][1] = frc[par][1] + np_
        return ca.vertcat(*tau)

    def nonlinear_effects(self, q, v):
        """Coriolis, centrifugal and gravity terms ``C(q, v) v + g(q)``."""
        return self.rnea(q, v, ca.DM.zeros(self.nv))

    def crba(self, q):
        """Joint-space mass matrix ``M(q)`` by the composite-rigid-body algorithm."""
        nj = self.model.njoints
        Xinv = [None] + [self._X_motion_inv(*self._joint_transform(i, q)) for i in range(1, nj)]
        Ic = [None] + [self._inertia_matrix(i) for i in range(1, nj)]
        for i in range(nj - 1, 0, -1):
            par = self.parents[i]
            if par > 0:
                Ic[par] = Ic[par] + ca.mtimes([Xinv[i].T, Ic[i], Xinv[i]])
        M = [[0] * self.nv for _ in range(self.nv)]
        for i in range(1, nj):
            Si = ca.vertcat(*self._S(i))
            F = ca.mtimes(Ic[i], Si)
            ii = self.joints[i].idx_v
            M[ii][ii] = ca.dot(Si, F) + self.armature[ii]
            k = i
            while self.parents[k] > 0:
                F = ca.mtimes(Xinv[k].T, F)
                k = self.parents[k]
                kk = self.joints[k].idx_v
                M[ii][kk] = M[kk][ii] = ca.dot(ca.vertcat(*self._S(k)), F)
        return ca.vertcat(*[ca.horzcat(*row) for row in M])

    def aba(self, q, v, tau):
        """Forward dynamics ``a = M(q)^-1 (tau - C(q, v) v - g(q))`` by the articulated-body algorithm."""
        nj = self.model.njoints
        Xinv, S, c, IA, pA, vel = [None] * nj, [None] * nj, [None] * nj, [None] * nj, [None] * nj, [None] * nj
        vel[0] = ca.DM.zeros(6)
        for i in range(1, nj):
            j = self.joints[i]
            Xinv[i] = self._X_motion_inv(*self._joint_transform(i, q))
            S[i] = ca.vertcat(*self._S(i))
            vJ = S[i] * v[j.idx_v]
            vi = ca.mtimes(Xinv[i], vel[self.parents[i]]) + vJ
            vel[i] = vi
            c[i] = _motion_cross(vi, vJ)
            IA[i] = self._inertia_matrix(i)
            pA[i] = _force_cross(vi, ca.mtimes(IA[i], vi))
        U, D, u = [None] * nj, [None] * nj, [None] * nj
        for i in range(nj - 1, 0, -1):
            j = self.joints[i]
            U[i] = ca.mtimes(IA[i], S[i])
            D[i] = ca.dot(S[i], U[i]) + self.armature[j.idx_v]
            u[i] = tau[j.idx_v] - ca.dot(S[i], pA[i])
            par = self.parents[i]
            if par > 0:
                Ia = IA[i] - ca.mtimes(U[i], U[i].T) / D[i]
                pa = pA[i] + ca.mtimes(Ia, c[i]) + U[i] * (u[i] / D[i])
                IA[par] = IA[par] + ca.mtimes([Xinv[i].T, Ia, Xinv[i]])
                pA[par] = pA[par] + ca.mtimes(Xinv[i].T, pa)
        acc = [None] * nj
        acc[0] = ca.vertcat(ca.DM(-self.gravity), ca.DM.zeros(3))
        qdd = [None] * self.nv
        for i in range(1, nj):
            j = self.joints[i]
            ap = ca.mtimes(Xinv[i], acc[self.parents[i]]) + c[i]
            qdd[j.idx_v] = (u[i] - ca.dot(U[i], ap)) / D[i]
            acc[i] = ap + S[i] * qdd[j.idx_v]
        return ca.vertcat(*qdd)


def _motion_cross(m1, m2):
    """Spatial motion cross product ``m1 x m2`` with ``[v; w]`` ordering."""
    v1, w1 = m1[:3], m1[3:]
    v2, w2 = m2[:3], m2[3:]
    return ca.vertcat(ca.cross(w1, v2) + ca.cross(v1, w2), ca.cross(w1, w2))


def _force_cross(m, f):
    """Spatial force cross product ``m x* f`` with ``[f; n]`` ordering."""
    v, w = m[:3], m[3:]
    fl, fn = f[:3], f[3:]
    return ca.vertcat(ca.cross(w, fl), ca.cross(w, fn) + ca.cross(v, fl))
