"""Jerk-limited, time-optimal joint trajectories with Ruckig (Community), sampled at the
controller's rate.

* :func:`joint_move`: point-to-point in joint space under per-joint velocity,
  acceleration and jerk limits, from and to given joint velocities (Community Ruckig has no
  intermediate waypoints, so a path through points is a chain of segments whose target
  velocity is the next segment's start velocity);
* :func:`line_move`: a straight TCP line. IK at knots every ``spacing`` metres (Newton
  steps from the previous knot, verified on the Pinocchio model), a cubic spline ``q(s)``
  through them over the arc length ``s``, and Ruckig on the single degree of freedom ``s``
  with limits ``v_s <= min_j v_j / max|q_j'(s)|`` (same for acceleration and jerk) and the
  Cartesian limits of the stroke. Then ``qd = q'(s) s_dot`` and
  ``qdd = q''(s) s_dot^2 + q'(s) s_ddot``; if the curvature term pushes a sample over a limit
  the stroke is retimed slower.

Durations are whole multiples of ``dt`` (Ruckig's discrete duration), so every segment
starts and ends on a controller tick.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from harvest.planning.errors import SingularityError, TrajectoryError
from harvest.planning.ik import IKSolver
from harvest.planning.verdicts import Blocker, Check
from harvest.robot import JointLimits
from harvest_core.transforms import Transform


@dataclass(frozen=True)
class Segment:
    """A sampled piece of trajectory: times [s] from the segment start, q [rad], qd [rad/s],
    qdd [rad/s^2], each (n, dof); the first and last samples are the segment's ends."""

    name: str
    kind: str
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tool_steps: np.ndarray | None = None
    """(n - 1,) bound [m] on how far any point of the cutter moves per step (lines only)"""
    line: object = None
    """for straight strokes: the :class:`LinePath` (ends and deviation from the line)"""

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def _ruckig_result_ok(result) -> bool:
    from ruckig import Result

    return result in (Result.Working, Result.Finished)


_OTG = threading.local()


def _otg(dof: int, dt: float):
    """A Ruckig instance and InputParameter for (dof, dt), made once per thread and reused:
    constructing them costs ~10 us, a noticeable share of a 1-DoF stroke's timing, and the
    planner times several segments per cut candidate. (Every field of the input is set on
    each use, so nothing carries over between calls.)"""
    from ruckig import InputParameter, Ruckig

    cache = getattr(_OTG, "cache", None)
    if cache is None:
        cache = _OTG.cache = {}
    key = (dof, dt)
    if key not in cache:
        cache[key] = (Ruckig(dof, dt), InputParameter(dof))
    return cache[key]


def _calculate(dof: int, dt: float, p0, p1, v0, v1, vmax, amax, jmax):
    from ruckig import DurationDiscretization, Trajectory

    otg, inp = _otg(dof, dt)
    inp.current_position = list(map(float, p0))
    inp.current_velocity = list(map(float, v0))
    inp.current_acceleration = [0.0] * dof
    inp.target_position = list(map(float, p1))
    inp.target_velocity = list(map(float, v1))
    inp.target_acceleration = [0.0] * dof
    inp.max_velocity = list(map(float, vmax))
    inp.max_acceleration = list(map(float, amax))
    inp.max_jerk = list(map(float, jmax))
    inp.duration_discretization = DurationDiscretization.Discrete
    traj = Trajectory(dof)
    result = otg.calculate(inp, traj)
    if not _ruckig_result_ok(result):
        raise TrajectoryError(f"Ruckig could not time the segment ({result}): check the limits and the "
                              "target velocity (it must be reachable)", cause=Check.TIMING)
    return traj


def _sample(traj, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Samples every ``dt`` (and at the end): t, q, qd, qdd. Evaluates Ruckig's seven-phase
    constant-jerk profiles with numpy (no per-sample Python call); falls back to
    ``Trajectory.at_time`` when a profile has a brake pre-phase."""
    n = int(round(traj.duration / dt))
    t = np.arange(n + 1) * dt
    t[-1] = traj.duration
    profiles = traj.profiles[0]
    if any(p.brake.duration > 0 for p in profiles):
        samples = np.array([traj.at_time(ti) for ti in t])  # (n + 1, 3, dof)
        return t, samples[:, 0], samples[:, 1], samples[:, 2]
    # All joints at once on flattened (dof * 7) phase tables (a loop over the joints cost
    # ~2x more: a dozen small numpy calls per joint): phase k of joint d at time t is the
    # number of phase starts <= t, less one; bit-identical to the per-joint evaluation.
    dof = len(profiles)
    durations = np.array([p.t for p in profiles])  # (dof, 7) phase durations
    starts = np.zeros((dof, 8))
    np.cumsum(durations, axis=1, out=starts[:, 1:])
    flat = np.empty((dof, n + 1), dtype=np.intp)
    for d in range(dof):
        flat[d] = starts[d].searchsorted(t, side="right")
    flat.clip(1, 7, out=flat)
    flat += np.arange(-1, 7 * dof - 1, 7)[:, None]  # phase k of joint d -> 7 d + k
    tau = np.minimum(t - starts[:, :7].ravel().take(flat), durations.ravel().take(flat))
    j = np.array([p.j for p in profiles]).ravel().take(flat)
    a = np.array([p.a for p in profiles])[:, :7].ravel().take(flat)
    v = np.array([p.v for p in profiles])[:, :7].ravel().take(flat)
    p = np.array([p.p for p in profiles])[:, :7].ravel().take(flat)
    q = p + tau * (v + tau * (a / 2 + tau * j / 6))
    qd = v + tau * (a + tau * j / 2)
    qdd = a + tau * j
    return t, q.T.copy(), qd.T.copy(), qdd.T.copy()


def joint_move(name: str, q0, q1, limits: JointLimits, dt: float = 0.002, v0=None, v1=None) -> Segment:
    """Time-optimal jerk-limited move q0 -> q1 [rad] starting at velocity v0 and ending at v1
    [rad/s] (default rest), sampled every ``dt`` [s]."""
    dof = len(q0)
    v0 = np.zeros(dof) if v0 is None else v0
    v1 = np.zeros(dof) if v1 is None else v1
    traj = _calculate(dof, dt, q0, q1, v0, v1, limits.velocity, limits.acceleration, limits.jerk)
    t, q, qd, qdd = _sample(traj, dt)
    return Segment(name, "joint", t, q, qd, qdd)


def move_duration(q0, q1, limits: JointLimits, dt: float = 0.002, v0=None) -> float:
    """Duration [s] of :func:`joint_move` ``q0 -> q1`` (from ``v0``, to rest) without sampling it."""
    dof = len(q0)
    v0 = np.zeros(dof) if v0 is None else v0
    return float(_calculate(dof, dt, q0, q1, v0, np.zeros(dof), limits.velocity, limits.acceleration,
                            limits.jerk).duration)


def hold(name: str, q, duration: float, dt: float = 0.002) -> Segment:
    """Stand still at ``q`` for ``duration`` [s] (rounded up to a tick)."""
    n = max(1, int(np.ceil(duration / dt - 1e-9)))
    t = np.arange(n + 1) * dt
    qs = np.repeat(np.asarray(q, float)[None], n + 1, axis=0)
    zeros = np.zeros_like(qs)
    return Segment(name, "hold", t, qs, zeros, zeros.copy())


class NaturalCubic:
    """Natural cubic spline through knots ``(s_k, q_k)`` (q: (n, dof)), C2, evaluated with
    numpy: ``spline(s, nu)`` gives the ``nu``-th derivative (0-2) at the points ``s``.
    (scipy's CubicSpline does the same; its set-up costs ~20x more for a handful of knots.)"""

    def __init__(self, s: np.ndarray, q: np.ndarray) -> None:
        s = np.asarray(s, float)
        q = np.asarray(q, float)
        n = len(s)
        h = np.diff(s)
        m = np.zeros_like(q)  # second derivatives at the knots (0 at the ends)
        if n > 2:
            A = np.zeros((n - 2, n - 2))
            idx = np.arange(n - 2)
            A[idx, idx] = 2.0 * (h[:-1] + h[1:])
            A[idx[1:], idx[:-1]] = h[1:-1]
            A[idx[:-1], idx[1:]] = h[1:-1]
            slope = np.diff(q, axis=0) / h[:, None]
            m[1:-1] = np.linalg.solve(A, 6.0 * np.diff(slope, axis=0))
        self.s, self.q, self.m, self.h = s, q, m, h

    def __call__(self, x, nu: int = 0) -> np.ndarray:
        x = np.asarray(x, float)
        scalar = x.ndim == 0
        x = np.atleast_1d(x)
        k = (self.s.searchsorted(x, side="right") - 1).clip(0, len(self.s) - 2)
        h = self.h[k][:, None]
        a = (self.s[k + 1][:, None] - x[:, None]) / h  # weight of the left knot
        b = 1.0 - a
        q0, q1, m0, m1 = self.q[k], self.q[k + 1], self.m[k], self.m[k + 1]
        if nu == 0:
            out = a * q0 + b * q1 + ((a**3 - a) * m0 + (b**3 - b) * m1) * h * h / 6.0
        elif nu == 1:
            out = (q1 - q0) / h + ((1 - 3 * a * a) * m0 + (3 * b * b - 1) * m1) * h / 6.0
        elif nu == 2:
            out = a * m0 + b * m1
        else:
            raise ValueError("derivative order must be 0, 1 or 2")
        return out[0] if scalar else out

    def all_derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q', q'') at the points ``x`` (1-D), the same values as ``self(x, 0..2)``: the knot
        interval and weights are found once (a stroke evaluates all three at every sample)."""
        x = np.asarray(x, float)
        k = (self.s.searchsorted(x, side="right") - 1).clip(0, len(self.s) - 2)
        h = self.h[k][:, None]
        a = (self.s[k + 1][:, None] - x[:, None]) / h
        b = 1.0 - a
        q0, q1, m0, m1 = self.q[k], self.q[k + 1], self.m[k], self.m[k + 1]
        q = a * q0 + b * q1 + ((a**3 - a) * m0 + (b**3 - b) * m1) * h * h / 6.0
        d1 = (q1 - q0) / h + ((1 - 3 * a * a) * m0 + (3 * b * b - 1) * m1) * h / 6.0
        d2 = a * m0 + b * m1
        return q, d1, d2


@dataclass(frozen=True)
class LinePath:
    """IK knots along a straight TCP line and the spline q(s) through them."""

    length: float
    s: np.ndarray
    q: np.ndarray
    spline: NaturalCubic
    """s [m] -> q [rad]"""
    X_start: np.ndarray
    X_end: np.ndarray
    deviation_m: float
    """largest distance of a cutter point from where the straight line puts it, measured
    on the Pinocchio model half-way between knots (where the spline strays most)"""

    def joint_velocity_at(self, s: float, s_dot: float) -> np.ndarray:
        return self.spline(s, 1) * s_dot


def line_path(X_start: Transform, X_end: Transform, q_start, solver: IKSolver, spacing: float = 0.005,
              max_joint_step_per_m: float = 20.0) -> LinePath:
    """IK along the straight line X_start -> X_end (same orientation, or slerp-free constant
    orientation when both match; rotations are interpolated linearly on the rotation vector)."""
    p0, p1 = X_start.translation, X_end.translation
    length = float(np.linalg.norm(p1 - p0))
    n = max(2, int(np.ceil(length / spacing)) + 1)
    s = np.linspace(0.0, length, n)
    # the strokes keep the orientation exactly (the poses are backed off copies): skip the
    # relative rotation (three Transform constructions) when the matrices are equal
    if np.array_equal(X_start.rotation, X_end.rotation):
        delta, constant = np.zeros(3), True
    else:
        delta = (X_start.inverse() @ X_end).as_rotvec()
        constant = float(np.linalg.norm(delta)) < 1e-12

    def pose(f: float) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = X_start.rotation if constant else X_start.rotation @ Transform.from_rotvec(delta * f).rotation
        M[:3, 3] = p0 + f * (p1 - p0)
        return M

    qs = [np.asarray(q_start, float)]
    for k in range(1, n):
        # seed with the previous step's increment: one or two Newton steps suffice
        guess = qs[-1] + (qs[-1] - qs[-2]) if k > 1 else qs[-1]
        q = solver.refine(pose(k / (n - 1)), guess, fallback_seed=qs[-1])
        if np.max(np.abs(q - qs[-1])) > max_joint_step_per_m * spacing:
            raise SingularityError(f"the straight stroke needs a joint jump of {np.max(np.abs(q - qs[-1])):.2f} rad "
                                   f"between knots {spacing * 1e3:.0f} mm apart: it passes near a singularity; "
                                   "choose another approach", blocker=Blocker.REACH, cause=Check.STROKE_JUMP)
        qs.append(q)
    q_arr = np.array(qs)
    spline = NaturalCubic(s, q_arr)
    robot = solver.robot
    r_tool = solver.tcp_offset_m + 0.1  # cutter and wrist-3 points from the TCP
    mids = spline((s[:-1] + s[1:]) / 2)
    dev = 0.0
    import pinocchio as pin

    model, data, fid = robot.model, robot.data, robot.tcp_frame_id
    for k in range(n - 1):
        target = pose((k + 0.5) / (n - 1))
        pin.forwardKinematics(model, data, mids[k])  # robot.fk_matrix without its input checks
        M = pin.updateFramePlacement(model, data, fid).homogeneous
        ang = np.arccos(np.clip((np.trace(target[:3, :3].T @ M[:3, :3]) - 1) / 2, -1, 1))
        dev = max(dev, float(np.linalg.norm(M[:3, 3] - target[:3, 3])) + r_tool * float(ang))
    return LinePath(length, s, q_arr, spline, X_start.as_matrix(), X_end.as_matrix(), dev)


def reversed_path(path: LinePath) -> LinePath:
    """The same straight line travelled the other way (no new IK): knots mirrored in s."""
    s = path.length - path.s[::-1]
    q = path.q[::-1].copy()
    return LinePath(path.length, s, q, NaturalCubic(s, q), path.X_end, path.X_start, path.deviation_m)


def line_move(name: str, path: LinePath, limits: JointLimits, dt: float = 0.002, v_max: float = 0.25,
              a_max: float = 2.0, j_max: float = 40.0, s_dot0: float = 0.0, s_dot1: float = 0.0) -> Segment:
    """Time the line with 1-DoF Ruckig on the arc length (see the module docstring).
    ``v_max`` [m/s], ``a_max`` [m/s^2], ``j_max`` [m/s^3]: Cartesian limits of the stroke;
    ``s_dot0``/``s_dot1`` [m/s]: speed along the line at the start and the end."""
    fine = np.linspace(0.0, path.length, max(4 * len(path.s), 8))
    dq_ds = np.abs(path.spline(fine, 1)).max(axis=0) + 1e-9
    vs = min(v_max, float(np.min(limits.velocity / dq_ds)))
    as_ = min(a_max, float(np.min(limits.acceleration / dq_ds)))
    js = min(j_max, float(np.min(limits.jerk / dq_ds)))
    if s_dot0 > vs or s_dot1 > vs:
        raise TrajectoryError(f"{name}: requested line speed {max(s_dot0, s_dot1):.3f} m/s exceeds {vs:.3f} m/s",
                              blocker=Blocker.JOINT_LIMIT, cause=Check.LIMIT)  # (over what the limits allow)
    for _attempt in range(6):
        traj = _calculate(1, dt, [0.0], [path.length], [s_dot0], [s_dot1], [vs], [as_], [js])
        t, s, sd, sdd = _sample(traj, dt)
        s, sd, sdd = s[:, 0].clip(0.0, path.length), sd[:, 0], sdd[:, 0]
        q, d1, d2 = path.spline.all_derivatives(s)
        qd = d1 * sd[:, None]
        qdd = d2 * (sd**2)[:, None] + d1 * sdd[:, None]
        over = max(float(np.max(np.abs(qd) / limits.velocity)), float(np.max(np.abs(qdd) / limits.acceleration)))
        if over <= 1.0:
            q[0], q[-1] = path.q[0], path.q[-1]
            # the line moves the cutter rigidly (constant orientation): every cutter point moves
            # by the TCP's step along the line plus twice the spline's deviation from it
            tool_steps = np.abs(np.diff(s)) + 2.0 * path.deviation_m
            return Segment(name, "line", t, q, qd, qdd, tool_steps, path)
        scale = 0.95 / over
        vs, as_, js = vs * scale, as_ * scale * scale, js * scale**3
        s_dot0, s_dot1 = min(s_dot0, vs), min(s_dot1, vs)
    raise TrajectoryError(f"{name}: could not time the straight stroke within the joint limits",
                          blocker=Blocker.JOINT_LIMIT, cause=Check.TIMING)
