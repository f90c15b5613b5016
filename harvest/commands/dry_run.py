"""``harvest dry-run DATASET --calibration FILE``: every frame through perception and planning, offline."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Judge a scene before the robot moves: for every frame of a dataset folder (ours: recorded by
`harvest run`/`harvest demo` with record_to, or from `harvest synth`), of a rosbag2 recording of
a ROS cell (realsense-ros colour, aligned depth and camera_info with /joint_states and /tf; a
folder with metadata.yaml or an .mcap file, read through rosbags) or of a RealSense recording
(.bag / .db3, played back through pyrealsense2), the detected node, its 3D pose, the
base-frame keypoints, the cut pose, IK, the trajectory with its checks, reachability and
margins, and the cycle's motion time. Nothing is sent to any robot.

rosbag2: each colour image is a frame, with the aligned depth nearest in time and the joint
state nearest in time (the skew is in the report's input; a frame whose skew exceeds
--max-skew-ms is bad_input). Where /tf has base -> tool0, the report also gives how far the
driver's flange pose lies from the robot model's.

The camera pose in the base frame comes from --calibration: eye-to-hand X_B_C directly;
eye-in-hand X_T_C with the flange pose at capture, taken from the frame's recorded joints
(image extra q_deg, written by record mode) or --joints-deg for every frame. The plan starts
from those joints (else the cell's home) and ends at the cell's drop pose.

Writes DIR/report.md, report.json and pictures (the cut pose drawn on the image, the arm at
the cut pose, joint plots); DIR must not exist or be empty (--overwrite replaces an earlier
report whole). A frame that cannot be read (a missing, damaged or wrong-size image) is
labelled bad_input and the run goes on; the frames not planned are listed at the end.

--workers N plans the frames on N Ray workers (a local cluster, or --address for a running
one): the same results in the same order. --mcap PATH also writes the frames, detections,
point clouds, node and cut poses and planned paths as one MCAP file for Foxglove.

Exit status: 0 every frame planned, 2 bad input (nothing written), 3 some frames not planned.
"""


def register(sub) -> None:
    p = sub.add_parser("dry-run", help="offline: detection, 3D, cut pose, IK and trajectory for each dataset frame",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", metavar="DATASET", help="dataset folder (annotations.json + color/ depth/ camera/), "
                   "a rosbag2 recording (folder with metadata.yaml, or .mcap) or a RealSense recording (.bag / .db3)")
    p.add_argument("--calibration", required=True, metavar="FILE", help="hand-eye result file")
    p.add_argument("--config", default="sim", metavar="CELL",
                   help="cell config for perception and planning settings (default sim)")
    p.add_argument("--keypoints", choices=["detector", "annotations"], default="detector",
                   help="detector (default) or the dataset's own labels")
    p.add_argument("--weights", metavar="PATH", help="detector weights (default: the cell config's)")
    p.add_argument("--joints-deg", nargs=6, type=float, metavar="DEG",
                   help="joints at capture for every frame [deg] (eye-in-hand frames without recorded joints)")
    p.add_argument("--limit", type=int, help="only the first N frames")
    p.add_argument("--out", default="dry-run-report", metavar="DIR", help="report folder (default ./dry-run-report)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier report in --out whole")
    p.add_argument("--force", action="store_true",
                   help="accept values that look like another unit (joints in radians, a calibration in mm)")
    p.add_argument("--no-pictures", action="store_true", help="skip the pictures")
    from harvest.interop.options import add_mcap_arguments, add_rosbag_arguments, add_worker_arguments

    add_rosbag_arguments(p)
    add_worker_arguments(p, "plan the frames")
    add_mcap_arguments(p)
    p.set_defaults(func=run)


class AnnotationKeypoints:
    """The dataset's own labels as the keypoint source."""

    name = "annotations"
    min_score = 0.0
    confirm_below_score = None

    def __init__(self):
        self.nodes = ()

    def find(self, frame, camera):
        from harvest.cycle import Candidate

        return [Candidate(a.keypoints_px, a.bbox_xywh, 1.0, "annotations", a.extra.get("node_id"))
                for a in self.nodes if a.visibility[1] > 0]


class FramePlanner:
    """Plans one frame at a time, as ``harvest dry-run`` does for each (one per process: it
    loads the robot model, the planner and the keypoint source once). ``keypoints`` is
    ``"annotations"``, the cell's keypoints section (the detector is loaded here, so that a
    Ray worker loads its own) or a keypoint source already loaded. Call it with ``(index, sample)``; returns a
    :class:`harvest.cycle.CycleResult`. ``keep_frames=False`` drops the images from the result."""

    def __init__(self, calibration, config, base, keypoints, joints_deg=None, keep_frames: bool = True):
        import numpy as np

        from harvest.cell import make_keypoint_source
        from harvest.planning.cut_search import CutSettings
        from harvest.planning.plan import Planner, PlanSettings
        from harvest.planning.workspace import drop_configuration, scan_configuration
        from harvest.robot import RobotModel

        self.calibration, self.config, self.joints_deg, self.keep_frames = calibration, config, joints_deg, keep_frames
        self.robot = robot = RobotModel.load(config.planning.robot, cutter=config.planning.cutter)
        settings = PlanSettings(speed_fraction=config.planning.speed_fraction, floor_z_m=config.planning.floor_z_m,
                                cut=CutSettings(cut_distance_m=config.planning.cut_distance_mm / 1000))
        # a planner per frame (about 20 ms): the collision checker's distance queries start from
        # the previous query's result, so a planner that has seen other frames gives results that
        # differ in the tenth decimal; so each frame is planned as if alone, and any split of the
        # frames over workers gives the same results as one process
        self.new_planner = lambda: Planner(robot, settings)
        self.planner = self.new_planner()
        self.q_drop = np.radians(config.planning.drop_deg) if config.planning.drop_deg else drop_configuration(robot)
        self.q_home = np.radians(config.planning.home_deg) if config.planning.home_deg else scan_configuration(robot)
        if keypoints == "annotations":
            self.keypoints = AnnotationKeypoints()
        elif keypoints is None or callable(getattr(keypoints, "find", None)):  # none (the report's only) or loaded
            self.keypoints = keypoints
        else:
            self.keypoints = make_keypoint_source(keypoints, base)

    def __call__(self, item):
        import time

        import numpy as np

        from harvest.cell import ScanTarget
        from harvest.cycle import CycleResult, Outcome, View, perceive
        from harvest.cycle.outcomes import view_failure_outcome
        from harvest.planning.cut_geometry import NodeKeypoints
        from harvest.planning.errors import CollisionError, JointLimitError, OutOfReachError
        from harvest.planning.verdicts import failure_of
        from harvest_core.errors import HarvestError, PlanningError

        i, sample = item
        calibration, config, robot, keypoints = self.calibration, self.config, self.robot, self.keypoints
        planner = self.new_planner()
        q_home, q_drop = self.q_home, self.q_drop
        q = None
        if self.joints_deg is not None:
            q = np.radians(self.joints_deg)
        elif "q_deg" in sample.extra:
            q = np.radians(sample.extra["q_deg"])
        target = ScanTarget(sample.file_name, q, sample.extra.get("viewpoint", "recorded"))
        timings = {"capture_ms": 0.0, "detect_ms": 0.0, "pose3d_ms": 0.0, "plan_ms": 0.0, "scan_motion_s": 0.0,
                   "motion_s": 0.0}
        plan, outcome, message, views, frame = None, Outcome.PLANNED, "", [], None
        failure = None  # the planning error's typed facts (PlanFailure)
        if q is None and calibration.mounting == "eye_in_hand":
            outcome, message = Outcome.BAD_INPUT, ("no joints recorded with this frame (eye-in-hand needs the flange "
                                                   "pose at capture): pass --joints-deg")
        else:
            try:
                frame = sample.load_frame()
            except HarvestError as exc:
                text = str(exc)
                outcome, message = Outcome.BAD_INPUT, text if sample.file_name in text else f"{sample.file_name}: {text}"
        try:
            if frame is not None:
                X_B_T = robot.fk_flange(q) if q is not None else None
                X_B_C = calibration.camera_in_base(X_B_T)
                view = View(target.viewpoint, q if q is not None else q_home, X_B_T or X_B_C, X_B_C, frame)
                views.append(view)
                if isinstance(keypoints, AnnotationKeypoints):
                    keypoints.nodes = sample.nodes
                perceive(view, keypoints, None, config.perception, None, timings)
                if view.points_B is None:
                    outcome, message = view_failure_outcome(view.failure), view.error
                else:
                    if not view.quality_ok:
                        message = f"(perception would ask for a second view: {view.quality_reason}) "
                    t = time.perf_counter()
                    try:
                        node = NodeKeypoints.from_points(*(view.points_B[k] for k in ("N", "P", "U", "D")))
                        plan = planner.plan(node, q if q is not None else q_home, q_drop)
                        message += (f"plan {plan.duration_s:.2f} s, lateral margin "
                                    f"{plan.cut_pose.margins.lateral_mm:.1f} mm, "
                                    f"clearance {plan.report.min_clearance_m * 1e3:.1f} mm")
                        timings["motion_s"] = plan.duration_s
                    except (OutOfReachError, JointLimitError) as exc:
                        outcome, message, failure = Outcome.OUT_OF_REACH, message + str(exc), failure_of(exc)
                    except CollisionError as exc:
                        outcome, message, failure = Outcome.COLLISION, message + str(exc), failure_of(exc)
                    except PlanningError as exc:
                        outcome, message, failure = Outcome.PLANNING_FAILED, message + str(exc), failure_of(exc)
                    timings["plan_ms"] = (time.perf_counter() - t) * 1e3
        except HarvestError as exc:
            outcome, message = Outcome.PLANNING_FAILED if not views else Outcome.NO_NODE, str(exc)
            failure = failure_of(exc) if not views else None
        timings["perception_ms"] = timings["capture_ms"] + timings["detect_ms"]
        record = {"kind": "dry_run", "index": i, "frame": sample.file_name, "outcome": outcome.value, "error": message,
                  "failure": failure.to_dict() if failure is not None else None,
                  "views": [v.summary() for v in views], "timings": timings,
                  "plan": plan.to_dict() if plan is not None else None}
        if "input" in sample.extra:
            record["input"] = sample.extra["input"]
        if not self.keep_frames:
            for v in views:
                v.frame = None
        return CycleResult(i, target, outcome, message, views, plan, timings, [], record, failure)


def dry_run(dataset, calibration, config, base, keypoints, joints_deg=None, limit=None, progress=True,
            workers: int | None = 1, address: str | None = None, keep_frames: bool = True):
    """Plan every frame (:class:`FramePlanner`), in order; on Ray with ``workers`` > 1 or an
    ``address`` (:func:`harvest.parallel.map_ordered`). ``keypoints``: ``"annotations"``, the
    cell's keypoints section or (serial only) a loaded keypoint source. Returns (results, robot,
    planner)."""
    from functools import partial

    from harvest.parallel import map_ordered

    samples = list(dataset)[:limit] if limit else list(dataset)
    parallel = (workers or 1) > 1 or address is not None
    # this process plans too when serial; on Ray it only needs the robot and planner for the report
    local = FramePlanner(calibration, config, base, None if parallel else keypoints, joints_deg, keep_frames)
    make = partial(FramePlanner, calibration, config, base, keypoints, joints_deg, keep_frames) if parallel else (
        lambda: local)
    results = map_ordered(make, list(enumerate(samples)), workers, address, desc="dry-run", unit="frame",
                          progress=progress)
    return results, local.robot, local.planner


class RecordedFrame:
    """A frame of a RealSense recording, shaped like a dataset sample (no labels, no joints)."""

    def __init__(self, index: int, frame):
        self.file_name = f"frame {index}"
        self.extra: dict = {}
        self.nodes = ()
        self._frame = frame

    def load_frame(self):
        return self._frame


def recording_frames(path, limit: int | None = None) -> list:
    """Frames of a ``.bag`` / ``.db3`` recording through pyrealsense2 (depth aligned to colour)."""
    from harvest.camera.interface import CameraError
    from harvest.camera.realsense import RealSenseCamera

    cam = RealSenseCamera(recording=path)
    cam.start()
    frames = []
    try:
        while limit is None or len(frames) < limit:
            try:
                frames.append(RecordedFrame(len(frames), cam.capture()))
            except CameraError:
                break  # the end of the recording
    finally:
        cam.stop()
    return frames


def run(args) -> int:
    from pathlib import Path

    from calibration.result import load_result
    from harvest.cell import calibration_problems, check_plausible, load_cell_config, make_keypoint_source
    from harvest.cli import wrap
    from harvest.commands.common import OutputFolder, finish, joints_deg
    from harvest.cycle import summarize
    from harvest.interop.options import bag_settings_from_args, recording_from_args
    from harvest.interop.rosbag_input import is_rosbag2, read_bag
    from harvest.parallel import check_workers
    from harvest.report import write_report
    from harvest_core.errors import InputError
    from perception.dataset import Dataset

    folder = OutputFolder(args.out, args.overwrite, ("report.md", "report.json"), "harvest dry-run")
    folder.check()
    recording = recording_from_args(args)
    workers = check_workers(args.workers, args.address)
    config, base = load_cell_config(args.config, force=args.force)
    calibration = load_result(args.calibration)
    check_plausible(calibration_problems(calibration, args.calibration), "the calibration", args.force)
    q_deg = args.joints_deg
    if q_deg is not None:
        joints_deg(q_deg, "--joints-deg", args.force)
    if is_rosbag2(args.dataset):
        if args.keypoints == "annotations":
            raise InputError("a rosbag2 recording has no labels: use --keypoints detector")
        from harvest.robot import RobotModel

        dataset = read_bag(args.dataset, bag_settings_from_args(args), args.limit,
                           robot=RobotModel.load(config.planning.robot))
    elif Path(args.dataset).suffix in (".bag", ".db3"):
        if args.keypoints == "annotations":
            raise InputError("a RealSense recording has no labels: use --keypoints detector")
        dataset = recording_frames(args.dataset, args.limit)
    else:
        dataset = Dataset.open(args.dataset)
    samples = list(dataset)[: args.limit] if args.limit else list(dataset)
    if not samples:
        raise InputError(f"{args.dataset} holds no frames: nothing to dry-run")
    if calibration.mounting == "eye_in_hand" and q_deg is None:
        without = sum("q_deg" not in s.extra for s in samples)
        if without == len(samples):
            raise InputError(f"none of the {len(samples)} frames of {args.dataset} has recorded joints (image extra "
                             f"q_deg, written by record mode), and the eye-in-hand calibration {args.calibration} "
                             "needs the flange pose at capture: pass --joints-deg J1 J2 J3 J4 J5 J6 (the joints at "
                             "capture, in degrees)")
        if without:
            print(wrap(f"note: {without} of {len(samples)} frames have no recorded joints and are not planned "
                       "(bad_input); pass --joints-deg to plan every frame from one pose"))
    if args.keypoints == "annotations":
        keypoints, keypoints_name = "annotations", "annotations"
    else:
        section = config.keypoints.model_copy(update={"source": "detector", **({"weights": args.weights}
                                                                                if args.weights else {})})
        source = make_keypoint_source(section, base)  # loads the weights: bad ones are refused here
        keypoints, keypoints_name = (section if workers > 1 or args.address else source), source.name
    results, robot, planner = dry_run(samples, calibration, config, base, keypoints, q_deg, workers=workers,
                                      address=args.address,
                                      keep_frames=not args.no_pictures or recording is not None)
    for r in results:
        first = r.message.splitlines()[0] if r.message else ""
        print(wrap(f"[{r.index}] {r.target.name}: {r.outcome.value} - {first}"))
    s = summarize(results)
    planned = sum(r.outcome.value == "planned" for r in results)
    summary = {"dataset": str(args.dataset), "calibration": str(args.calibration), "keypoints": keypoints_name,
               "frames": len(results), "planned": planned, "outcomes": s["outcomes"]}
    with folder as out:
        report = write_report(out, "harvest dry-run", results, robot, planner.limits, summary,
                              "Offline: nothing was sent to a robot.", pictures=not args.no_pictures)
    if recording is not None:
        from harvest.interop.mcap_cycle import record_dry_run

        with recording as rec:
            record_dry_run(rec, results, samples, robot, calibration)
        print(f"recording {recording.path} ({recording.path.stat().st_size / 1e6:.1f} MB, Foxglove: Open local file)")
    print(f"{planned}/{len(results)} frames planned; report {report}")
    return finish([(f"[{r.index}] {r.target.name}", f"{r.outcome.value}: {r.message}") for r in results
                   if r.outcome.value != "planned"], len(results), "frames")
