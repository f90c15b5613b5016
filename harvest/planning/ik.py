"""Inverse kinematics for UR arms: closed-form candidates, Pinocchio polish and verification.

``IKSolver(robot).solve(X_B_K, seed)`` returns the joint vector that puts the TCP at
``X_B_K`` and lies closest to ``seed`` (weighted joint distance), so a plan never flips
branch when a nearby solution exists:

1. closed form (Hawkins, "Analytic inverse kinematics for the Universal Robots UR-5/UR-10
   arms", 2013) gives up to 8 branches for the flange pose ``X_B_T = X_B_K @ inv(X_T_K)``;
2. each joint of each branch is moved by a multiple of 2 pi to the value inside the limits
   nearest to the seed (branches that cannot be brought inside are dropped);
3. candidates are tried nearest-first: a few Newton steps on the Pinocchio model
   (``q += J^-1 log6(X_current^-1 X_target)``, damped near singularities) remove any residue,
   and the pose is verified on the Pinocchio model, so the model stays the truth;
4. optionally: a candidate too near a singularity, or in collision, is skipped.

Failures say why: :class:`OutOfReachError` (no branch exists), :class:`JointLimitError`,
:class:`SingularityError`, :class:`CollisionError`, :class:`IKConvergenceError`.

:func:`dls_ik` is plain Pinocchio damped least squares from a seed (the baseline).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from harvest.planning.errors import (
    CollisionError,
    IKConvergenceError,
    JointLimitError,
    OutOfReachError,
    SingularityError,
)
from harvest.planning.verdicts import Blocker
from harvest.robot import RobotModel
from harvest_core.errors import InputError
from harvest_core.transforms import Transform

TWO_PI = 2.0 * math.pi
UR_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


@dataclass(frozen=True)
class IKSolution:
    """A verified solution. ``q`` [rad]; errors measured on the Pinocchio model."""

    q: np.ndarray
    position_error_m: float
    rotation_error_rad: float
    distance_to_seed: float
    """weighted joint distance to the seed [rad]"""
    candidates: int
    """branches within the limits"""
    min_singular_value: float
    """smallest singular value of the TCP Jacobian (NaN when not computed)"""


def _norm(v: np.ndarray) -> float:
    """Euclidean norm of a vector, as np.linalg.norm computes it (sqrt of the dot product)."""
    return math.sqrt(float(v @ v))


def _as_matrix(target) -> np.ndarray:
    if isinstance(target, Transform):
        return target.as_matrix()
    m = np.asarray(target, dtype=float)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise InputError(f"IK target must be a Transform or a finite 4x4 matrix, got shape {m.shape}")
    return m


def ur_ik_flange(m: np.ndarray, d, a, theta6_if_singular: float = 0.0) -> np.ndarray:
    """All closed-form solutions (k, 6) [rad, in (-pi, pi]] for the flange pose ``m`` (4x4, X_B_T)
    of a UR-type arm with standard DH ``d``, ``a`` and twists (pi/2, 0, 0, pi/2, -pi/2, 0).

    At a wrist singularity (sin q5 = 0) q6 is free and set to ``theta6_if_singular``.
    Returns an empty array when the pose is out of reach.
    """
    d1, d4, d5, d6 = float(d[0]), float(d[3]), float(d[4]), float(d[5])
    a2, a3 = float(a[1]), float(a[2])
    r = m[:3, :3]
    px, py = m[0, 3], m[1, 3]
    p5x, p5y = px - d6 * r[0, 2], py - d6 * r[1, 2]
    rr = math.hypot(p5x, p5y)
    if rr < abs(d4) - 1e-12 or rr < 1e-12:
        return np.empty((0, 6))
    psi = math.atan2(p5y, p5x)
    phi = math.acos(max(-1.0, min(1.0, d4 / rr)))
    out = []
    # Scalar arithmetic throughout: the 4x4 products of the textbook derivation (T01^-1 m and
    # (T01^-1 m) T46^-1) are expanded to the six entries of T14 that are used; with numpy
    # each tiny product cost more in call overhead than in arithmetic (this runs for every
    # IK candidate of every cut pose).
    m00, m01, m02, m03 = float(m[0, 0]), float(m[0, 1]), float(m[0, 2]), float(m[0, 3])
    m10, m11, m12, m13 = float(m[1, 0]), float(m[1, 1]), float(m[1, 2]), float(m[1, 3])
    m20, m21, m22, m23 = float(m[2, 0]), float(m[2, 1]), float(m[2, 2]), float(m[2, 3])
    for t1 in (psi + phi + math.pi / 2, psi - phi + math.pi / 2):
        s1, c1 = math.sin(t1), math.cos(t1)
        c5 = (px * s1 - py * c1 - d4) / d6
        if abs(c5) > 1.0 + 1e-9:
            continue
        t5a = math.acos(max(-1.0, min(1.0, c5)))
        # rows 0 and 1 of A = T01^-1 m, with T01 = Rz(t1) Tz(d1) Rx(pi/2):
        # row 0 = c1 m[0] + s1 m[1], row 1 = m[2] - d1 e_3 (translation column only)
        a00, a01, a02, a03 = c1 * m00 + s1 * m10, c1 * m01 + s1 * m11, c1 * m02 + s1 * m12, c1 * m03 + s1 * m13
        a10, a11, a12, a13 = m20, m21, m22, m23 - d1
        for t5 in (t5a, -t5a) if t5a > 1e-12 else (t5a,):
            s5 = math.sin(t5)
            if abs(s5) < 1e-10:
                t6 = theta6_if_singular
            else:
                t6 = math.atan2((-m01 * s1 + m11 * c1) / s5, (m00 * s1 - m10 * c1) / s5)
            c5_, s6, c6 = math.cos(t5), math.sin(t6), math.cos(t6)
            # T46 = T45 T56 = Rz(t5) Tz(d5) Rx(-pi/2) Rz(t6) Tz(d6); its inverse B has columns
            # b0 = (c5 c6, -c5 s6, -s5, 0), b1 = (s5 c6, -s5 s6, c5, 0), b3 = (s6 d5, c6 d5, -d6, 1)
            b00, b10, b20 = c5_ * c6, -c5_ * s6, -s5
            b01, b11, b21 = s5 * c6, -s5 * s6, c5_
            b03, b13, b23 = s6 * d5, c6 * d5, -d6
            # T14 = A B (rows 0 and 1; columns 0, 1, 3)
            t14_00 = a00 * b00 + a01 * b10 + a02 * b20
            t14_10 = a10 * b00 + a11 * b10 + a12 * b20
            t14_01 = a00 * b01 + a01 * b11 + a02 * b21
            t14_11 = a10 * b01 + a11 * b11 + a12 * b21
            t14_03 = a00 * b03 + a01 * b13 + a02 * b23 + a03
            t14_13 = a10 * b03 + a11 * b13 + a12 * b23 + a13
            p13x = t14_03 - d4 * t14_01
            p13y = t14_13 - d4 * t14_11
            n13 = math.hypot(p13x, p13y)
            c3 = (n13 * n13 - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(c3) > 1.0 + 1e-9:
                continue
            t3a = math.acos(max(-1.0, min(1.0, c3)))
            for t3 in (t3a, -t3a) if t3a > 1e-12 else (t3a,):
                t2 = -math.atan2(p13y, -p13x) + math.asin(max(-1.0, min(1.0, a3 * math.sin(t3) / n13)))
                # T13 = Rz(t2) Tx(a2) Rz(t3) Tx(a3) (planar): rotation by t2 + t3
                t23 = t2 + t3
                c23, s23 = math.cos(t23), math.sin(t23)
                # R34 = R13^T R14 (first column gives t4)
                x34x = c23 * t14_00 + s23 * t14_10
                x34y = -s23 * t14_00 + c23 * t14_10
                t4 = math.atan2(x34y, x34x)
                out.append((t1, t2, t3, t4, t5, t6))
    if not out:
        return np.empty((0, 6))
    q = np.array(out)
    return np.arctan2(np.sin(q), np.cos(q))


def wrap_near(q: np.ndarray, seed: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shift every joint of ``q`` (k, n) by multiples of 2 pi to the value nearest ``seed``
    that lies in ``[lower, upper]``. Returns (shifted, ok) where ``ok[i]`` says row i fits."""
    # (ufuncs in place of np.round and np.where: the same values, less overhead per IK solve)
    w = q + TWO_PI * np.rint((seed - q) / TWO_PI)
    w -= TWO_PI * (w > upper)
    w += TWO_PI * (w < lower)
    ok = ((w >= lower - 1e-12) & (w <= upper + 1e-12)).all(axis=1)
    return w, ok


class IKSolver:
    """Closed-form + Pinocchio IK for one robot model (see the module docstring).

    ``weights`` weigh the joint distance to the seed (default: base and shoulder count
    double, since moving them moves the most mass and sweeps the most space).
    ``position_tol`` [m] and ``rotation_tol`` [rad] are what verification demands.
    ``min_singular_value``: skip candidates whose TCP Jacobian has a smaller singular value
    (0 = no check). ``is_free(q) -> bool``: optional collision test per candidate.
    """

    def __init__(self, robot: RobotModel, *, weights=None, position_tol: float = 1e-6,
                 rotation_tol: float = 1e-6, min_singular_value: float = 0.0,
                 is_free: Callable[[np.ndarray], bool] | None = None, newton_steps: int = 4) -> None:
        d, a, alpha = robot.dh
        if not np.allclose(alpha, UR_ALPHA, atol=1e-9) or abs(d[1]) > 0 or abs(d[2]) > 0:
            raise InputError(f"closed-form IK needs UR-type DH geometry; {robot.name} has alpha={alpha}")
        self.robot = robot
        self.d, self.a = d, a
        self.weights = np.asarray(weights if weights is not None else [2.0, 2.0, 1.0, 1.0, 1.0, 1.0], float)
        self.position_tol = position_tol
        self.rotation_tol = rotation_tol
        self.min_singular_value = min_singular_value
        self.is_free = is_free
        self.newton_steps = newton_steps
        lim = robot.joint_limits
        self.lower, self.upper = lim.lower, lim.upper
        self._X_K_T = robot.X_T_K.inverse().as_matrix()
        self.tcp_offset_m = float(np.linalg.norm(robot.X_T_K.translation))
        """distance [m] from the flange to the TCP"""
        # constants of the Newton steps, made once (np.eye per step showed in the profile)
        self._damping_solve = 1e-12 * np.eye(6)
        self._damping_refine = 1e-10 * np.eye(6)

    def candidates(self, target, seed) -> tuple[np.ndarray, np.ndarray, int]:
        """(solutions within limits sorted nearest-first (k, 6), their distances, branches found)."""
        return self._candidates(_as_matrix(target), seed)

    def _candidates(self, m: np.ndarray, seed) -> tuple[np.ndarray, np.ndarray, int]:
        """:meth:`candidates` for a checked 4x4 ``m`` (:meth:`solve` checked it already)."""
        seed = np.asarray(seed, dtype=float)
        if seed.shape != (6,) or not np.isfinite(seed).all():
            raise InputError(f"IK seed must be 6 finite joint values [rad], got {seed}")
        raw = ur_ik_flange(m @ self._X_K_T, self.d, self.a, theta6_if_singular=float(seed[5]))
        if len(raw) == 0:
            return raw, np.empty(0), 0
        q, ok = wrap_near(raw, seed, self.lower, self.upper)
        q = q[ok]
        dist = np.abs(q - seed) @ self.weights
        order = np.argsort(dist, kind="stable")
        return q[order], dist[order], len(raw)

    def solve(self, target, seed) -> IKSolution:
        """Solution nearest to ``seed`` for the TCP pose ``target`` (X_B_K, Transform or 4x4)."""
        import pinocchio as pin

        m = _as_matrix(target)
        qs, dists, found = self._candidates(m, seed)
        if found == 0:
            p = m[:3, 3]
            raise OutOfReachError(
                f"pose at [{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}] m (base frame) is out of reach of the "
                f"{self.robot.name}: move the robot closer or choose another approach", blocker=Blocker.REACH)
        if len(qs) == 0:
            raise JointLimitError(f"all {found} IK branches for this pose are outside the joint limits of the "
                                  f"{self.robot.name}: widen the limits or change the approach",
                                  blocker=Blocker.JOINT_LIMIT)
        model, data, fid = self.robot.model, self.robot.data, self.robot.tcp_frame_id
        target_se3 = pin.SE3(m[:3, :3].copy(), m[:3, 3].copy())
        reasons: list[str] = []
        for q, dist in zip(qs, dists):
            q = q.copy()
            for _ in range(self.newton_steps + 1):
                pin.forwardKinematics(model, data, q)
                current = pin.updateFramePlacement(model, data, fid)
                err = pin.log6(current.actInv(target_se3)).vector
                # (_norm: np.linalg.norm's formula for vectors without its dispatch overhead)
                if _norm(err[:3]) <= self.position_tol * 0.1 and _norm(err[3:]) <= self.rotation_tol * 0.1:
                    break
                J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
                q = q + np.linalg.solve(J.T @ J + self._damping_solve, J.T @ err)
            pos_err = _norm(current.translation - m[:3, 3])
            rot_err = _norm(err[3:])
            if pos_err > self.position_tol or rot_err > self.rotation_tol:
                reasons.append("polish did not converge")
                continue
            if not ((q >= self.lower).all() and (q <= self.upper).all()):
                reasons.append("joint limits")
                continue
            sigma = math.nan
            if self.min_singular_value > 0:
                J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
                sigma = float(np.linalg.svd(J, compute_uv=False)[-1])
                if sigma < self.min_singular_value:
                    reasons.append("singular")
                    continue
            if self.is_free is not None and not self.is_free(q):
                reasons.append("collision")
                continue
            return IKSolution(q, pos_err, rot_err, float(dist), len(qs), sigma)
        if reasons and all(r == "collision" for r in reasons):
            # (names no obstacle: the solver only knows that each solution collides)
            raise CollisionError(f"all {len(qs)} IK solutions collide with an obstacle or the arm itself: "
                                 "choose another approach or clear the scene")
        if reasons and all(r == "singular" for r in reasons):
            raise SingularityError(f"all {len(qs)} IK solutions are within a singular value of "
                                   f"{self.min_singular_value} of a singularity: choose another orientation",
                                   blocker=Blocker.REACH)
        # the first of the solutions' reasons that names a blocker: the joint limits, then (a
        # collision names no obstacle) nothing, then a singularity
        blocker = (Blocker.JOINT_LIMIT if "joint limits" in reasons else None if "collision" in reasons
                   else Blocker.REACH if "singular" in reasons else None)
        raise IKConvergenceError(f"no IK solution verified ({', '.join(sorted(set(reasons)))}); "
                                 "the pose may be at the edge of the workspace", blocker=blocker)

    def refine(self, target, q0, fallback_seed=None) -> np.ndarray:
        """Newton steps on the Pinocchio model from ``q0`` (a nearby solution, e.g. the previous
        point of a path) to ``target``; falls back to :meth:`solve` seeded with ``q0``.
        Verified to the solver's tolerances and the joint limits."""
        import pinocchio as pin

        m = _as_matrix(target)
        model, data, fid = self.robot.model, self.robot.data, self.robot.tcp_frame_id
        target_se3 = pin.SE3(m[:3, :3].copy(), m[:3, 3].copy())
        q = np.asarray(q0, dtype=float).copy()
        for _ in range(8):
            pin.forwardKinematics(model, data, q)
            current = pin.updateFramePlacement(model, data, fid)
            err = pin.log6(current.actInv(target_se3)).vector
            if _norm(current.translation - m[:3, 3]) <= self.position_tol and _norm(err[3:]) <= self.rotation_tol:
                if (q >= self.lower).all() and (q <= self.upper).all():
                    return q
                break
            J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
            q = q + np.linalg.solve(J.T @ J + self._damping_refine, J.T @ err)
        return self.solve(m, q0 if fallback_seed is None else fallback_seed).q


def dls_ik(robot: RobotModel, target, seed, *, position_tol: float = 1e-6, rotation_tol: float = 1e-6,
           max_iterations: int = 500, damping: float = 1e-6, step: float = 1.0) -> tuple[np.ndarray, bool, int]:
    """Plain Pinocchio damped least squares (the baseline): ``dq = J^T (J J^T + lambda I)^-1 e``
    with ``e = log6(X^-1 X_target)`` in the TCP frame, from ``seed``, clipped to the limits.
    Returns (q, converged, iterations)."""
    import pinocchio as pin

    m = _as_matrix(target)
    target_se3 = pin.SE3(m[:3, :3].copy(), m[:3, 3].copy())
    model, data, fid = robot.model, robot.data, robot.tcp_frame_id
    lim = robot.joint_limits
    q = np.asarray(seed, dtype=float).copy()
    eye = np.eye(6)
    for it in range(max_iterations):
        pin.forwardKinematics(model, data, q)
        current = pin.updateFramePlacement(model, data, fid)
        err = pin.log6(current.actInv(target_se3)).vector
        if np.linalg.norm(current.translation - m[:3, 3]) <= position_tol and np.linalg.norm(err[3:]) <= rotation_tol:
            return q, True, it
        J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
        dq = J.T @ np.linalg.solve(J @ J.T + damping * eye, err)
        q = np.clip(q + step * dq, lim.lower, lim.upper)
    return q, False, max_iterations
