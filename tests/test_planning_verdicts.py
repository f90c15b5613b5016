"""The typed facts of planning failures, set where they are produced: the cut candidates' records,
the cycle's failed checks, the planning errors' blocker and cause (no simulator needed)."""

from __future__ import annotations

import json
import pickle
from types import SimpleNamespace

import numpy as np
import pytest

from harvest.planning.attempts import longer_stroke_may_help
from harvest.planning.checks import require_ok, seam_violation, segment_collisions
from harvest.planning.cut_geometry import NodeKeypoints
from harvest.planning.cutpose import generate_cut_pose, iter_cut_poses
from harvest.planning.errors import (
    CollisionError,
    IKConvergenceError,
    JointLimitError,
    LimitViolationError,
    OutOfReachError,
    SingularityError,
    TrajectoryError,
)
from harvest.planning.plan import Planner, PlanSettings
from harvest.planning.trajectory import joint_move, line_move, line_path
from harvest.planning.verdicts import (
    Blocker,
    Check,
    CheckFailure,
    CutCandidate,
    PlanFailure,
    failure_of,
    obstacle_blocker,
    swept_blocker,
)
from harvest.planning.workspace import drop_configuration, scan_configuration
from harvest.robot import RobotModel
from harvest.robot.collision import CollisionChecker, pair_parts
from harvest.robot.obstacles import Floor, Sphere
from harvest_core.errors import InputError


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("ur5e", cutter="default")


@pytest.fixture(scope="module")
def planner(robot):
    return Planner(robot)


def _node(N=(0.1, -0.6, 0.35), ped=(1.0, 0.0, 0.0), length=0.04):
    N = np.asarray(N, float)
    ped = np.asarray(ped, float) / np.linalg.norm(ped)
    return NodeKeypoints.from_points(N, N + length * ped, N + [0, 0, 0.04], N - [0, 0, 0.04])


def _sharp():
    """A peduncle 20 deg from the stem below, 12 mm long: the stem is in the blade plane everywhere."""
    N = np.array([0.0, -0.62, 0.30])
    ped = np.array([np.sin(np.radians(20)), 0.0, -np.cos(np.radians(20))])
    return NodeKeypoints.from_points(N, N + 0.012 * ped, N + [0, 0, 0.045], N - [0, 0, 0.045])


@pytest.mark.parametrize("candidate, blocker", [
    (CutCandidate(0, "", Check.CUTTER_COLLISION, "CollisionError", obstacle="stem"), Blocker.STEM),
    (CutCandidate(0, "", Check.ARM_COLLISION, "CollisionError", obstacle="stem_below"), Blocker.STEM),
    (CutCandidate(0, "", Check.STROKE_COLLISION, "CollisionError", obstacle="truss"), Blocker.TRUSS),
    (CutCandidate(0, "", Check.ARM_COLLISION, "CollisionError", obstacle="floor"), Blocker.REACH),
    (CutCandidate(0, "", Check.ARM_COLLISION, "CollisionError", obstacle="shoulder"), Blocker.JOINT_LIMIT),
    (CutCandidate(0, "", Check.SCREENED, "CollisionError", obstacle="neighbour_truss", count=5), Blocker.NEIGHBOUR),
    (CutCandidate(0, "", Check.BLADE_PLANE, "CollisionError", obstacle="stem_below"), Blocker.STEM),
    (CutCandidate(0, "", Check.NO_IK, "OutOfReachError"), Blocker.REACH),
    (CutCandidate(0, "", Check.NO_IK, "IKConvergenceError"), Blocker.REACH),
    (CutCandidate(0, "", Check.STROKE_JUMP, "SingularityError"), Blocker.REACH),
    (CutCandidate(0, "", Check.STROKE_IK, "JointLimitError"), Blocker.JOINT_LIMIT),
    (CutCandidate(0, "", Check.NO_STROKE), None),
    (CutCandidate(0, "", Check.FEASIBLE, score=1.2), None),
])
def test_a_candidates_blocker_follows_from_its_facts(candidate, blocker):
    assert candidate.blocker == blocker
    assert candidate.to_list()[2] == (blocker.value if blocker is not None else None)


def test_names_and_pairs():
    assert pair_parts("cutter_body-stem_below") == ("cutter_body", "stem_below") and pair_parts("") == ("", "")
    assert obstacle_blocker("true_truss") == Blocker.TRUSS and obstacle_blocker("neighbour_stem") == Blocker.NEIGHBOUR
    assert swept_blocker("truss") == Blocker.TRUSS and swept_blocker("floor") is None


def test_an_obstacle_name_with_a_dash_is_refused(robot):
    with pytest.raises(InputError, match="'-'"):
        CollisionChecker(robot, (Floor(-0.05, "the-floor"),), 0.003)


def test_the_cut_search_records_its_facts(robot, planner):
    """Blade-plane crossings name the stem, IK failures their error class, collisions the obstacle
    hit; the no-cut error carries the blocker and its cause."""
    q0 = scan_configuration(robot)
    node = _sharp()
    planner.set_scene(node)
    tried: list = []
    assert list(iter_cut_poses(node, q0, planner.solver, planner.checker, planner.settings.cut, tried)) == []
    crossings = [c for c in tried if c.check == Check.BLADE_PLANE]
    assert crossings and all(c.blocker == Blocker.STEM and c.error == "CollisionError" for c in crossings)
    assert {c.obstacle for c in crossings if not c.wide} == {"stem_below"}
    with pytest.raises(CollisionError) as e:
        generate_cut_pose(node, q0, planner.solver, planner.checker, planner.settings.cut)
    assert (e.value.cause, e.value.blocker) == (Check.NO_CUT_COLLISION, Blocker.STEM)
    # far away, nothing in the way: every candidate out of reach
    bare = Planner(robot, PlanSettings(stem_radius_m=0.0005, stem_length_m=0.002, truss_radius_m=0.0, floor_z_m=-0.6))
    far = _node((0.84, -0.84, 0.3))
    bare.set_scene(far)
    tried = []
    with pytest.raises(OutOfReachError) as e:
        generate_cut_pose(far, q0, bare.solver, bare.checker, bare.settings.cut)
    assert (e.value.cause, e.value.blocker) == (Check.NO_CUT_REACH, Blocker.REACH)
    list(iter_cut_poses(far, q0, bare.solver, bare.checker, bare.settings.cut, tried))
    assert tried and all(c.check == Check.NO_IK and c.error == "OutOfReachError" for c in tried)
    # a big truss: the cutter alone hits it
    truss = Planner(robot, PlanSettings(truss_radius_m=0.1, truss_drop_m=0.05))
    node = NodeKeypoints.from_points([0.243, -0.613, 0.418], [0.28, -0.6, 0.44], [0.243, -0.613, 0.458],
                                     [0.243, -0.613, 0.378])
    truss.set_scene(node)
    tried = []
    list(iter_cut_poses(node, q0, truss.solver, truss.checker, truss.settings.cut, tried))
    hits = [c for c in tried if c.check in (Check.CUTTER_COLLISION, Check.SCREENED) and c.obstacle == "truss"]
    assert hits and all(c.blocker == Blocker.TRUSS and "truss" in c.text for c in hits)


def test_the_cycles_failed_checks_make_typed_errors(robot):
    """Each kind of failed check gives its exception class, the sentence around its text, and its
    blocker and cause as attributes; the full stroke is retried after a joint move's failure only."""
    cases = [(CheckFailure(Check.TIMING, "Ruckig could not time the segment (x)"), TrajectoryError,
              "the cut cycle cannot be timed: Ruckig could not time the segment (x)"),
             (CheckFailure(Check.LIMIT, "drop breaks a joint limit", Blocker.JOINT_LIMIT, ("drop",)),
              LimitViolationError, "the cut cycle breaks a limit: drop breaks a joint limit; nothing was sent"),
             (CheckFailure(Check.COLLISION, "cut: swept", Blocker.STEM, ("cut",)), CollisionError,
              "the cut cycle collides: cut: swept; nothing was sent")]
    for failure, cls, message in cases:
        exc = failure.error()
        assert type(exc) is cls and str(exc) == message
        assert (exc.blocker, exc.cause) == (failure.blocker, failure.check)
    assert longer_stroke_may_help(cases[1][0]) and not longer_stroke_may_help(cases[2][0])
    assert not longer_stroke_may_help(cases[0][0]) and not longer_stroke_may_help(None)
    # IK along a stroke: re-raised as it is; no solution within reach or a joint jump may be helped
    unreached = OutOfReachError("pose out of reach", blocker=Blocker.REACH)
    assert CheckFailure.of_error(unreached).error() is unreached and longer_stroke_may_help(CheckFailure.of_error(unreached))
    jump = SingularityError("a joint jump", blocker=Blocker.REACH, cause=Check.STROKE_JUMP)
    assert longer_stroke_may_help(CheckFailure.of_error(jump))
    assert not longer_stroke_may_help(CheckFailure.of_error(SingularityError("singular", blocker=Blocker.REACH)))
    assert not longer_stroke_may_help(CheckFailure.of_error(IKConvergenceError("no IK verified")))
    # a seam entered at the wrong speed: a limit of both segments
    lim = robot.joint_limits
    q0 = scan_configuration(robot)
    v = np.full(6, 0.8)
    a = joint_move("approach", q0, q0 + 0.3, lim, 0.002, v1=v)
    b = joint_move("cut", a.q[-1], a.q[-1] + 0.6, lim, 0.002, v0=v * 0.9)
    seam = seam_violation(a, b, lim, 0.002)
    assert (seam.check, seam.blocker, seam.segments) == (Check.LIMIT, Blocker.JOINT_LIMIT, ("approach", "cut"))
    assert longer_stroke_may_help(seam)


def test_segment_collisions_and_the_whole_check_name_the_obstacle(robot):
    s = joint_move("m", scan_configuration(robot), scan_configuration(robot) + 0.5, robot.joint_limits, 0.002)
    X = robot.fk(s.q[len(s.q) // 2])
    checker = CollisionChecker(robot, (Sphere(tuple(X.translation), 0.03, "truss"),), 0.003)
    sc = segment_collisions(s, checker)
    assert not sc.ok and sc.blocker == Blocker.TRUSS and "truss" in sc.message
    from harvest.planning.checks import check_trajectory

    report = check_trajectory(s.t, s.q, s.qd, s.qdd, robot.joint_limits, checker)
    with pytest.raises(CollisionError) as e:
        require_ok(report)
    assert (e.value.blocker, e.value.cause) == (Blocker.TRUSS, Check.COLLISION)
    fast = check_trajectory(s.t, s.q, s.qd * 2, s.qdd, robot.joint_limits)
    with pytest.raises(LimitViolationError) as e:
        require_ok(fast)
    assert (e.value.blocker, e.value.cause) == (Blocker.JOINT_LIMIT, Check.LIMIT)


def test_trajectory_and_ik_errors_carry_their_blocker(robot, planner):
    cut = next(iter_cut_poses(_node(), scan_configuration(robot), planner.solver, None, planner.settings.cut))
    path = line_path(cut.pre_cut, cut.cut, cut.q_pre_cut, planner.solver, 0.02)
    with pytest.raises(TrajectoryError) as e:
        line_move("cut", path, robot.joint_limits, 0.002, s_dot0=5.0)
    assert (e.value.cause, e.value.blocker) == (Check.LIMIT, Blocker.JOINT_LIMIT)
    from harvest_core.transforms import Transform

    with pytest.raises(OutOfReachError) as e:
        planner.solver.solve(Transform(np.eye(3), [2.0, 0.0, 0.0]), scan_configuration(robot))
    assert e.value.blocker == Blocker.REACH
    cfg = robot.config
    tight = RobotModel.from_config(cfg.model_copy(update={"limits": cfg.limits.model_copy(update={
        "position_lower_deg": [-10.0] * 6, "position_upper_deg": [10.0] * 6})}), robot.cutter)
    from harvest.planning.ik import IKSolver

    with pytest.raises(JointLimitError) as e:
        IKSolver(tight).solve(Transform(np.eye(3), [0.3, -0.4, 0.3]), np.zeros(6))
    assert e.value.blocker == Blocker.JOINT_LIMIT


def test_the_planners_own_errors(robot):
    q0, q1 = scan_configuration(robot), drop_configuration(robot)
    node = _node()
    with pytest.raises(CollisionError) as e:  # the upper arm below the floor
        Planner(robot, PlanSettings(floor_z_m=0.1)).plan(node, q0, q1)
    assert (e.value.cause, e.value.blocker) == (Check.START_COLLISION, Blocker.REACH) and "floor" in str(e.value)
    with pytest.raises(OutOfReachError) as e:  # beyond the reach sphere: names no blocker (the candidates decide)
        Planner(robot).plan(_node((1.5, -1.5, 0.3)), q0, q1)
    assert (e.value.cause, e.value.blocker) == (Check.OUT_OF_REACH, None)
    with pytest.raises(InputError) as e:
        Planner(robot).plan(node, q0 + 7.0, q1)
    assert e.value.blocker == Blocker.JOINT_LIMIT
    # the trajectory's own position limits narrower than the IK's: the approach leaves them
    from dataclasses import replace

    narrow = Planner(robot)
    w = np.radians([360.0, 40.0, 40.0, 40.0, 40.0, 40.0])
    narrow.limits = replace(robot.joint_limits, lower=np.maximum(robot.joint_limits.lower, q0 - w),
                            upper=np.minimum(robot.joint_limits.upper, q0 + w))
    from harvest.planning.workspace import synthetic_node

    with pytest.raises(LimitViolationError) as e:
        narrow.plan(synthetic_node(np.random.default_rng(500), robot), q0, q1)
    assert (e.value.cause, e.value.blocker) == (Check.LIMIT, Blocker.JOINT_LIMIT)
    assert str(e.value).startswith("the cut cycle breaks a limit: ") and "(after 4 feasible cut poses)" in str(e.value)


def test_failures_survive_pickling_and_the_log(robot, planner):
    exc = pickle.loads(pickle.dumps(CollisionError("x", blocker=Blocker.STEM, cause=Check.COLLISION)))
    assert (str(exc), exc.blocker, exc.cause) == ("x", Blocker.STEM, Check.COLLISION)
    f = failure_of(exc)
    assert f == PlanFailure(Blocker.STEM, Check.COLLISION, "CollisionError") and not f.candidates_decide
    assert PlanFailure.from_dict(json.loads(json.dumps(f.to_dict()))) == f
    assert PlanFailure.from_dict(None) is None  # a log from before: nothing typed
    assert failure_of(OutOfReachError("far")).candidates_decide
    plan = planner.plan(_node(), scan_configuration(robot), drop_configuration(robot))
    tried = json.loads(json.dumps(plan.to_dict()))["cut_pose"]["tried"]
    assert tried and all(len(t) == 3 for t in tried)
    assert [t[2] for t in tried] == [c.blocker.value if c.blocker else None for c in plan.cut_pose.tried]


def test_a_plan_attempt_keeps_the_errors_facts(robot):
    from harvest.cycle.outcomes import Outcome
    from harvest.cycle.retries import plan_on

    q0, q1 = scan_configuration(robot), drop_configuration(robot)
    node = _sharp()
    view = SimpleNamespace(points_B={k: getattr(node, k) for k in ("N", "P", "U", "D")})
    attempt = plan_on(Planner(robot), view, [(q0, "")], q1)
    assert attempt.outcome == Outcome.COLLISION and attempt.plan is None
    assert attempt.failure == PlanFailure(Blocker.STEM, Check.NO_CUT_COLLISION, "CollisionError")
