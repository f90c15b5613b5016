"""``harvest replay LOG``: re-plan logged cycles offline and compare with what was logged."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Re-plan cycles of a cycle log (JSON lines of `harvest run` / `harvest demo`) offline: the
logged base-frame keypoints of the node, the logged start joints (where the arm was when
the plan was made) and drop joints go through the planner again, with the logged planning
settings (robot, cutter, speed, floor, cut distance) unless overridden. Prints, per cycle,
the logged and the new outcome, motion time, cut point and their difference; --cycle picks
one cycle (its index), --json writes the comparison. Nothing is sent to a robot. A log cut
short by a crash is read up to its last complete line (the damaged line is reported); a
record that cannot be re-planned is reported and the replay goes on.

--workers N re-plans on N Ray workers (a local cluster, or --address for a running one): the
same rows in the same order, with a progress bar. --mcap PATH writes the re-planned cycles as
one MCAP file for Foxglove (the arm at each plan's start, the logged node, the new cut pose,
margins and path, a log line per cycle, at the logged times).

Exit status: 0 every cycle with keypoints re-planned, 2 bad input, 3 some cycles could not be
re-planned (listed at the end; cycles without keypoints are skipped, not failed).
"""


def register(sub) -> None:
    p = sub.add_parser("replay", help="re-plan logged cycles offline and compare", description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG", help="cycle log (JSON lines)")
    p.add_argument("--cycle", type=int, help="only this cycle index")
    p.add_argument("--speed", type=float, help="speed fraction override (0, 1]")
    p.add_argument("--cut-distance-mm", type=float, help="cut distance override [mm]")
    p.add_argument("--json", metavar="FILE", help="write the comparison as JSON")
    from harvest.interop.options import add_mcap_arguments, add_worker_arguments

    add_worker_arguments(p, "re-plan the cycles")
    add_mcap_arguments(p, overwrite=True)
    p.set_defaults(func=run)


def replay_record(rec: dict, speed: float | None = None, cut_distance_mm: float | None = None) -> dict:
    """Re-plan one logged cycle; returns the comparison (raises InputError when the record
    has nothing to re-plan)."""
    return replan(rec, speed, cut_distance_mm)[0]


def replan(rec: dict, speed: float | None = None, cut_distance_mm: float | None = None) -> tuple:
    """Re-plan one logged cycle: (the comparison, the new plan or None). Raises InputError when
    the record has nothing to re-plan."""
    import numpy as np

    from harvest.planning.cut_geometry import NodeKeypoints
    from harvest.planning.cut_search import CutSettings
    from harvest.planning.plan import Planner, PlanSettings
    from harvest.robot import RobotModel
    from harvest_core.errors import InputError, PlanningError

    views = [v for v in rec.get("views", []) if v.get("keypoints_B")]
    if not views:
        raise InputError(f"cycle {rec.get('index')} has no base-frame keypoints (outcome {rec.get('outcome')}): "
                         "nothing to re-plan")
    pl = rec["planning"]
    robot = RobotModel.load(pl["robot"], cutter=pl["cutter"])
    settings = PlanSettings(speed_fraction=speed or pl["speed_fraction"], floor_z_m=pl["floor_z_m"],
                            cut=CutSettings(cut_distance_m=(cut_distance_mm or pl["cut_distance_mm"]) / 1000),
                            drop_window_m=tuple(w / 1e3 for w in pl.get("drop_window_mm") or (0.0, 0.0, 0.0)))
    planner = Planner(robot, settings)
    kp = views[-1]["keypoints_B"] if rec.get("plan") is None else rec["plan"]["node"]
    node = NodeKeypoints.from_points(kp["N"], kp["P"], kp["U"], kp["D"])
    if rec.get("plan") is not None:
        q_start = np.asarray(rec["plan"]["waypoints_rad"]["start"])
    else:
        q_start = np.radians(views[-1]["q_deg"])
    q_drop = np.radians(pl["q_drop_deg"])
    q_next = None if pl.get("q_next_deg") is None else np.radians(pl["q_next_deg"])  # (logs before session 12: none)
    out = {"index": rec.get("index"), "target": rec.get("target", {}).get("name"), "logged_outcome": rec["outcome"]}
    if rec.get("plan") is not None:
        out["logged_duration_s"] = rec["plan"]["duration_s"]
        out["logged_cut_m"] = rec["plan"]["cut_pose"]["cut"]["translation_m"]
    plan = None
    try:
        plan = planner.plan(node, q_start, q_drop, q_next)
        out.update({"replan": "planned", "duration_s": plan.duration_s,
                    "cut_m": plan.cut_pose.cut.translation.tolist(), "plan_ms": plan.timings_ms.get("total_ms")})
        if "logged_cut_m" in out:
            out["cut_difference_mm"] = float(np.linalg.norm(np.subtract(out["cut_m"], out["logged_cut_m"])) * 1e3)
    except PlanningError as exc:
        out.update({"replan": type(exc).__name__, "message": str(exc)})
    return out, plan


class Replanner:
    """Re-plans one logged cycle per call, as ``harvest replay`` does (also on a Ray worker):
    (row, plan or None); a record with nothing to re-plan or one that does not parse is a row
    saying so."""

    def __init__(self, speed: float | None = None, cut_distance_mm: float | None = None, keep_plans: bool = False,
                 source: str = "the log"):
        self.speed, self.cut_distance_mm, self.keep_plans, self.source = speed, cut_distance_mm, keep_plans, source

    def __call__(self, rec: dict) -> tuple:
        from harvest_core.errors import InputError

        plan = None
        try:
            row, plan = replan(rec, self.speed, self.cut_distance_mm)
        except InputError as exc:
            row = {"index": rec.get("index"), "logged_outcome": rec.get("outcome"), "replan": "skipped",
                   "message": str(exc)}
        except (KeyError, TypeError, ValueError, IndexError) as exc:  # a record written by another version?
            what = f"lacks {exc}" if isinstance(exc, KeyError) else f"has a malformed value ({exc})"
            row = {"index": rec.get("index"), "logged_outcome": rec.get("outcome"), "replan": "bad_record",
                   "message": f"cycle {rec.get('index')} of {self.source} {what}: cannot re-plan it"}
        return row, (plan if self.keep_plans else None)


def run(args) -> int:
    import json

    from harvest.cli import wrap
    from harvest.commands.common import finish
    from harvest.cyclelog import read_log
    from harvest.interop.options import recording_from_args
    from harvest.parallel import check_workers, map_ordered
    from harvest_core.errors import InputError

    if args.speed is not None and not 0 < args.speed <= 1:
        raise InputError(f"--speed must be in (0, 1], got {args.speed}")
    recording = recording_from_args(args)
    workers = check_workers(args.workers, args.address)
    contents = read_log(args.log)
    if contents.damaged_lines:
        print(f"note: line(s) {contents.damaged_lines} of {args.log} are damaged (cut short?) and were skipped")
    cycles = [r for r in contents.records if r.get("kind") == "cycle"]
    if args.cycle is not None:
        cycles = [r for r in cycles if r.get("index") == args.cycle]
        if not cycles:
            raise InputError(f"no cycle with index {args.cycle} in {args.log}")
    if not cycles:
        raise InputError(f"{args.log} holds no cycle records")
    from functools import partial

    make = partial(Replanner, args.speed, args.cut_distance_mm, recording is not None, str(args.log))
    out = map_ordered(make, cycles, workers, args.address, desc="replay", unit="cycle",
                      progress=workers > 1 or args.address is not None or len(cycles) > 20)
    rows = [row for row, _ in out]
    for rec, row in zip(cycles, rows):
        line = f"[{row['index']}] {rec.get('target', {}).get('name', '')}: logged {row['logged_outcome']}, replan {row['replan']}"
        if "duration_s" in row:
            line += f", {row['duration_s']:.2f} s"
            if "logged_duration_s" in row:
                line += f" (logged {row['logged_duration_s']:.2f} s, cut point {row['cut_difference_mm']:.1f} mm apart)"
        elif "message" in row:
            line += f": {row['message'].splitlines()[0]}"
        print(wrap(line))
    if args.json:
        from pathlib import Path

        Path(args.json).write_text(json.dumps(rows, indent=1))
        print(f"wrote {args.json}")
    if recording is not None:
        from harvest.interop.mcap_cycle import record_replay

        with recording as rec:
            record_replay(rec, cycles, rows, [plan for _, plan in out])
        print(f"recording {recording.path} ({recording.path.stat().st_size / 1e6:.1f} MB, Foxglove: Open local file)")
    return finish([(f"cycle {r['index']}", f"{r['replan']}: {r.get('message', '')}") for r in rows
                   if r["replan"] not in ("planned", "skipped")], len(rows), "cycles")
