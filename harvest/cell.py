"""The cell a config builds: camera, arm, calibration, keypoint source, 3D stage, planner,
scan targets and log.

Everything is validated (:mod:`harvest.cell_config`: keys and units; :mod:`harvest.plausible`:
values that look like another unit or lie outside the workspace, refused unless ``force``),
and every file the cell needs (calibration, detector weights) is loaded, and one preflight
frame is captured, **before** the arm is connected or moves, so a bad input never leads to a
robot command.

The config's schema, the plausibility checks and the scan targets live in their own modules
and are named here too (``from harvest.cell import load_cell_config, CellConfigError, ...``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harvest.cell_config import (
    REPO,
    UNIT_SUFFIXES,
    ArmSection,
    CalibrationSection,
    CameraSection,
    CellConfig,
    CellConfigError,
    KeypointSection,
    LogSection,
    PerceptionSection,
    PlanningSection,
    PoseSection,
    ScanSection,
    SimSection,
    check_units,
    default_X_T_C,
)
from harvest.plausible import (
    FORCE_HINT,
    MAX_FLOOR_DEPTH_M,
    MAX_LENGTH_M,
    MAX_MOUNT_M,
    RADIANS_MAX_DEG,
    ImplausibleValueError,
    calibration_problems,
    check_plausible,
    config_problems,
    looks_like_radians,
    radians_problem,
    workspace_problem,
)
from harvest.targets import ScanTarget
from harvest_core.config import find_config, read_yaml, validate
from harvest_core.errors import HarvestError

__all__ = ["FORCE_HINT", "MAX_FLOOR_DEPTH_M", "MAX_LENGTH_M", "MAX_MOUNT_M", "RADIANS_MAX_DEG", "REPO",
           "UNIT_SUFFIXES", "ArmSection", "CalibrationSection", "CameraSection", "Cell", "CellConfig",
           "CellConfigError", "ImplausibleValueError", "KeypointSection", "LogSection", "PerceptionSection",
           "PlanningSection", "PoseSection", "ScanSection", "ScanTarget", "SimSection", "build_cell",
           "calibration_problems", "check_plausible", "check_units", "config_problems", "default_X_T_C",
           "load_cell_config", "looks_like_radians", "make_arm", "make_camera", "make_keypoint_source",
           "radians_problem", "workspace_problem"]


def _resolve(path: str | None, base: Path) -> Path | None:
    if path is None:
        return None
    p = Path(path).expanduser()
    if p.is_absolute():
        return p
    for root in (base, REPO, Path.cwd()):
        if (root / p).exists():
            return (root / p).resolve()
    return (base / p).resolve()


def load_cell_config(name_or_path: str | Path, force: bool = False) -> tuple[CellConfig, Path]:
    """Find, unit-check, validate and plausibility-check a cell config (``force``: accept values
    that look like another unit); returns it and its folder (for relative paths)."""
    path = find_config(name_or_path, "cells")
    data = read_yaml(path)
    problems = check_units(data, CellConfig)
    if problems:
        raise CellConfigError(f"cell config {path} is invalid:\n  - " + "\n  - ".join(problems))
    config = validate(CellConfig, data, str(path))
    check_plausible(config_problems(data, config), f"cell config {path}", force)
    return config, path.resolve().parent


# ---------------------------------------------------------------------------- the cell
@dataclass
class Cell:
    """Everything a harvest run needs, built and checked (nothing connected yet)."""

    config: CellConfig
    camera: Any
    arm: Any
    calibration: Any
    keypoints: Any
    robot: Any
    planner: Any
    targets: list[ScanTarget]
    q_drop: np.ndarray
    q_home: np.ndarray
    log_path: Path
    world: Any = None
    """harvest.simworld.SimWorld for simulated cells (truth for benchmarks), else None"""
    emulator: Any = None
    closers: list = field(default_factory=list)
    calibration_file: Path | None = None

    def close(self) -> None:
        for fn in reversed(self.closers):
            try:
                fn()
            except Exception:  # noqa: BLE001 - closing must go on
                pass
        self.closers.clear()


def build_cell(config: CellConfig, base_dir: Path | str = ".", *, log_path: str | Path | None = None,
               keypoint_source: str | None = None, weights: str | None = None, nodes: int | None = None,
               arm=None, camera=None, preflight: bool = True, force: bool = False) -> Cell:
    """Build the cell: load calibration and weights, make camera and arm objects, the
    planner and the scan targets; capture one preflight frame (depth checked). The arm is
    created but NOT connected (``HarvestCycle.run`` connects it). Overrides: ``keypoint_source``,
    ``weights``, ``nodes`` (sim), ``arm``/``camera`` objects (tests). A calibration, scan, drop or
    home pose that looks wrong (:func:`calibration_problems`, :func:`workspace_problem`) is
    refused unless ``force``."""
    from calibration.result import load_result
    from harvest.planning.cut_search import CutSettings
    from harvest.planning.plan import Planner, PlanSettings
    from harvest.planning.workspace import drop_configuration, scan_configuration
    from harvest.robot import RobotModel

    base = Path(base_dir)
    updates = {}
    if keypoint_source is not None:
        updates["source"] = keypoint_source
    if weights is not None:
        updates["weights"] = weights
    if updates:
        config = config.model_copy(update={"keypoints": config.keypoints.model_copy(update=updates)})
    if nodes is not None:
        config = config.model_copy(update={"sim": config.sim.model_copy(update={"nodes": nodes})})
    # 1. calibration (before anything else: without it no pose means anything)
    calib_path = _resolve(config.calibration.file, base)
    calibration = load_result(calib_path)
    if calibration.mounting != config.camera.mounting:
        raise CellConfigError(f"the calibration {calib_path} is {calibration.mounting} but camera.mounting is "
                              f"{config.camera.mounting}; use the matching calibration file")
    # 2. keypoint source
    keypoints = make_keypoint_source(config.keypoints, base)
    # 3. robot model and planner
    robot = RobotModel.load(config.planning.robot, cutter=config.planning.cutter)
    cut = CutSettings(cut_distance_m=config.planning.cut_distance_mm / 1000)
    planner = Planner(robot, PlanSettings(speed_fraction=config.planning.speed_fraction,
                                          floor_z_m=config.planning.floor_z_m, cut=cut,
                                          drop_window_m=tuple(w / 1e3 for w in config.planning.drop_window_mm)))
    q_drop = np.radians(config.planning.drop_deg) if config.planning.drop_deg else drop_configuration(robot)
    q_home = np.radians(config.planning.home_deg) if config.planning.home_deg else scan_configuration(robot)
    problems = calibration_problems(calibration, calib_path)
    poses = [("planning.drop_deg", q_drop), ("planning.home_deg", q_home)]
    if config.scan.kind == "joints":
        poses += [(f"scan.poses_deg[{i}]", np.radians(p)) for i, p in enumerate(config.scan.poses_deg)]
    problems += [m for where, q in poses if (m := workspace_problem(where, q, robot, planner.checker))]
    check_plausible(problems, "the cell", force)
    if arm is None and config.arm.start_emulator:
        from harvest.ur_emulator.process import check_address_free

        check_address_free(config.arm.host)  # before the world is built: a busy address is known at once
    # 4. world, camera, arm, targets
    world = None
    closers: list = []
    if config.camera.kind == "simulated":
        from harvest.simworld import SimWorld

        world = SimWorld.build(config, robot, calibration)
    emulator = None
    if arm is None:
        if config.arm.start_emulator:
            from harvest.ur_emulator.process import EmulatorProcess

            emulator = EmulatorProcess(config.arm.host, unlock_delay_s=0.5, q0=q_home, robot=config.arm.model).start()
            closers.append(emulator.stop)
        arm = make_arm(config.arm)
    if camera is None:
        camera = make_camera(config, base, world, arm, robot)
    if config.scan.kind == "sim_row":
        targets = world.scan_targets(planner.solver, q_home, config.perception)
    else:
        targets = [ScanTarget(f"scan {i}", np.radians(p)) for i, p in enumerate(config.scan.poses_deg)]
    lp = Path(log_path) if log_path is not None else _resolve(config.log.path, Path.cwd())
    cell = Cell(config, camera, arm, calibration, keypoints, robot, planner, targets, q_drop, q_home, lp, world,
                emulator, closers=closers, calibration_file=calib_path)
    # 5. preflight: the camera delivers colour and depth (no arm motion yet)
    if preflight:
        try:
            camera.start()
            cell.closers.append(camera.stop)
            if world is not None:
                world.set_station(targets[0].X_W_B if targets and targets[0].X_W_B is not None else world.X_W_B)
                world.q_preflight = q_home
            getattr(camera, "camera", camera).capture()  # (a recording camera does not save it)
        except HarvestError:
            cell.close()
            raise
    return cell


def make_keypoint_source(section: KeypointSection, base: Path):
    from harvest.cycle.keypoints import DetectorKeypoints, GroundTruthKeypoints

    if section.source == "ground_truth":
        return GroundTruthKeypoints()
    from perception.detector.infer import Detector
    from perception.detector.model import WeightsError

    path = _resolve(section.weights, base)
    if path is None or not path.exists():
        raise WeightsError(f"detector weights {section.weights} not found (looked in {base}, the repository and "
                           "the working folder): train them (`harvest train`), pass --weights PATH, or use "
                           "keypoints.source ground_truth in the simulator")
    cfg = _resolve(section.detector_config, base) if section.detector_config else None
    return DetectorKeypoints(Detector.load(path, cfg, device="cpu"), section.min_score, section.confirm_below_score)


def make_arm(section: ArmSection):
    if section.kind == "simulated":
        from harvest.arm.simulated import SimulatedArm

        return SimulatedArm(section.model, realtime=section.realtime)
    from harvest.arm.isolated import IsolatedURArm  # the ur_rtde client in its own process

    return IsolatedURArm(section.host, section.model, stall_timeout_s=section.stall_timeout_s,
                         stream_watchdog_hz=section.stream_watchdog_hz, rt_priority=section.rt_priority)


def make_camera(config: CellConfig, base: Path, world, arm, robot):
    c = config.camera
    cam = None
    if c.kind == "simulated":
        from harvest.camera.simulated import SimulatedCamera
        from harvest_core.camera import CameraIntrinsics

        intr = CameraIntrinsics.l515_color_1280x720()
        if c.image_scale != 1.0:
            intr = intr.scaled(c.image_scale)
        cam = SimulatedCamera(world.greenhouse, world.camera_pose_source(arm, robot), intr, c.noise,
                              seed=config.sim.greenhouse_seed)
    elif c.kind == "realsense":
        from harvest.camera.realsense import RealSenseCamera

        cam = RealSenseCamera(c.serial, _resolve(c.recording, base))
    else:
        from harvest.camera.dataset_camera import DatasetCamera

        if not c.dataset:
            raise CellConfigError("camera.kind dataset needs camera.dataset (a dataset folder)")
        cam = DatasetCamera(_resolve(c.dataset, base))
    if c.record_to:
        from harvest.camera.interface import RecordingCamera
        from harvest_core.errors import DatasetError

        try:
            cam = RecordingCamera(cam, _resolve(c.record_to, Path.cwd()), overwrite=c.record_overwrite)
        except DatasetError as exc:
            raise CellConfigError(f"record mode: {exc} (camera.record_overwrite: true replaces an earlier "
                                  "recording)") from None
    return cam
