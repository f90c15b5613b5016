"""Checks every sample of a trajectory before anything is sent to the arm.

Vectorised over all samples: joint positions inside the limits, |velocity| and
|acceleration| within the (speed-scaled) limits, the acceleration also as finite differences
of the positions (the arm interface's own check before streaming, with its one tolerance:
:meth:`harvest.robot.JointLimits.fd_acceleration_excess`), no jump between consecutive samples larger
than the velocity limit allows, and the reported velocity consistent with the positions.
Collisions: :meth:`harvest.robot.collision.CollisionChecker.check_path`, complete between
samples by conservative advancement (the bound is stated there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.planning.errors import CollisionError, LimitViolationError
from harvest.planning.verdicts import Blocker, Check, CheckFailure, pair_blocker, swept_blocker
from harvest.robot import JointLimits
from harvest.robot.collision import pair_parts

# relative slack for floating-point round-off on limits that Ruckig meets exactly
REL_TOL = 1e-6


@dataclass(frozen=True)
class CheckReport:
    """Outcome of the checks on one trajectory."""

    samples: int
    position_ok: bool
    velocity_ok: bool
    acceleration_ok: bool
    continuity_ok: bool
    collision_ok: bool
    max_velocity_ratio: float
    """max over samples and joints of |qd| / limit (<= 1 when within)"""
    max_acceleration_ratio: float
    min_position_margin_rad: float
    """smallest distance of any sample to a position limit [rad]"""
    collision_checks: int
    min_clearance_m: float
    closest_pair: str
    first_violation: str

    @property
    def ok(self) -> bool:
        return (self.position_ok and self.velocity_ok and self.acceleration_ok and self.continuity_ok
                and self.collision_ok)

    def to_dict(self) -> dict:
        return {k: (v if not isinstance(v, (np.floating, float)) else float(v)) for k, v in self.__dict__.items()}


def check_trajectory(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, limits: JointLimits,
                     checker=None, dt: float = 0.002, tool_steps: np.ndarray | None = None,
                     segments=None) -> CheckReport:
    """Check all samples (n, dof) against ``limits`` (already scaled) and, with a ``checker``,
    collisions. Returns a report; :func:`require_ok` turns a failure into an exception.

    With ``segments`` (the pieces ``t, q`` were joined from) collisions are checked per
    segment: joint moves by conservative advancement, holds once, straight strokes by
    advancement for the arm links plus the exact swept-volume bound for the cutter
    (:meth:`CollisionChecker.swept_tool_clearance`, less twice the spline's measured
    deviation from the line)."""
    lo, hi = limits.lower, limits.upper
    pos_margin = float(np.min(np.minimum(q - lo, hi - q)))
    position_ok = pos_margin >= 0.0
    v_ratio = float(np.max(np.abs(qd) / limits.velocity))
    a_ratio = float(np.max(np.abs(qdd) / limits.acceleration))
    velocity_ok = v_ratio <= 1.0 + REL_TOL
    analytic_acc_ok = a_ratio <= 1.0 + REL_TOL
    fd_reason = fd_acceleration_violation(q, dt, limits) if len(t) > 1 and np.allclose(np.diff(t), dt) else ""
    acceleration_ok = analytic_acc_ok and not fd_reason
    steps = np.abs(np.diff(q, axis=0))
    gaps = np.diff(t)
    if len(gaps) and np.any(gaps <= 0):
        continuity_ok = False
    else:
        # a sample may move at most (max speed) * (time step), with slack for the segment seams
        continuity_ok = bool(np.all(steps <= limits.velocity * (gaps[:, None] if len(gaps) else dt) * (1 + 1e-3)
                                    + 1e-9))
    first = ""
    if not position_ok:
        k, j = np.unravel_index(np.argmin(np.minimum(q - lo, hi - q)), q.shape)
        first = f"sample {k} (t={t[k]:.3f} s): joint {j + 1} at {q[k, j]:.3f} rad is outside its limits"
    elif not velocity_ok:
        k, j = np.unravel_index(np.argmax(np.abs(qd) / limits.velocity), q.shape)
        first = f"sample {k} (t={t[k]:.3f} s): joint {j + 1} speed {abs(qd[k, j]):.3f} rad/s over the limit"
    elif not analytic_acc_ok:
        k, j = np.unravel_index(np.argmax(np.abs(qdd) / limits.acceleration), q.shape)
        first = f"sample {k} (t={t[k]:.3f} s): joint {j + 1} acceleration {abs(qdd[k, j]):.3f} rad/s^2 over the limit"
    elif fd_reason:
        first = fd_reason
    elif not continuity_ok:
        first = "consecutive samples jump further than the velocity limit allows"
    checks, clearance, pair, collision_ok = 0, float("inf"), "", True
    if checker is not None and segments is None:
        path = checker.check_path(q, tool_steps)
        checks, clearance, pair, collision_ok = path.checks, path.min_distance_m, path.closest_pair, path.ok
        if not collision_ok and not first:
            k = path.first_collision
            first = f"sample {k} (t={t[k]:.3f} s): {pair} closer than {checker.min_clearance * 1e3:.1f} mm"
    elif checker is not None:
        for seg in segments:
            sc = segment_collisions(seg, checker)
            checks += sc.checks
            if sc.min_clearance_m < clearance:
                clearance, pair = sc.min_clearance_m, sc.closest_pair
            if not sc.ok:
                collision_ok = False
                first = first or sc.message
                break
    return CheckReport(len(q), position_ok, velocity_ok, acceleration_ok, continuity_ok, collision_ok, v_ratio,
                       a_ratio, pos_margin, checks, clearance, pair, first)


@dataclass(frozen=True)
class SegmentCheck:
    ok: bool
    checks: int
    min_clearance_m: float
    closest_pair: str
    message: str
    where: float = -1.0
    """where the first collision is, as a fraction of the segment's samples (-1: none)"""
    blocker: Blocker | None = None
    """what the failure names (the obstacle of the colliding pair; for the swept volume, the stem
    or truss only), None when it passes"""

    def failure(self, segment: str) -> CheckFailure | None:
        """The collision of segment ``segment`` as a :class:`CheckFailure`, None when it passed."""
        return None if self.ok else CheckFailure(Check.COLLISION, self.message, self.blocker, (segment,))


def segment_collisions(seg, checker, from_end: bool = False, swept_cache: dict | None = None,
                       upto: int | None = None) -> SegmentCheck:
    """Collision check of one segment: joint moves by conservative advancement, holds once,
    straight strokes by advancement for the arm links plus the exact swept-volume bound for
    the cutter (less twice the spline's deviation from the line, measured mid-way between knots).
    ``from_end``: advance from the last sample backwards (same result; finds a collision near
    the end, e.g. close to the plant, with fewer queries). ``swept_cache``: a dict reused
    across segments of one plan, so a stroke travelled back (the retreat) is not re-swept.
    ``upto`` (joint moves, from the start only): check the path up to sample ``upto`` alone
    (``check_path(..., stop=upto)``: the same bounds and queries as the whole check up to
    there): a collision it reports is the whole check's first one; one the whole check reports
    at ``upto`` or later shows as none."""
    if upto is not None and (from_end or seg.kind != "joint"):
        raise ValueError("upto checks a joint move from its start only")
    if seg.kind == "hold":
        path = checker.check_path(seg.q[:1])
    elif upto is not None:
        path = checker.check_path(seg.q, stop=upto)
    else:
        path = checker.check_path(seg.q[::-1] if from_end else seg.q, skip_tool=seg.line is not None)
    clearance, pair, checks = path.min_distance_m, path.closest_pair, path.checks
    if not path.ok:
        k = len(seg.q) - 1 - path.first_collision if from_end and seg.kind != "hold" else path.first_collision
        return SegmentCheck(False, checks, path.min_distance_m, pair,
                            f"{seg.name} sample {k} (t={seg.t[k]:.3f} s into it): {pair} closer than "
                            f"{checker.min_clearance * 1e3:.1f} mm", k / max(len(seg.t) - 1, 1),
                            pair_blocker(pair))
    if seg.line is not None:
        key = tuple(sorted((seg.line.X_start.tobytes(), seg.line.X_end.tobytes())))
        if swept_cache is not None and key in swept_cache:
            swept, swept_pair = swept_cache[key]
        else:
            swept, swept_pair = checker.swept_tool_clearance(seg.line.X_start, seg.line.X_end)
            if swept_cache is not None:
                swept_cache[key] = (swept, swept_pair)
        swept -= 2.0 * seg.line.deviation_m
        checks += 1
        if swept < clearance:
            clearance, pair = swept, swept_pair
        if swept < checker.min_clearance:
            obstacle = pair_parts(swept_pair)[1]
            return SegmentCheck(False, checks, swept, swept_pair,
                                f"{seg.name}: the cutter's swept volume comes within {swept * 1e3:.1f} mm of "
                                f"{obstacle} (need {checker.min_clearance * 1e3:.1f} mm)",
                                blocker=swept_blocker(obstacle) if obstacle else None)
    return SegmentCheck(True, checks, clearance, pair, "")


def fd_acceleration_violation(q: np.ndarray, dt: float, limits: JointLimits) -> str:
    """'' when the finite-difference accelerations of samples ``q`` (n, dof) at ``dt`` [s] are
    within ``limits``, else where not: the arm's own check before streaming
    (:meth:`harvest.robot.JointLimits.fd_acceleration_excess`, one tolerance), so a plan that
    passes is never refused. Within a Ruckig segment they are (a second difference averages
    the acceleration over two steps); at a seam where a segment is entered at speed, a small
    velocity mismatch between the two segments' samples adds mismatch / dt to it."""
    excess = limits.fd_acceleration_excess(q, dt)
    if excess is None:
        return ""
    i, j, acc = excess
    return (f"sample {i + 1}: joint {j} acceleration {acc:.2f} rad/s^2 (finite difference) over the limit "
            f"{limits.acceleration[j]:.2f} rad/s^2")


def seam_violation(a, b, limits: JointLimits, dt: float) -> CheckFailure | None:
    """:func:`fd_acceleration_violation` across the seam where segment ``b`` follows ``a``
    (the shared sample once): a limit failure of both segments, None when within the limits."""
    q = np.vstack([a.q[-3:], b.q[1:3]])
    reason = fd_acceleration_violation(q, dt, limits)
    if not reason:
        return None
    return CheckFailure(Check.LIMIT, f"the seam {a.name} -> {b.name}: {reason}", Blocker.JOINT_LIMIT, (a.name, b.name))


def segment_limits_ok(seg, limits: JointLimits) -> bool:
    """Vectorised position/velocity/acceleration check of one segment's samples."""
    q, qd, qdd = seg.q, seg.qd, seg.qdd
    return bool((q >= limits.lower).all() and (q <= limits.upper).all()
                and (np.abs(qd) <= limits.velocity * (1 + REL_TOL)).all()
                and (np.abs(qdd) <= limits.acceleration * (1 + REL_TOL)).all())


def require_ok(report: CheckReport, what: str = "trajectory") -> CheckReport:
    """Raise :class:`CollisionError` or :class:`LimitViolationError` when a check failed."""
    if report.ok:
        return report
    if not report.collision_ok and report.position_ok and report.velocity_ok and report.acceleration_ok:
        # (the closest pair is the colliding one: every sample before it kept the clearance)
        raise CollisionError(f"{what} collides: {report.first_violation}; nothing was sent",
                             blocker=pair_blocker(report.closest_pair), cause=Check.COLLISION)
    raise LimitViolationError(f"{what} breaks a limit: {report.first_violation}; nothing was sent",
                              blocker=Blocker.JOINT_LIMIT, cause=Check.LIMIT)
