"""``harvest run --config configs/cells/<cell>.yaml``: harvest cycles on the configured cell."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Run harvest cycles on the cell a config describes (configs/cells/: sim.yaml is the simulated
cell, emulator.yaml the loopback UR controller through the real ur_rtde client,
ur5e-realsense.yaml a real UR5e with a RealSense on the flange).

Before the arm is connected, the config is validated (units are part of the key names), the
calibration file and the detector weights are loaded and one frame is captured (its depth
checked): a bad input stops here, before anything moves. Then one cycle per scan target:
scan pose, capture, detect, 3D, base frame, plan, approach, cut, retreat, drop. A live line
shows each node's state; every cycle is appended to the cycle log (--log) as one JSON line.
Ctrl-C or SIGTERM stops the arm (stop, then exit). Values that look like another unit (a joint list in
radians under _deg, a length in millimetres under _m) and scan, drop or home poses outside the
workspace are refused before anything moves; --force accepts them.

--mcap PATH records the run for Foxglove (one MCAP file: TF, joint states at the stream rate,
images with the detections, point clouds, node and cut poses, the planned path, the cutter
output, every transition); --live [PORT] also serves it live on 127.0.0.1.

Exit status: 0 every node harvested, 2 bad input (nothing moved), 3 the run went to the end
but some nodes were not harvested (listed at the end), 4 the arm or the camera failed (the
message says why), 130 Ctrl-C, 143 SIGTERM (both after the arm was stopped).
"""


def register(sub) -> None:
    p = sub.add_parser("run", help="run harvest cycles on a cell (simulated, emulator or real)",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_cell_arguments(p)
    p.add_argument("--nodes", type=int, help="simulated row: how many nodes to visit (default: the config's)")
    p.add_argument("--record", metavar="DIR", help="record mode: save every capture (with the joints at capture) "
                   "in our dataset format in DIR, for dry-runs and training")
    from harvest.interop.options import add_mcap_arguments

    add_mcap_arguments(p, overwrite=True)
    p.set_defaults(func=run)


def add_cell_arguments(p, default_config: str | None = None) -> None:
    p.add_argument("--config", required=default_config is None, default=default_config, metavar="CELL",
                   help="cell config: a path or a name in configs/cells/")
    p.add_argument("--keypoints", choices=["detector", "ground_truth"],
                   help="keypoint source override (ground_truth: the simulator's truth, an oracle)")
    p.add_argument("--weights", metavar="PATH", help="detector weights (run folder or file) override")
    p.add_argument("--log", metavar="FILE", help="cycle log (JSON lines; default: the config's log.path)")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    p.add_argument("--force", action="store_true",
                   help="accept values that look like another unit or poses outside the workspace")


class Progress:
    """One live line per node (rewritten on every transition, on a terminal), then its outcome
    in full (wrapped, never cut: the advice is at the end)."""

    def __init__(self, quiet: bool = False):
        import shutil
        import sys

        self.quiet = quiet
        self.tty = sys.stdout.isatty()
        self.width = max(60, min(shutil.get_terminal_size((100, 24)).columns, 160)) - 1
        self.total = 0

    def __call__(self, index, total, name, state, text) -> None:
        from harvest.cli import wrap

        if self.quiet:
            return
        if total > 0:
            self.total = total
            if self.tty:  # a transient line, overwritten by the next: it must fit the terminal
                line = f"[{index + 1}/{self.total}] {name}: {state} {text}"[: self.width]
                print("\r" + line.ljust(self.width), end="", flush=True)
            return
        first = text.splitlines()[0] if text and text.strip() else ""  # (an internal error's traceback follows)
        out = wrap(f"[{index + 1}/{self.total}] {name}: {state}" + (f" - {first}" if first else ""), self.width)
        print(("\r" + out.ljust(self.width)) if self.tty else out, flush=True)


def open_cell(args, **overrides):
    from harvest.cell import build_cell, load_cell_config

    force = getattr(args, "force", False)
    config, base = load_cell_config(args.config, force=force)
    if getattr(args, "record", None):
        config = config.model_copy(update={"camera": config.camera.model_copy(update={"record_to": args.record})})
    return build_cell(config, base, log_path=args.log, keypoint_source=args.keypoints, weights=args.weights,
                      force=force, **overrides)


def recorded_cycle(cell, log, progress, recording, keep_frames: bool = False):
    """A :class:`harvest.cycle.HarvestCycle` whose events go to ``progress`` and, when
    ``recording`` (an open :class:`harvest.interop.mcap_log.McapRecording`), into it."""
    from harvest.cycle import HarvestCycle

    if recording is None:
        return HarvestCycle(cell, log, progress, keep_frames=keep_frames)
    from harvest.interop.mcap_live import CycleRecorder, chain

    recorder = CycleRecorder(recording, cell, keep_frames=keep_frames)
    cycle = HarvestCycle(cell, log, chain(progress, recorder.on_event), keep_frames=True)
    recorder.attach(cycle)
    return cycle


def print_recording(recording) -> None:
    if recording is not None:
        live = f"; live on {recording.live_url} (Foxglove: Open connection)" if recording.live_url else ""
        print(f"recording {recording.path} (Foxglove: Open local file){live}")


def run(args) -> int:
    from contextlib import nullcontext

    from harvest.cli import exit_code
    from harvest.commands.common import finish
    from harvest.cycle import CycleAborted, Outcome, summarize
    from harvest.cyclelog import CycleLog
    from harvest.interop.options import recording_from_args

    recording = recording_from_args(args)
    cell = open_cell(args, nodes=args.nodes)
    try:
        print(f"cell {cell.config.name}: {len(cell.targets)} scan targets, keypoints from {cell.keypoints.name}, "
              f"calibration {cell.calibration_file}, log {cell.log_path}")
        with CycleLog(cell.log_path) as log, recording or nullcontext() as rec:
            print_recording(rec)
            cycle = recorded_cycle(cell, log, Progress(args.quiet), rec)
            try:
                results = cycle.run()
                code = 0
            except CycleAborted as exc:
                results = cycle.results
                print(f"run aborted: {exc}")
                code = exit_code(exc)  # (130 Ctrl-C, 143 SIGTERM, 4 an arm fault)
        s = summarize(results)
        print(f"{s['harvested']}/{s['cycles']} harvested; outcomes {s['outcomes']}; mean motion per harvested node "
              f"{s['mean_motion_s']:.2f} s; log {cell.log_path}")
        failed = finish([(r.target.name, f"{r.outcome.value}: {r.message}") for r in results
                         if r.outcome != Outcome.HARVESTED], len(results), "nodes")
        return code or failed
    finally:
        cell.close()
