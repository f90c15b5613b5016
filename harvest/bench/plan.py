"""Full cut-cycle planning: cut pose + IK + Ruckig trajectories + checks, per node.

Draws N synthetic nodes in reach (``harvest.planning.plan.synthetic_node``: in front of the
robot, vertical-ish stem, peduncle 35-70 mm at 95-135 deg from N->U, truss below P) and
plans the whole cycle from the scan configuration to the drop configuration at full speed
(or --speed), the drop moved within ``--drop-window-mm`` on the way back to the scan
configuration as in the simulated cell (``Planner.drop_candidates``): the time per node (wall
clock, one core), the cycle's motion time, and the checks. Every sample of every plan is
re-checked here, independently, against the joint limits (position, velocity, acceleration).

Baseline, measured in the same run on the first M successful plans: collision checking of
every 500 Hz sample with the same coal geometry (the naive complete-at-the-samples method)
instead of conservative advancement; the ratio says how much the stated bound saves, and
any collision the dense check finds where ours passed would be counted (must be 0).

``--rows N`` (with ``--preset``) also plans the TRUE nodes of N simulated rows (greenhouse
seeds SEED.., the trolley stops of ``bench harvest``): sharp stem-peduncle angles, long
peduncles under a truss, bent stems, where the nominal cut-pose search finds nothing and the
wide one (tilted blade, longer cuts, the whole approach circle) runs; their CPU times are
given per search (nominal / wide) beside the synthetic nodes'.

Done when (issue 18): planning takes <= 20 ms CPU time p99 on a quiet machine (the wall
clock on a shared one is given too); the motion time is reported; no sample violates a limit.
"""

from __future__ import annotations

import time

import numpy as np

HELP = "cut-cycle planning time, motion time and limit checks over synthetic nodes"


def add_arguments(p) -> None:
    p.add_argument("--robot", default="ur5e", help="robot config name (default ur5e)")
    p.add_argument("--cutter", default="default", help="cutter config name (default: default)")
    p.add_argument("-n", "--n", type=int, default=1000, help="number of nodes (default 1000)")
    p.add_argument("--speed", type=float, default=1.0, help="speed fraction (default 1: full speed)")
    p.add_argument("--drop-window-mm", type=float, nargs=3, default=[100.0, 100.0, 50.0], metavar=("X", "Y", "Z"),
                   help="half-sizes of the crate window the drop may move within, on the way back to the scan "
                        "configuration (default 100 100 50, the simulated cell's; 0 0 0: always the drop pose)")
    p.add_argument("--baseline-n", type=int, default=30, help="plans re-checked densely for the baseline (30)")
    p.add_argument("--rows", type=int, default=0,
                   help="also plan the true nodes of this many simulated rows (seeds SEED..; default 0: none)")
    from harvest.sim.presets import add_preset_argument

    add_preset_argument(p, what="the simulated rows of --rows")


def run(args):
    from tqdm import tqdm

    from harvest.bench.common import BenchResult, Table
    from harvest.planning.checks import REL_TOL
    from harvest.planning.plan import Planner, PlanSettings
    from harvest.planning.workspace import drop_configuration, scan_configuration, synthetic_node
    from harvest.robot import RobotModel
    from harvest_core.errors import PlanningError

    n = 50 if args.quick else args.n
    nb = 5 if args.quick else args.baseline_n
    rng = np.random.default_rng(args.seed)
    robot = RobotModel.load(args.robot, cutter=args.cutter)
    window = tuple(w / 1e3 for w in args.drop_window_mm)
    planner = Planner(robot, PlanSettings(speed_fraction=args.speed, drop_window_m=window))
    lim = planner.limits
    q_start, q_drop = scan_configuration(robot), drop_configuration(robot)
    q_next = q_start  # back to the scan configuration after the drop
    nodes = [synthetic_node(rng, robot) for _ in range(n)]

    warm = np.random.default_rng(args.seed + 1)
    for _ in range(5):  # imports and caches
        try:
            planner.plan(synthetic_node(warm, robot), q_start, q_drop, q_next)
        except PlanningError:
            pass

    import gc

    times, cpu_times, plans, reasons, all_times = [], [], [], {}, []
    gc.collect()
    gc.disable()  # as timeit does: a collector pause is not the planner's time (re-enabled below)
    for node in tqdm(nodes, desc="bench plan", unit="node", leave=False):
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            plan = planner.plan(node, q_start, q_drop, q_next)
            dt = time.perf_counter() - t0
            times.append(dt)
            cpu_times.append(time.thread_time() - c0)
            plans.append(plan)
        except PlanningError as exc:
            dt = time.perf_counter() - t0
            reasons[type(exc).__name__] = reasons.get(type(exc).__name__, 0) + 1
        all_times.append(dt)
    gc.enable()

    # independent re-check of every sample of every plan
    violations = {"position": 0, "velocity": 0, "acceleration": 0}
    samples = 0
    for p in plans:
        samples += len(p.t)
        violations["position"] += int(np.sum((p.q < lim.lower) | (p.q > lim.upper)))
        violations["velocity"] += int(np.sum(np.abs(p.qd) > lim.velocity * (1 + REL_TOL)))
        violations["acceleration"] += int(np.sum(np.abs(p.qdd) > lim.acceleration * (1 + REL_TOL)))

    # baseline: dense collision check of every sample
    dense_t, ours_t, dense_missed, dense_queries = [], [], 0, 0
    for p in plans[:nb]:
        planner.set_scene(p.node)
        t0 = time.perf_counter()
        dmin = min(planner.checker.min_distance(q)[0] for q in p.q)
        dense_t.append(time.perf_counter() - t0)
        dense_queries += len(p.q)
        ours_t.append(p.timings_ms["checks_ms"] / 1e3)
        dense_missed += int(dmin < planner.checker.min_clearance)

    t_ms = np.asarray(times) * 1e3
    cpu_ms = np.asarray(cpu_times) * 1e3
    all_ms = np.asarray(all_times) * 1e3
    dur = np.asarray([p.duration_s for p in plans])
    parts = {k: np.asarray([p.timings_ms.get(k, 0.0) for p in plans]) for k in
             ("cut_pose_ms", "line_ik_ms", "trajectory_ms", "checks_ms")}
    checks = np.asarray([p.report.collision_checks for p in plans])
    seg_names = [s.name for s in plans[0].segments] if plans else []
    seg_dur = {name: float(np.median([s.duration for p in plans for s in p.segments if s.name == name]))
               for name in seg_names}
    figs = {
        "robot": robot.name, "speed_fraction": args.speed, "nodes": n, "planned": len(plans),
        "success_rate": len(plans) / n, "failure_reasons": reasons,
        "plan_time_ms": {"median": float(np.median(t_ms)), "p99": float(np.percentile(t_ms, 99)),
                         "max": float(t_ms.max()), "mean": float(t_ms.mean())} if len(t_ms) else {},
        "plan_cpu_time_ms": {"median": float(np.median(cpu_ms)), "p99": float(np.percentile(cpu_ms, 99)),
                             "max": float(cpu_ms.max())} if len(cpu_ms) else {},
        "plan_time_all_attempts_ms": {"median": float(np.median(all_ms)), "p99": float(np.percentile(all_ms, 99))},
        "stage_median_ms": {k: float(np.median(v)) for k, v in parts.items()},
        "stage_p99_ms": {k: float(np.percentile(v, 99)) for k, v in parts.items()},
        "motion_time_s": {"median": float(np.median(dur)), "mean": float(dur.mean()), "min": float(dur.min()),
                          "max": float(dur.max())} if len(dur) else {},
        "segment_median_s": seg_dur,
        "samples_checked": samples, "limit_violations": violations,
        "collision_queries": {"median": float(np.median(checks)), "max": int(checks.max())} if len(checks) else {},
        "min_clearance_mm": float(min(p.report.min_clearance_m for p in plans) * 1e3) if plans else None,
        "cut_candidates_used": {"mean": float(np.mean([p.timings_ms["candidates"] for p in plans]))} if plans else {},
        "margins_median": {k: float(np.median([getattr(p.cut_pose.margins, k) for p in plans]))
                           for k in ("lateral_mm", "depth_mm", "along_peduncle_mm", "angle_deg", "clearance_mm")}
        if plans else {},
        "baseline_dense": {"plans": len(dense_t), "queries": dense_queries,
                           "dense_ms_median": float(np.median(dense_t) * 1e3) if dense_t else None,
                           "ours_ms_median": float(np.median(ours_t) * 1e3) if ours_t else None,
                           "ratio": float(np.median(dense_t) / np.median(ours_t)) if dense_t else None,
                           "collisions_found_by_dense_only": dense_missed},
    }

    t1 = Table(f"cut-cycle planning on {robot.name} at speed {args.speed:g} ({n} synthetic nodes)",
               ["quantity", "median", "p99", "max"])
    if len(t_ms):
        t1.add("plan time [ms] (successful)", float(np.median(t_ms)), float(np.percentile(t_ms, 99)), float(t_ms.max()))
        t1.add("plan CPU time [ms] (successful)", float(np.median(cpu_ms)), float(np.percentile(cpu_ms, 99)),
               float(cpu_ms.max()))
        t1.add("plan time [ms] (all attempts)", float(np.median(all_ms)), float(np.percentile(all_ms, 99)),
               float(all_ms.max()))
        for k, v in parts.items():
            t1.add(f"  {k.replace('_ms', '')} [ms]", float(np.median(v)), float(np.percentile(v, 99)), float(v.max()))
        t1.add("collision queries per plan", float(np.median(checks)), float(np.percentile(checks, 99)),
               float(checks.max()))
        t1.add("motion time [s]", float(np.median(dur)), float(np.percentile(dur, 99)), float(dur.max()))
    t2 = Table("outcome", ["planned", "success %", "failures by reason", "samples checked", "limit violations"])
    t2.add(len(plans), 100 * len(plans) / n, ", ".join(f"{k}: {v}" for k, v in reasons.items()) or "-", samples,
           sum(violations.values()))
    t3 = Table("median segment durations [s] (motion time of the cycle at this speed)", ["segment", "duration s"])
    for name, d in seg_dur.items():
        t3.add(name, d)
    t4 = Table("baseline: dense collision check of every sample vs conservative advancement (same plans)",
               ["plans", "dense ms (median)", "ours ms (median)", "ratio", "collisions only dense found"])
    if dense_t:
        t4.add(len(dense_t), figs["baseline_dense"]["dense_ms_median"], figs["baseline_dense"]["ours_ms_median"],
               figs["baseline_dense"]["ratio"], dense_missed)

    tables = [t1, t2, t3, t4]
    if getattr(args, "rows", 0):
        figs["sim_rows"], t5 = _sim_rows(args)
        tables.append(t5)
    passed = {
        "plan CPU time <= 20 ms p99 (successful plans; on a quiet machine)":
            bool(len(cpu_ms)) and float(np.percentile(cpu_ms, 99)) <= 20.0,
        "motion time reported": bool(len(dur)),
        "no sample violates a limit": sum(violations.values()) == 0 and bool(plans),
        "dense re-check finds no collision our check passed": dense_missed == 0,
    }
    import os

    return BenchResult(
        name="plan", figures=figs, tables=tables, passed=passed,
        baseline=f"dense coal check of every 500 Hz sample on the first {len(dense_t)} plans, same run",
        notes=["plan time = wall clock on a shared 2-core machine (other jobs preempt us); CPU time = this thread's "
               "own time (time.thread_time), what the plan costs without contention; stage times are wall clock",
               "the planner is single-threaded Python + pinocchio/coal/ruckig; the garbage collector is off "
               "during the timed loop (as timeit does)",
               "motion time = sum of segment durations: approach, cut stroke, blade close (0.3 s), retreat, drop",
               "load average at the end (1/5/15 min): " + "/".join(f"{x:.1f}" for x in os.getloadavg())
               + f" on {os.cpu_count()} CPUs (CPU times grow too on a loaded machine: shared caches, SMT)"],
    )


def _sim_rows(args):
    """Plan the true nodes of ``args.rows`` simulated rows from their scan poses (CPU time per
    plan, split by whether the wide cut-pose search found the cut)."""
    import gc

    from harvest.bench.common import Table
    from harvest.cell import build_cell, load_cell_config
    from harvest.planning.cut_geometry import NodeKeypoints
    from harvest.planning.station import restation_targets
    from harvest.sim.presets import load_preset
    from harvest_core.errors import PlanningError

    config, base = load_cell_config("sim")
    preset, _ = load_preset(getattr(args, "preset", None))
    times = {"nominal": [], "wide": [], "failed": []}
    for seed in range(args.seed, args.seed + args.rows):
        cfg = config.model_copy(update={"sim": config.sim.model_copy(
            update={"scene": preset, "greenhouse_seed": config.sim.greenhouse_seed + seed})})
        cell = build_cell(cfg, base, keypoint_source="ground_truth", nodes=25, preflight=False)
        try:
            targets = restation_targets(cell.targets, cell.world, cell.planner.solver, cell.q_home,
                                        cell.config.perception)
            for t in targets:
                if t.q_scan is None:
                    continue
                true_B = cell.world.node_in_base(cell.world.node(t.node_id), t.X_W_B)
                node = NodeKeypoints.from_points(true_B["N"], true_B["P"], true_B["U"], true_B["D"])
                gc.collect()
                gc.disable()
                c0 = time.thread_time()
                try:
                    plan = cell.planner.plan(node, t.q_scan, cell.q_drop, t.q_scan)
                    wide = plan.cut_pose.tilt_deg > 0 or any(c.tilt_deg or c.wide for c in plan.cut_pose.tried)
                    times["wide" if wide else "nominal"].append((time.thread_time() - c0) * 1e3)
                except PlanningError:
                    times["failed"].append((time.thread_time() - c0) * 1e3)
                finally:
                    gc.enable()
        finally:
            cell.close()
    table = Table(f"true nodes of {args.rows} simulated rows (seeds {args.seed}-{args.seed + args.rows - 1}, preset "
                  f"{preset}): plan CPU time [ms] by the search that found the cut",
                  ["search", "plans", "median", "p99", "max"])
    out = {"preset": preset, "rows": args.rows}
    for k, v in times.items():
        a = np.asarray(v)
        out[k] = {"n": len(a), "median_ms": float(np.median(a)) if len(a) else None,
                  "p99_ms": float(np.percentile(a, 99)) if len(a) else None}
        table.add(k, len(a), *(float(f(a)) if len(a) else float("nan")
                               for f in (np.median, lambda x: np.percentile(x, 99), np.max)))
    allt = np.asarray(times["nominal"] + times["wide"])
    out["all_planned"] = {"n": len(allt), "median_ms": float(np.median(allt)) if len(allt) else None,
                          "p99_ms": float(np.percentile(allt, 99)) if len(allt) else None}
    table.add("all planned", len(allt), *(float(f(allt)) if len(allt) else float("nan")
                                          for f in (np.median, lambda x: np.percentile(x, 99), np.max)))
    return out, table
