"""``harvest demo``: the simulated greenhouse row, harvested through the real ur_rtde client."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
The toolkit's main job, end to end, on this machine: a synthetic greenhouse row in front of
a UR5e on a trolley, a simulated L515 on the flange (eye-in-hand, with its calibration
file), the detector, and the loopback UR controller emulator driven through the REAL
ur_rtde client (the same code path as a real arm). N cycles: scan pose, capture, detect,
3D, base frame, plan, approach, cut, retreat, drop. Prints a summary and writes a report
(Markdown + JSON + pictures: the cut pose on the image, the arm at the cut, joint plots),
the cycle log and every capture (a dataset folder for `harvest dry-run`) into --out.

Keypoints: --keypoints auto (default) uses the shipped detector weights (models/detector_light.pt)
when they exist, else the simulator's ground-truth keypoints (says so).

--out must not exist or be empty; --overwrite replaces an earlier demo's folder whole (two runs
are never mixed), and an earlier --mcap file. Values that look like another unit (a joint list
in radians under _deg, a length in millimetres under _m) or poses outside the workspace are
refused before anything moves; --force accepts them.

--mcap PATH records the demo for Foxglove (one MCAP file: TF, joint states at the stream rate,
images with the detections, point clouds, node and cut poses, the planned path, the cutter
output, every transition); --live [PORT] also serves it live on 127.0.0.1.

Exit status: 0 every node harvested, 2 bad input (nothing moved, nothing written), 3 the run
went to the end but some nodes were not harvested (listed at the end), 4 the arm, the emulator
or the camera failed (the message says why), 130 Ctrl-C, 143 SIGTERM (the arm is stopped first).
"""


def register(sub) -> None:
    p = sub.add_parser("demo", help="simulated row harvested through ur_rtde and the loopback UR emulator",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="emulator", metavar="CELL",
                   help="cell config (default emulator; sim = in-process SimulatedArm)")
    p.add_argument("--nodes", type=int, default=3, help="cycles to run (nodes of the row, default 3)")
    p.add_argument("--keypoints", choices=["auto", "detector", "ground_truth"], default="auto",
                   help="keypoint source (default auto: the detector if its weights exist)")
    p.add_argument("--weights", metavar="PATH", help="detector weights (run folder or file)")
    p.add_argument("--out", default="demo-report", metavar="DIR", help="report folder (default ./demo-report)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier demo's --out folder whole")
    p.add_argument("--force", action="store_true",
                   help="accept values that look like another unit or poses outside the workspace")
    p.add_argument("--no-pictures", action="store_true", help="skip the pictures (faster)")
    from harvest.interop.options import add_mcap_arguments

    add_mcap_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from contextlib import nullcontext

    from harvest.cell import _resolve, build_cell, load_cell_config
    from harvest.cli import exit_code
    from harvest.commands.common import OutputFolder, finish
    from harvest.commands.run import Progress, print_recording, recorded_cycle
    from harvest.cycle import CycleAborted, Outcome, summarize
    from harvest.cyclelog import CycleLog
    from harvest.interop.options import recording_from_args
    from harvest.report import write_report

    recording = recording_from_args(args)
    config, base = load_cell_config(args.config, force=args.force)
    source = args.keypoints
    note = ""
    if source == "auto":
        w = _resolve(args.weights or config.keypoints.weights, base)
        source = "detector" if w is not None and w.exists() else "ground_truth"
        if source == "ground_truth":
            note = (f"no detector weights at {args.weights or config.keypoints.weights}: using the simulator's "
                    "ground-truth keypoints (pass --weights PATH to use a trained detector)")
            print(f"note: {note}")
    folder = OutputFolder(args.out, args.overwrite, ("report.md", "cycles.jsonl"), "harvest demo")
    with folder as out:
        config = config.model_copy(update={"camera": config.camera.model_copy(
            update={"record_to": str(out / "captures")})})
        print(f"demo: {args.nodes} nodes, cell {config.name} ({config.arm.kind} arm"
              f"{' + emulator on ' + config.arm.host if config.arm.start_emulator else ''}), keypoints {source}")
        cell = build_cell(config, base, log_path=out / "cycles.jsonl", keypoint_source=source, weights=args.weights,
                          nodes=args.nodes, force=args.force)
        folder.keep()
    print(f"calibration {cell.calibration_file}")
    aborted, code = "", 0
    try:
        with CycleLog(cell.log_path) as log, recording or nullcontext() as rec:
            print_recording(rec)
            cycle = recorded_cycle(cell, log, Progress(), rec, keep_frames=True)
            try:
                results = cycle.run()
            except CycleAborted as exc:
                results, aborted = cycle.results, str(exc)
                code = exit_code(exc)  # (130 Ctrl-C, 143 SIGTERM, 4 an arm fault)
                print(f"run aborted: {exc}")
        s = summarize(results)
        summary = {"cell": config.name, "arm": config.arm.kind, "keypoints": source, **s}
        truth = _against_truth(cell, results)
        if truth:
            summary["cut error vs truth [mm]"] = truth
        if aborted:
            summary["aborted"] = aborted
        if note:
            summary["note"] = note
        intro = ("Simulated greenhouse row; camera on the flange; arm: "
                 + ("the loopback UR emulator through the real ur_rtde client." if config.arm.kind == "ur_rtde"
                    else "the in-process SimulatedArm."))
        report = write_report(out, "harvest demo", results, cell.robot, cell.planner.limits, summary, intro,
                              pictures=not args.no_pictures)
    finally:
        cell.close()
    print(f"\n{s['harvested']}/{s['cycles']} nodes harvested; outcomes {s['outcomes']}")
    print(f"mean per harvested node: motion {s['mean_motion_s']:.2f} s, planning {s['mean_plan_ms']:.0f} ms, "
          f"3D {s['mean_pose3d_ms']:.0f} ms, perception {s['mean_perception_ms']:.0f} ms")
    for name, text in summary.get("cut error vs truth [mm]", {}).items():
        print(f"  {name}: cut {text}")
    if recording is not None:
        print(f"recording: {recording.path} ({recording.path.stat().st_size / 1e6:.1f} MB; open it in Foxglove with "
              "the layout configs/foxglove/harvest-layout.json)")
    print(f"report: {report}\ncycle log: {cell.log_path}\ncaptures: {out / 'captures'} "
          f"(try: harvest dry-run {out / 'captures'} --calibration {cell.calibration_file} --keypoints annotations)")
    failed = finish([(r.target.name, f"{r.outcome.value}: {r.message}") for r in results
                     if r.outcome != Outcome.HARVESTED], len(results), "nodes")
    return code or failed


def _against_truth(cell, results) -> dict:
    """Simulator only: each planned cut against the true node nearest to its N (as the benchmark)."""
    import numpy as np

    from harvest.bench.harvest.truth import evaluate_cut
    from harvest.simworld import row_nodes

    if cell.world is None:
        return {}
    out = {}
    for r in results:
        if r.plan is None or r.target.X_W_B is None:
            continue
        X_B_W = r.target.X_W_B.inverse()
        node = min(row_nodes(cell.world.greenhouse), key=lambda n: np.linalg.norm(X_B_W.apply(n.N) - r.plan.node.N))
        ev = evaluate_cut(r.plan, cell.world.node_in_base(node, r.target.X_W_B), cell.robot.cutter)
        r.record["truth"] = {"node_id": node.node_id, **ev}
        out[r.target.name] = (f"{ev['cut_error_mm']:.1f} mm, {ev['angle_error_deg']:.1f} deg, "
                              f"{'within' if ev['within_tolerance'] else 'OUTSIDE'} the cutter's tolerance")
    return out
