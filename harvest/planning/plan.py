"""A full cut cycle: cut pose, IK, Ruckig trajectories and the checks on every sample.

``Planner(robot).plan(node, q_start, q_drop)`` returns a :class:`CyclePlan` whose samples
(every ``dt`` = 2 ms) have all passed the limit and collision checks, or raises a
:class:`harvest_core.errors.PlanningError` subclass saying why not. Segments:

1. ``approach``   joint move start -> pre-cut, arriving with the cut stroke's start speed;
2. ``cut``        straight line pre-cut -> cut along the approach axis, ending at rest;
3. ``close``      stand still while the blades close (``close_time_s`` of the cutter);
4. ``retreat``    straight line cut -> retreat (back along the approach axis);
5. ``drop``       joint move retreat -> drop pose, starting with the retreat's end speed (with
   ``drop_window_m`` and the next configuration given, the drop pose may be moved within the
   crate's window where that makes the way on quicker: :meth:`Planner.drop_candidates`).

Passing through pre-cut and retreat with non-zero speed (``through_fraction`` of the
stroke speed; Community Ruckig has no waypoints, so this is the segment's target
velocity) saves the stops. Segments are built and checked in order; one that fails a check
with the through speed (Community Ruckig has no position limits, so a through-velocity can
overshoot) is rebuilt stopping there; if that fails too, the next-best cut pose is tried
(up to ``max_cut_candidates``; a cut with a short stroke is first tried again with the full
150 mm one, a via pose on its approach axis). The retreat is the cut stroke travelled
backwards (same IK knots, same swept volume).

The cuts are tried in the search's order, except that a cut whose straight joint-space line
from the start configuration to its pre-cut configuration crosses the plant (measured at
``screen_fractions`` of the way) is tried after the others: its approach most likely does too
(:mod:`harvest.planning.cut_order`). A longer-stroke variant whose line crosses it is not tried.

Cheap rejections come first: before the complete collision check of an approach (or of a
stopping drop move) a few samples are measured where a collision is likely (half-way, then
60-80 % of the way; where the previous attempt collided). A colliding sample fails the
complete check too, and it is only used where it leads to the same decision (past half-way,
with the first half then checked completely); free probes leave the complete check to
decide (``Planner.probe_joint_moves = False`` turns them off; the test compares both). A
plan that fails names the complete check's first collision: where a probe rejected its last
attempt, that check runs once, up to the probed sample (``CheckFailure.complete``).

Scene: the main stem as two cylinders from N, one along N->U and one along N->D (the stem
bends at every truss node, so one straight line through U and D would lie inside the stem's
angle, nearer the peduncle than the stem is), the truss as a sphere hanging below P, the
floor as a half-space (sizes in :class:`PlanSettings`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np

from harvest.planning.attempts import last_before_half, late_probes, longer_stroke_may_help, probe_sample, probes_near
from harvest.planning.checks import check_trajectory, require_ok, seam_violation, segment_collisions, segment_limits_ok
from harvest.planning.cut_geometry import NodeKeypoints
from harvest.planning.cut_order import CutOrder, line_crosses, stroke_variants
from harvest.planning.cut_search import CutPose, CutSettings
from harvest.planning.cutpose import _failure, iter_cut_poses
from harvest.planning.cycle_plan import CyclePlan, concatenate
from harvest.planning.errors import CollisionError, OutOfReachError, TrajectoryError
from harvest.planning.ik import IKSolver
from harvest.planning.trajectory import hold, joint_move, line_move, line_path, reversed_path
from harvest.planning.verdicts import Blocker, Check, CheckFailure, pair_blocker
from harvest.planning.workspace import SCAN_DEG, drop_candidates, drop_configuration, scan_configuration, synthetic_node
from harvest.robot import RobotModel
from harvest.robot.collision import CollisionChecker, set_obstacle_pose
from harvest.robot.obstacles import Cylinder, Floor, Sphere, _frame_z_to
from harvest_core.errors import InputError, PlanningError

# CyclePlan and concatenate live in harvest.planning.cycle_plan, the standard configurations and
# synthetic nodes in harvest.planning.workspace; they stay importable from here
__all__ = ["SCAN_DEG", "CyclePlan", "PlanSettings", "Planner", "concatenate", "drop_configuration",
           "scan_configuration", "synthetic_node"]


@dataclass(frozen=True)
class PlanSettings:
    speed_fraction: float = 1.0
    """joint velocity limits x f, acceleration x f^2, jerk x f^3"""
    dt: float = 0.002
    """controller period [s] (500 Hz RTDE)"""
    stroke_speed_m_s: float = 0.25
    stroke_accel_m_s2: float = 2.0
    stroke_jerk_m_s3: float = 40.0
    line_spacing_m: float = 0.02
    through_fraction: float = 1.0
    """speed through pre-cut and retreat as a fraction of the stroke speed (0: stop there)"""
    min_clearance_m: float = 0.003
    min_singular_value: float = 0.01
    """IK solutions whose TCP Jacobian has a smaller singular value count as singular"""
    stem_radius_m: float = 0.006
    stem_length_m: float = 0.6
    """both stem pieces together: each runs half of it from N (and the stem radius back past N,
    closing the kink)"""
    truss_radius_m: float = 0.06
    truss_drop_m: float = 0.09
    """truss centre below P [m] (0 radius: no truss)"""
    floor_z_m: float = -0.05
    drop_window_m: tuple = (0.0, 0.0, 0.0)
    """half-sizes [m] (x, y, z in B) of the box around the drop pose's TCP where the cutter may
    release the truss (the crate's opening less a margin for the truss): with the next scan
    configuration known (``plan(..., q_next=...)``), the drop configuration is the one inside
    it that makes retreat -> drop -> next scan quicker (:meth:`Planner.drop_candidates`);
    zeros: always the drop pose itself"""
    max_cut_candidates: int = 4
    """cut poses tried (best first; the nominal ones, then the wide search's) when the trajectory
    through one fails a check"""
    max_trajectory_attempts: int = 5
    """cycles built and checked per plan at most (cut poses and their longer strokes together)"""
    screen_fractions: tuple = (0.5, 0.6, 0.7)
    """where (fractions of the way) the straight joint-space line from the start to a cut's pre-cut
    pose is measured: a cut whose line crosses the plant there is tried after the others, and such
    a longer-stroke variant not at all (:mod:`harvest.planning.cut_order`). (): the search's order"""
    longer_stroke_candidates: int = 2
    """the first this many cut poses (in the search's order) are tried again with the full stroke
    when a joint move through the plant collided (a via pose on the approach axis)"""
    cut: CutSettings = field(default_factory=CutSettings)


class Planner:
    """Plans cut cycles for one robot with a cutter (not thread-safe)."""

    def __init__(self, robot: RobotModel, settings: PlanSettings | None = None) -> None:
        if robot.cutter is None:
            raise InputError("the planner needs a robot with a cutter: RobotModel.load(name, cutter='default')")
        self.robot = robot
        self.settings = s = settings or PlanSettings()
        self.limits = robot.joint_limits.scaled(s.speed_fraction)
        # per-robot constants, computed once (RobotModel builds joint_limits, dh and X_T_K
        # afresh on every access; per plan that was ~0.2 ms)
        self._position_limits = robot.joint_limits
        d, a, _ = robot.dh
        self._reach = abs(a[1]) + abs(a[2]) + abs(d[3]) + np.linalg.norm(robot.X_T_K.translation) + d[5]
        self._shoulder = np.array([0.0, 0.0, d[0]])
        self.solver = IKSolver(robot, min_singular_value=s.min_singular_value)
        self._drop_cache: dict = {}  # (drop_candidates: what the drop and next configurations fix)
        half = s.stem_length_m / 2 + s.stem_radius_m
        obstacles = [Cylinder((0.0, 0.0, -10.0), (0.0, 0.0, 1.0), s.stem_radius_m, half, "stem"),
                     Cylinder((0.0, 0.0, -11.0), (0.0, 0.0, 1.0), s.stem_radius_m, half, "stem_below"),
                     Floor(s.floor_z_m, "floor")]
        if s.truss_radius_m > 0:
            obstacles.append(Sphere((0.0, 0.0, -10.0), s.truss_radius_m, "truss"))
        self.checker = CollisionChecker(robot, tuple(obstacles), s.min_clearance_m)
        self.probe_joint_moves = True
        """probe where an approach or drop move likely collides before its complete check (a
        cheap rejection that leaves every decision as it was; False: the complete checks
        alone, for tests)"""

    def set_scene(self, node: NodeKeypoints) -> None:
        """Put the stem and truss obstacles where this node's plant is."""
        s = self.settings
        # each piece from the stem radius behind N (so the two overlap at the kink) out along
        # N->U or N->D
        centre = s.stem_length_m / 4 - s.stem_radius_m / 2
        for name, end in (("stem", node.U), ("stem_below", node.D)):
            v = end - node.N
            v = v / np.linalg.norm(v)
            set_obstacle_pose(self.checker, name, _frame_z_to(v), node.N + centre * v)
        if s.truss_radius_m > 0:
            set_obstacle_pose(self.checker, "truss", np.eye(3), node.P + np.array([0.0, 0.0, -s.truss_drop_m]))

    def plan(self, node: NodeKeypoints, q_start, q_drop, q_next=None) -> CyclePlan:
        """The cut cycle for ``node`` from ``q_start`` to the drop pose ``q_drop`` [rad]; with
        ``q_next`` (where the arm goes after the drop, e.g. the next scan configuration) and a
        ``drop_window_m``, it may drop elsewhere over the crate (:meth:`drop_candidates`)."""
        s = self.settings
        q_start = self.robot._check_q(q_start)
        q_drop = self.robot._check_q(q_drop)
        named = [("start", q_start), ("drop", q_drop)]
        if q_next is not None:
            q_next = self.robot._check_q(q_next)
            named.append(("next", q_next))
        for name, q in named:
            if not self._position_limits.within(q):
                raise InputError(f"{name} configuration {np.round(q, 3).tolist()} is outside the joint limits",
                                 blocker=Blocker.JOINT_LIMIT)
        timings = {}
        t0 = time.perf_counter()
        reach = self._reach
        dist = float(np.linalg.norm(node.N - self._shoulder)) if np.all(np.isfinite(node.N)) else np.inf
        if dist > reach:
            # (names no blocker: the candidates' counts decide, the reach only where nothing else blocks)
            raise OutOfReachError(f"node at {np.round(node.N, 3).tolist()} m is {dist:.2f} m from the shoulder, "
                                  f"beyond the {self.robot.name}'s reach with the cutter ({reach:.2f} m)",
                                  cause=Check.OUT_OF_REACH)
        self.set_scene(node)
        if not self.checker.is_free(q_start):
            d, pair = self.checker.min_distance(q_start)
            raise CollisionError(f"the start configuration is in collision ({pair}, {d * 1e3:.1f} mm)",
                                 blocker=pair_blocker(pair), cause=Check.START_COLLISION)
        tried: list = []
        last: CheckFailure | None = None  # the last cycle's failure
        cuts = iter_cut_poses(node, q_start, self.solver, self.checker, s.cut, tried)
        crosses = partial(self.screened_out, q_start)  # (cut -> its line crosses the plant)
        order = CutOrder(cuts, s.max_cut_candidates, crosses, timings)
        attempts = 0
        for rank, cut in order:
            plan = None
            variants = stroke_variants(cut, s.cut, self.solver, self.checker, crosses)
            for k, variant in enumerate(variants):
                if attempts >= s.max_trajectory_attempts or (k > 0 and (rank >= s.longer_stroke_candidates
                                                                        or not longer_stroke_may_help(last))):
                    break  # (the longer stroke helps a joint move that sweeps through the plant, not a stroke)
                attempts += 1
                try:
                    got = self._plan_through(node, variant, q_start, q_drop, timings, q_next)
                except PlanningError as exc:  # IK along a stroke (or the whole cycle's check): kept as it is
                    got = CheckFailure.of_error(exc)
                if isinstance(got, CyclePlan):
                    plan = got
                    break
                last = got
            if plan is None:
                if attempts >= s.max_trajectory_attempts:
                    break
                continue
            plan.timings_ms["candidates"], plan.timings_ms["screened"] = order.drawn, order.screened
            plan.timings_ms["total_ms"] = (time.perf_counter() - t0) * 1e3
            return plan
        if last is None:
            raise _failure(node, tried)
        err = last.complete().error()  # (the pair the complete check names, not a probe's)
        raise type(err)(f"{err} (after {'all' if order.exhausted else s.max_cut_candidates} feasible cut poses)",
                        blocker=err.blocker, cause=err.cause)

    def screened_out(self, q_start, cut: CutPose) -> bool:
        """Whether the straight joint-space line from ``q_start`` to the cut's pre-cut pose crosses
        the plant at ``screen_fractions`` of the way (:func:`line_crosses`): the cut is then tried
        after the others, and a longer-stroke variant not at all."""
        return line_crosses(self.checker, q_start, cut.q_pre_cut, self.settings.screen_fractions)

    def drop_candidates(self, q_retreat, q_drop, q_next) -> list:
        """Drop configurations to try, best first (:func:`harvest.planning.workspace.drop_candidates`)."""
        return drop_candidates(self.robot, self.solver, self.limits, self._position_limits,
                               self.settings.drop_window_m, q_retreat, q_drop, q_next, self.settings.dt,
                               self._drop_cache)

    def _plan_through(self, node, cut: CutPose, q_start, q_drop, timings, q_next=None) -> CyclePlan | CheckFailure:
        """Segments built and checked in order, each at most twice: first passing through its
        end point with the stroke's through speed, then (if that fails a check) stopping. The
        plan, or the failed check that ended it (:meth:`CheckFailure.error` is its planning error);
        raises what IK along a stroke or the whole cycle's check raises."""
        s, lim, checker = self.settings, self.limits, self.checker
        f = s.speed_fraction
        stroke = dict(v_max=s.stroke_speed_m_s * f, a_max=s.stroke_accel_m_s2 * f * f, j_max=s.stroke_jerk_m_s3 * f**3)
        t1 = time.perf_counter()
        pre_line = line_path(cut.pre_cut, cut.cut, cut.q_pre_cut, self.solver, s.line_spacing_m)
        if cut.retreat.almost_equal(cut.pre_cut, atol=1e-12):  # retreat = the cut stroke backwards
            ret_line = reversed_path(pre_line)
        else:
            ret_line = line_path(cut.cut, cut.retreat, cut.q_cut, self.solver, s.line_spacing_m)
        timings["line_ik_ms"] = timings.get("line_ik_ms", 0.0) + (time.perf_counter() - t1) * 1e3
        speeds = [s.through_fraction * s.stroke_speed_m_s * f, 0.0] if s.through_fraction > 0 else [0.0]
        stats = {"checks": 0, "where": -1.0}
        cleared: list = []  # (segment, its min clearance [m], closest pair) of each segment that passed
        swept_cache: dict = {}

        def probe(seg, k: int) -> CheckFailure | None:
            """The failure at sample ``k`` when it is closer than the clearance, else None."""
            stats["checks"] += checker.query_classes
            if failed := probe_sample(seg, checker, k):
                stats["where"] = k / max(len(seg.q) - 1, 1)
            return failed

        def accept(seg, from_end: bool = False, probes: tuple = (), late: tuple = ()) -> CheckFailure | None:
            """None when the segment passes every check, else the failure.

            ``probes``: sample indices measured first, a cheap rejection before the complete
            check: a sample closer than the clearance fails the complete check too
            (conservative advancement cannot certify past it). When they are free the complete
            check decides. ``late``: indices past half-way probed next; after a colliding one
            the first half is checked completely, so ``stats["where"]`` is on the same side of
            half-way as the complete check's (the caller decides by it)."""
            t_c = time.perf_counter()
            stats["where"] = -1.0  # (a limit failure has no place; a cached retreat leaves the last drop's)
            try:
                if not segment_limits_ok(seg, lim):
                    return CheckFailure(Check.LIMIT, f"{seg.name} breaks a joint limit", Blocker.JOINT_LIMIT,
                                        (seg.name,))
                for k in probes:
                    if failed := probe(seg, k):
                        return failed
                for k in late:
                    if failed := probe(seg, k):
                        head = segment_collisions(seg, checker, upto=last_before_half(len(seg.q)) + 1)
                        stats["checks"] += head.checks
                        if head.ok:
                            return failed  # (the first collision is past half-way, at or before sample k)
                        stats["where"] = head.where  # the complete check's first collision
                        return head.failure(seg.name)
                sc = segment_collisions(seg, checker, from_end, swept_cache)
                stats["where"] = sc.where
                stats["checks"] += sc.checks
                if not sc.ok:
                    return sc.failure(seg.name)
                cleared.append((seg, sc.min_clearance_m, sc.closest_pair))
                return None
            finally:
                timings["checks_ms"] = timings.get("checks_ms", 0.0) + (time.perf_counter() - t_c) * 1e3

        def build(fn, *a, **kw):
            """The segment, or None with the failure in stats when it cannot be timed (Ruckig
            cannot, or the limits do not allow the stroke's speed)."""
            t_b = time.perf_counter()
            try:
                return fn(*a, **kw)
            except TrajectoryError as exc:
                stats["where"] = -1.0
                stats["build_error"] = CheckFailure(Check(exc.cause) if exc.cause else Check.TIMING, str(exc),
                                                    Blocker(exc.blocker) if exc.blocker else None)
                return None
            finally:
                timings["trajectory_ms"] = timings.get("trajectory_ms", 0.0) + (time.perf_counter() - t_b) * 1e3

        # 1-2: approach and the cut stroke (through pre-cut at speed, else stopping there)
        reason: CheckFailure | None = None
        hit = None  # the configuration where the last approach tried collided
        for attempt, v in enumerate(speeds):
            v_pre = pre_line.joint_velocity_at(0.0, v)
            if np.any(np.abs(v_pre) > lim.velocity):
                reason = _THROUGH_SPEED
                continue
            approach = build(joint_move, "approach", q_start, cut.q_pre_cut, lim, s.dt, v1=v_pre)
            if approach is None:
                reason = stats["build_error"]
                continue
            # Cheap rejection first: approaches that collide mostly do so mid-way or later,
            # and the complete check walks up to the collision (~100-300 queries). With a
            # later attempt to come only where the collision is matters (before half-way: stop
            # trying): probe the last sample before half-way, then late ones. On the last
            # attempt any colliding sample decides: probe nearest (in joint space) to where the
            # previous approach collided (the same obstacle, most often), and the late ones.
            n_q = len(approach.q)
            late = late_probes(n_q) if self.probe_joint_moves else ()
            if n_q < 3 or not self.probe_joint_moves:
                probes = ()
            elif attempt < len(speeds) - 1:
                probes = (last_before_half(n_q),)
            else:  # (the last attempt: any colliding sample decides)
                probes = (probes_near(approach, hit) if hit is not None else (last_before_half(n_q),)) + late
                late = ()
            reason = accept(approach, probes=probes, late=late)
            if reason:
                k = int(round(stats["where"] * (n_q - 1)))  # the collision is at or just after sample k
                hit = approach.q[min(k + 1, n_q - 1)] if stats["where"] >= 0 else None
                if 0 <= stats["where"] < 0.5:
                    break  # the end speed barely changes the first half: stopping will not help
                continue
            cut_seg = build(line_move, "cut", pre_line, lim, s.dt, s_dot0=v, **stroke)
            reason = accept(cut_seg) if cut_seg is not None else stats["build_error"]
            if not reason:
                # entered at speed, the stroke's first samples can differ a little in velocity
                # from the approach's last: the arm checks finite differences (stopping at the
                # pre-cut pose, the next attempt, has no such seam)
                reason = seam_violation(approach, cut_seg, lim, s.dt)
            if not reason:
                through_in = v
                break
        if reason:
            return reason
        segments = [approach, cut_seg]
        close = self.robot.cutter.close_time_s
        if close > 0:
            hold_seg = hold("close", cut.q_cut, close, s.dt)
            reason = accept(hold_seg)
            if reason:
                return reason
            segments.append(hold_seg)
        # 4-5: retreat stroke and the move to the drop pose (through the retreat pose at speed),
        # to a drop configuration in the window first where that is quicker
        t_d = time.perf_counter()
        drops = self.drop_candidates(ret_line.q[-1], q_drop, q_next)
        timings["drop_ms"] = timings.get("drop_ms", 0.0) + (time.perf_counter() - t_d) * 1e3
        retreats: dict = {}  # through speed -> (the retreat stroke, its failure): the same for every drop
        for q_d in drops:
            hit = None  # the configuration where the last drop move tried collided
            for attempt, v in enumerate(speeds):
                v_ret = ret_line.joint_velocity_at(ret_line.length, v)
                if np.any(np.abs(v_ret) > lim.velocity):
                    reason = _THROUGH_SPEED
                    continue
                if v not in retreats:
                    retreat = build(line_move, "retreat", ret_line, lim, s.dt, s_dot1=v, **stroke)
                    retreats[v] = retreat, accept(retreat) if retreat is not None else stats["build_error"]
                retreat, reason = retreats[v]
                if reason:
                    continue
                drop = build(joint_move, "drop", ret_line.q[-1], q_d, lim, s.dt, v0=v_ret)
                if drop is None:
                    reason = stats["build_error"]
                    continue
                # as for the approach: on the last attempt any colliding sample decides, so probe
                # around where the previous drop move collided first
                last = attempt == len(speeds) - 1
                probes = probes_near(drop, hit) if last and hit is not None and self.probe_joint_moves else ()
                reason = accept(drop, probes=probes) or seam_violation(retreat, drop, lim, s.dt)
                if reason and stats["where"] >= 0:
                    hit = drop.q[min(int(round(stats["where"] * (len(drop.q) - 1))) + 1, len(drop.q) - 1)]
                if not reason or stats["where"] > 0.5:
                    break  # (a collision in the second half does not depend on the start speed)
            if not reason:
                break
        if reason:
            return reason
        segments += [retreat, drop]
        t, q, qd, qdd, _ = concatenate(segments)
        t_c = time.perf_counter()
        report = check_trajectory(t, q, qd, qdd, lim, None, s.dt)  # limits and continuity, all samples
        timings["checks_ms"] = timings.get("checks_ms", 0.0) + (time.perf_counter() - t_c) * 1e3
        # the plan's own clearance: of the segments it is made of (not of attempts it left, which
        # probes may have rejected before measuring them)
        _, clearance_m, pair = min(((g, d, p) for g, d, p in cleared if any(g is x for x in segments)),
                                   key=lambda c: c[1], default=(None, np.inf, ""))
        report = replace(report, collision_checks=stats["checks"], min_clearance_m=float(clearance_m),
                         closest_pair=pair)
        require_ok(report, "the cut cycle")
        return CyclePlan(node, cut, segments, t, q, qd, qdd, report, through_in, dict(timings))


_THROUGH_SPEED = CheckFailure(Check.LIMIT, "through speed over the joint limits", Blocker.JOINT_LIMIT)
"""the joint speeds a stroke's through speed needs at pre-cut or retreat exceed the limits"""
