"""``harvest plan``: plan a full cut cycle for node poses in the robot base frame."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Plan the cut cycle for one or more peduncle nodes given in the robot base frame B (metres):
cut pose (blade plane perpendicular to the peduncle, approach across it from the robot's
side), IK closest to the start joints, Ruckig jerk-limited trajectories (start -> pre-cut,
straight cut stroke, blade closing, straight retreat, drop) sampled at 500 Hz, and checks of
every sample against the joint limits and for collisions (stem, truss, floor, the arm itself).

Nodes: --node N P U D (12 numbers: x y z of N, then P, U, D), --nodes FILE (JSON or YAML: a
list of {N: [x, y, z], P: ..., U: ..., D: ...}, or one such mapping), or --synthetic K random
nodes in front of the robot. Prints the plan and writes it to --out (plan.json per node, and
with --plot joints_<i>.png and arm_<i>.png; --out must not exist or be empty, --overwrite
replaces earlier plans whole). Nothing is sent to a robot. Joints that look like radians and
node coordinates that look like millimetres are refused (--force accepts them).

Exit status: 0 every node planned, 2 bad input, 3 some nodes not planned.
"""


def register(sub) -> None:
    p = sub.add_parser("plan", help="plan a cut cycle (cut pose, IK, trajectories, checks) for node poses",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--node", nargs=12, type=float, metavar="V", help="N P U D as 12 numbers [m], base frame")
    src.add_argument("--nodes", metavar="FILE", help="JSON/YAML file of nodes in the base frame [m]")
    src.add_argument("--synthetic", type=int, metavar="K", help="plan K random nodes in reach (see --seed)")
    p.add_argument("--robot", default="ur5e", help="robot config (configs/robots/, default ur5e)")
    p.add_argument("--cutter", default="default", help="cutter config (configs/cutter/, default: default)")
    p.add_argument("--start", nargs=6, type=float, metavar="DEG", help="start joints [deg] (default: scan pose)")
    p.add_argument("--drop", nargs=6, type=float, metavar="DEG", help="drop joints [deg] (default: scan pose "
                   "turned 90 deg about the base)")
    p.add_argument("--speed", type=float, default=1.0, help="speed fraction of the joint limits, (0, 1] (default 1)")
    p.add_argument("--cut-distance-mm", type=float, default=15.0, help="cut point from N along the peduncle (15)")
    p.add_argument("--peduncle-mm", type=float, default=7.0, help="peduncle diameter for the margins (7)")
    p.add_argument("--stroke-mm", type=float, default=150.0,
                   help="length of the straight cut and retreat strokes (150; shorter for small arms such as the UR3e)")
    p.add_argument("--seed", type=int, default=0, help="seed for --synthetic (default 0)")
    p.add_argument("--out", default="plans", metavar="DIR", help="output folder (default ./plans)")
    p.add_argument("--plot", action="store_true", help="write joint plots and a 3D picture of the arm at the cut")
    p.add_argument("--overwrite", action="store_true", help="replace earlier plans in --out whole")
    p.add_argument("--force", action="store_true",
                   help="accept joints that look like radians or node coordinates that look like millimetres")
    p.set_defaults(func=run)


def _load_nodes(path: str) -> list[dict]:
    import json
    from pathlib import Path

    import yaml

    from harvest_core.errors import InputError

    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise InputError(f"cannot read node file {path}: {exc.strerror}") from exc
    try:
        data = json.loads(text) if path.endswith(".json") else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"node file {path} does not parse: {exc}") from exc
    if isinstance(data, dict) and "nodes" in data:
        data = data["nodes"]
    if isinstance(data, dict):
        data = [data]
    if not isinstance(data, list) or not all(isinstance(d, dict) for d in data):
        raise InputError(f"node file {path} must hold a list of {{N: [x, y, z], P: ..., U: ..., D: ...}} (metres, "
                         "base frame)")
    for i, d in enumerate(data):
        missing = [k for k in "NPUD" if k not in d]
        if missing:
            raise InputError(f"node {i} in {path} lacks {', '.join(missing)} (need N, P, U, D in metres)")
    return data


def run(args) -> int:

    import numpy as np

    from harvest.cell import FORCE_HINT, MAX_LENGTH_M
    from harvest.commands.common import OutputFolder, finish, joints_deg
    from harvest.planning.cut_geometry import NodeKeypoints
    from harvest.planning.cut_search import CutSettings
    from harvest.planning.plan import Planner, PlanSettings
    from harvest.planning.workspace import drop_configuration, scan_configuration, synthetic_node
    from harvest.robot import RobotModel
    from harvest_core.errors import InputError

    if not 0 < args.speed <= 1:
        raise InputError(f"--speed must be in (0, 1], got {args.speed}")
    if not 10 <= args.stroke_mm <= 500:
        raise InputError(f"--stroke-mm must be between 10 and 500 mm, got {args.stroke_mm}")
    robot = RobotModel.load(args.robot, cutter=args.cutter)
    settings = PlanSettings(speed_fraction=args.speed,
                            cut=CutSettings(cut_distance_m=args.cut_distance_mm / 1e3,
                                            peduncle_diameter_mm=args.peduncle_mm,
                                            approach_distance_m=args.stroke_mm / 1e3,
                                            retreat_distance_m=args.stroke_mm / 1e3))
    planner = Planner(robot, settings)
    q_start = joints_deg(args.start, "--start", args.force) if args.start else scan_configuration(robot)
    q_drop = joints_deg(args.drop, "--drop", args.force) if args.drop else drop_configuration(robot)
    if args.node:
        v = np.asarray(args.node).reshape(4, 3)
        nodes = [NodeKeypoints.from_points(*v)]
    elif args.nodes:
        nodes = [NodeKeypoints.from_points(d["N"], d["P"], d["U"], d["D"]) for d in _load_nodes(args.nodes)]
    else:
        if args.synthetic < 1:
            raise InputError("--synthetic needs at least 1 node")
        rng = np.random.default_rng(args.seed)
        nodes = [synthetic_node(rng, robot) for _ in range(args.synthetic)]
    for i, node in enumerate(nodes):
        far = max(float(np.max(np.abs(getattr(node, k)))) for k in "NPUD")
        if far > MAX_LENGTH_M and not args.force:
            raise InputError(f"node {i}: a coordinate of {far:g} m looks like millimetres (the nodes are in metres, "
                             f"base frame; a cell is a few metres across). {FORCE_HINT}")

    folder = OutputFolder(args.out, args.overwrite, ("plan_0.json",), "harvest plan")
    with folder as out:
        failed = _plan_all(args, planner, robot, nodes, q_start, q_drop, out)
    return finish(failed, len(nodes), "nodes")


def _plan_all(args, planner, robot, nodes, q_start, q_drop, out) -> list[tuple[str, str]]:
    import json

    import numpy as np

    from harvest_core.errors import PlanningError

    failures = []
    for i, node in enumerate(nodes):
        print(f"node {i}: N = {np.round(node.N, 4).tolist()} m (base frame)")
        try:
            plan = planner.plan(node, q_start, q_drop)
        except PlanningError as exc:
            failures.append((f"node {i}", f"{type(exc).__name__}: {exc}"))
            print(f"  no plan: {exc}")
            (out / f"plan_{i}.json").write_text(json.dumps({"node": node.to_dict(), "error": str(exc),
                                                           "reason": type(exc).__name__}, indent=2))
            continue
        _print_plan(plan)
        (out / f"plan_{i}.json").write_text(json.dumps(plan.to_dict(), indent=2))
        np.savez_compressed(out / f"trajectory_{i}.npz", t=plan.t, q=plan.q, qd=plan.qd, qdd=plan.qdd)
        written = [f"plan_{i}.json", f"trajectory_{i}.npz"]
        if args.plot:
            from harvest.planning.plotting import plot_arm, plot_joints

            plot_joints(plan, planner.limits, out / f"joints_{i}.png")
            plot_arm(robot, plan, out / f"arm_{i}.png")
            written += [f"joints_{i}.png", f"arm_{i}.png"]
        print(f"  wrote {', '.join(str(out / w) for w in written)}")
    print(f"{len(nodes) - len(failures)} of {len(nodes)} nodes planned")
    return failures


def _print_plan(plan) -> None:
    import numpy as np

    c = plan.cut_pose
    m = c.margins
    print(f"  cut at {c.cut_distance_m * 1e3:.1f} mm from N, approach rotated {c.rotation_deg:+.0f} deg about "
          f"the peduncle (score {c.score:.3f})")
    for name, X in (("pre-cut", c.pre_cut), ("cut", c.cut), ("retreat", c.retreat)):
        ur = X.as_ur_pose()
        print(f"  {name:8s} TCP [x y z rx ry rz] = [{', '.join(f'{v:.4f}' for v in ur)}]")
    print("  waypoints [deg]:")
    for name, q in plan.waypoints().items():
        print(f"    {name:8s} {np.array2string(np.degrees(q), precision=1, suppress_small=True)}")
    print("  segments: " + ", ".join(f"{s.name} {s.duration:.3f} s" for s in plan.segments)
          + f"  (total {plan.duration_s:.3f} s, through-speed {plan.through_speed_m_s:.3f} m/s)")
    print(f"  margins: lateral +-{m.lateral_mm:.1f} mm, depth +-{m.depth_mm:.1f} mm, along the peduncle "
          f"{m.along_peduncle_mm:.1f} mm, angle {m.angle_deg:.1f} deg, clearance {m.clearance_mm:.1f} mm")
    r = plan.report
    print(f"  checks: {r.samples} samples ok (max |v|/limit {r.max_velocity_ratio:.3f}, |a|/limit "
          f"{r.max_acceleration_ratio:.3f}), {r.collision_checks} collision queries, min clearance "
          f"{r.min_clearance_m * 1e3:.1f} mm ({r.closest_pair}); planned in {plan.timings_ms['total_ms']:.1f} ms")
