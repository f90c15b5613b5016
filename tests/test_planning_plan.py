"""Full cut cycles: structure, limits on every sample (property test over random nodes),
bad inputs, and the ``harvest plan`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harvest.cli import main
from harvest.planning.cut_geometry import NodeKeypoints
from harvest.planning.errors import NodeGeometryError, OutOfReachError
from harvest.planning.plan import Planner
from harvest.planning.workspace import drop_configuration, scan_configuration, synthetic_node
from harvest.robot import RobotModel
from harvest_core.errors import InputError, PlanningError

NODE = dict(N=[0.1, -0.6, 0.35], P=[0.14, -0.6, 0.35], U=[0.1, -0.6, 0.39], D=[0.1, -0.6, 0.31])


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("ur5e", cutter="default")


@pytest.fixture(scope="module")
def planner(robot):
    return Planner(robot)


def test_cycle_structure(planner, robot):
    node = NodeKeypoints.from_points(**NODE)
    q0, q1 = scan_configuration(robot), drop_configuration(robot)
    plan = planner.plan(node, q0, q1)
    assert [s.name for s in plan.segments] == ["approach", "cut", "close", "retreat", "drop"]
    np.testing.assert_allclose(plan.q[0], q0)
    np.testing.assert_allclose(plan.q[-1], q1, atol=1e-9)
    assert plan.duration_s == pytest.approx(sum(s.duration for s in plan.segments))
    np.testing.assert_allclose(np.diff(plan.t), 0.002, atol=1e-9)
    # the arm stands still at the cut while the blades close, at the cut pose
    close = plan.segments[2]
    assert robot.fk(close.q[0]).distance_to(plan.cut_pose.cut)[0] < 1e-6
    np.testing.assert_allclose(close.qd, 0)
    assert plan.report.ok and plan.report.collision_checks > 0
    json.dumps(plan.to_dict())  # serialisable


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10_000), speed=st.sampled_from([1.0, 0.5]))
def test_every_sample_within_limits(robot, seed, speed):
    """Property: for random nodes, a plan either fails with a reason or every sample of it is
    within the position, velocity and acceleration limits (checked here independently)."""
    from harvest.planning.plan import PlanSettings

    planner = Planner(robot, PlanSettings(speed_fraction=speed))
    node = synthetic_node(np.random.default_rng(seed), robot)
    try:
        plan = planner.plan(node, scan_configuration(robot), drop_configuration(robot))
    except PlanningError as exc:
        assert str(exc)
        return
    lim = robot.joint_limits.scaled(speed)
    assert np.all(plan.q >= lim.lower) and np.all(plan.q <= lim.upper)
    assert np.all(np.abs(plan.qd) <= lim.velocity * (1 + 1e-6))
    assert np.all(np.abs(plan.qdd) <= lim.acceleration * (1 + 1e-6))
    # positions and velocities agree (no jumps between segments)
    fd = np.diff(plan.q, axis=0) / 0.002
    assert np.all(np.abs(fd) <= lim.velocity * 1.001 + 1e-9)
    assert plan.report.min_clearance_m >= planner.checker.min_clearance


def _same_plans(fast, plain, robot, seed: int, nodes: int, failure, q_next=None, same_queries: bool = True) -> list:
    """Plan random nodes with both planners and assert they agree: the same cut rotation,
    through speed, joint samples and reported clearance, or the same ``failure(exc)``. Returns
    the (fast, plain) pairs of plans. ``same_queries=False``: the checks query other
    configurations (another motion bound), so the clearance they measured may differ; both
    still clear the minimum."""
    rng = np.random.default_rng(seed)
    q0, q1 = scan_configuration(robot), drop_configuration(robot)
    plans = []
    for _ in range(nodes):
        node = synthetic_node(rng, robot)
        outcomes = []
        for planner in (fast, plain):
            try:
                outcomes.append(planner.plan(node, q0, q1, q_next))
            except PlanningError as exc:
                outcomes.append(failure(exc))
        a, b = outcomes
        if isinstance(a, (str, tuple)) or isinstance(b, (str, tuple)):
            assert a == b
            continue
        assert (a.cut_pose.rotation_deg, a.through_speed_m_s) == (b.cut_pose.rotation_deg, b.through_speed_m_s)
        np.testing.assert_array_equal(a.q, b.q)
        if same_queries:
            assert (a.report.min_clearance_m, a.report.closest_pair) == (b.report.min_clearance_m, b.report.closest_pair)
        assert min(a.report.min_clearance_m, b.report.min_clearance_m) >= fast.checker.min_clearance
        plans.append((a, b))
    return plans


def _named(exc) -> tuple:
    """A planning error as the diagnosis reads it: its class, its sentence and its blocker."""
    return type(exc).__name__, str(exc), exc.blocker


def test_approach_probes_change_no_decision(robot, monkeypatch):
    """The cheap rejection (probing approach and drop moves before their complete check) gives the same plans
    and the same failures as the complete checks alone: the same error, sentence and blocker (a plan that
    fails names the complete check's first collision, not a probe's pair). Over random nodes; these include
    nodes where approaches collide and later cut poses or the stopping approach are used, and approaches
    whose late probe collided with the first collision before half-way and after."""
    import harvest.planning.plan as plan_module

    heads = []  # (ok,) of each first-half check after a late probe collided

    def segment_collisions(seg, checker, *args, upto=None, **kwargs):
        got = real(seg, checker, *args, upto=upto, **kwargs)
        if upto is not None:
            heads.append(got.ok)
        return got

    real = plan_module.segment_collisions
    monkeypatch.setattr(plan_module, "segment_collisions", segment_collisions)
    # (without the screen, which orders most colliding approaches after the free ones: the
    # probes' fallbacks are exercised more often, on the same nodes)
    settings = plan_module.PlanSettings(screen_fractions=())
    fast, plain = Planner(robot, settings), Planner(robot, settings)
    plain.probe_joint_moves = False
    plans = _same_plans(fast, plain, robot, seed=6, nodes=120, failure=_named)
    retried = sum(p.timings_ms["candidates"] > 1 or p.through_speed_m_s == 0 for _, p in plans)
    assert retried >= 3  # the fallbacks the probes shortcut were exercised
    assert True in heads and False in heads  # both outcomes of the first-half check (seed 6: nodes 62, 78)


def test_screen_orders_the_cuts_and_saves_trajectories(robot):
    """The screen (a cut whose straight joint-space line to its pre-cut pose crosses the plant is
    tried after the others, PlanSettings.screen_fractions) plans at least as many random nodes as
    the search's order alone, building and checking fewer cycles; where it put the first cut back,
    that cut's line does cross the plant at one of the fractions, and every plan clears the
    obstacles as before."""
    from harvest.planning.cutpose import iter_cut_poses
    from harvest.planning.plan import PlanSettings

    def counting(planner):
        calls = []
        real = planner._plan_through

        def wrapped(*args, **kwargs):
            calls.append(args[1])
            return real(*args, **kwargs)

        planner._plan_through = wrapped
        return calls

    screened, plain = Planner(robot), Planner(robot, PlanSettings(screen_fractions=()))
    built = {id(p): counting(p) for p in (screened, plain)}
    rng = np.random.default_rng(0)
    q0, q1 = scan_configuration(robot), drop_configuration(robot)
    planned = {id(p): 0 for p in (screened, plain)}
    put_back = 0
    for _ in range(150):
        node = synthetic_node(rng, robot)
        for planner in (screened, plain):
            try:
                plan = planner.plan(node, q0, q1)
            except PlanningError:
                continue
            planned[id(planner)] += 1
            assert plan.report.ok and plan.report.min_clearance_m >= planner.checker.min_clearance
            if planner is screened and plan.timings_ms["screened"] > 0:
                planner.set_scene(node)
                first = next(iter_cut_poses(node, q0, planner.solver, planner.checker, planner.settings.cut))
                if first.rotation_deg != plan.cut_pose.rotation_deg or first.cut_distance_m != plan.cut_pose.cut_distance_m:
                    put_back += 1
                    line = [q0 + f * (first.q_pre_cut - q0) for f in planner.settings.screen_fractions]
                    assert min(planner.checker.min_distance(q)[0] for q in line) < planner.checker.min_clearance
    assert planned[id(screened)] >= planned[id(plain)]
    assert put_back >= 5  # (seed 0: 15)
    assert len(built[id(screened)]) < 0.92 * len(built[id(plain)])  # (seed 0: 159 against 182)


def test_approach_probes_change_no_decision_with_a_drop_window_and_the_way_on(robot):
    """As above with the sim cell's drop window and a next configuration: several drop candidates per
    node, the retreat built once per through speed and reused across them (the cache), and a limit
    failure of a later drop after a collision of an earlier one."""
    from harvest.planning.plan import PlanSettings

    settings = PlanSettings(drop_window_m=(0.1, 0.1, 0.05))
    fast, plain = Planner(robot, settings), Planner(robot, settings)
    plain.probe_joint_moves = False
    q_next = scan_configuration(robot) + np.radians([-40.0, 10.0, -15.0, 30.0, 0.0, 45.0])
    plans = _same_plans(fast, plain, robot, seed=6, nodes=60, failure=_named,
                        q_next=q_next)
    assert len(plans) >= 30 and any(not np.allclose(f.q[-1], drop_configuration(robot)) for f, _ in plans)


def test_configuration_motion_bound_changes_no_plan(robot):
    """The configuration-dependent motion bound (fewer collision queries) gives the same plans
    and the same failures as the constant bound: both are complete, so the checks decide alike."""
    fast, plain = Planner(robot), Planner(robot)
    plain.checker.configuration_bound = False
    plans = _same_plans(fast, plain, robot, seed=11, nodes=100,
                        failure=lambda exc: (type(exc).__name__, str(exc).split(":")[0]), same_queries=False)
    assert sum(f.report.collision_checks for f, _ in plans) < 0.85 * sum(p.report.collision_checks for _, p in plans)


def test_drop_window_drops_inside_it_where_the_way_on_is_quicker(robot):
    """With a drop window and the next configuration given, the cycle ends inside the window
    (around the drop pose's TCP), every sample still checked, and drop plus the move on to the
    next configuration take less time over random nodes than through the drop pose itself;
    without ``q_next`` (or with a zero window) it ends at the drop pose."""
    from harvest.planning.plan import PlanSettings
    from harvest.planning.trajectory import move_duration

    half = np.array([0.1, 0.1, 0.05])
    fixed, windowed = Planner(robot), Planner(robot, PlanSettings(drop_window_m=tuple(half)))
    q0, q_drop = scan_configuration(robot), drop_configuration(robot)
    centre = robot.fk(q_drop).translation
    q_next = q0 + np.radians([-40.0, 10.0, -15.0, 30.0, 0.0, 45.0])
    rng = np.random.default_rng(5)
    way_fixed, way_window, moved = [], [], 0
    for _ in range(12):
        node = synthetic_node(rng, robot)
        try:
            a = fixed.plan(node, q0, q_drop, q_next)
        except PlanningError:
            continue
        b = windowed.plan(node, q0, q_drop, q_next)
        assert b.report.ok
        assert np.all(np.abs(robot.fk(b.q[-1]).translation - centre) <= half + 1e-6)
        moved += not np.allclose(b.q[-1], q_drop)
        np.testing.assert_allclose(a.q[-1], q_drop, atol=1e-9)  # no window: the drop pose
        np.testing.assert_allclose(windowed.plan(node, q0, q_drop).q[-1], q_drop, atol=1e-9)  # no q_next
        lim = robot.joint_limits
        way_fixed.append(a.segments[-1].duration + move_duration(a.q[-1], q_next, lim))
        way_window.append(b.segments[-1].duration + move_duration(b.q[-1], q_next, lim))
    assert len(way_fixed) >= 6 and moved >= len(way_fixed) // 2
    assert np.mean(way_window) < np.mean(way_fixed) - 0.05


def test_bad_inputs_give_reasons_not_poses(planner, robot):
    q0, q1 = scan_configuration(robot), drop_configuration(robot)
    far = NodeKeypoints.from_points([1.5, -1.5, 0.3], [1.54, -1.5, 0.3], [1.5, -1.5, 0.34], [1.5, -1.5, 0.26])
    with pytest.raises(OutOfReachError, match="reach"):
        planner.plan(far, q0, q1)
    flat = NodeKeypoints.from_points(NODE["N"], NODE["N"], NODE["U"], NODE["D"])
    with pytest.raises(NodeGeometryError):
        planner.plan(flat, q0, q1)
    with pytest.raises(InputError, match="joint limits"):
        planner.plan(NodeKeypoints.from_points(**NODE), q0 + 7.0, q1)


def test_cli_plan_writes_plan_and_plots(tmp_path, capsys):
    args = ["plan", "--node", *map(str, NODE["N"] + NODE["P"] + NODE["U"] + NODE["D"]), "--out", str(tmp_path),
            "--plot"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "margins: lateral +-6.5 mm" in out and "segments:" in out
    doc = json.loads((tmp_path / "plan_0.json").read_text())
    assert doc["checks"]["collision_ok"] and doc["segments"][0]["name"] == "approach"
    for name in ("joints_0.png", "arm_0.png", "trajectory_0.npz"):
        assert (tmp_path / name).stat().st_size > 1000


def test_cli_bad_node_is_a_reason(tmp_path, capsys):
    bad = tmp_path / "nodes.yaml"
    bad.write_text("- {N: [0.1, -0.6, 0.35], P: [0.1, -0.6, 0.35], U: [0.1, -0.6, 0.39], D: [0.1, -0.6, 0.31]}\n")
    assert main(["plan", "--nodes", str(bad), "--out", str(tmp_path / "plans")]) == 3
    assert "no plan: P lies" in capsys.readouterr().out
    assert json.loads((tmp_path / "plans" / "plan_0.json").read_text())["reason"] == "NodeGeometryError"
    missing = tmp_path / "m.json"
    missing.write_text(json.dumps([{"N": [0, 0, 0]}]))
    assert main(["plan", "--nodes", str(missing), "--out", str(tmp_path / "other")]) == 2
