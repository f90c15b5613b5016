"""What a cell config (``configs/cells/*.yaml``) may say: its sections, their keys and units.

Decides whether a config is well formed: every key known, of the right type and range, and
in the unit its name says (``_m``, ``_mm``, ``_deg``, ``_s``); a key with the right name but
another unit (``view_distance_mm`` where ``view_distance_m`` is meant) is reported as a unit
mistake (:func:`check_units`), other unknown keys as unknown. Whether the values are
plausible is :mod:`harvest.plausible`'s to decide; loading and building is :mod:`harvest.cell`'s.

Sections::

    camera:      kind simulated | realsense | dataset (+ noise, image_scale, serial, recording,
                 dataset, record_to)
    arm:         kind simulated | ur_rtde (+ model, host, start_emulator, realtime)
    calibration: file (a hand-eye result file of ``harvest calibrate solve``)
    keypoints:   source detector | ground_truth (oracle: the simulated camera's truth),
                 weights, detector_config, min_score, confirm_below_score
    perception:  method paper | improved, max_residual_mm, min_points, viewpoints,
                 second_view, view_distance_m, view_offset_deg
    planning:    robot, cutter, speed_fraction, floor_z_m, cut_distance_mm, drop_deg
    scan:        kind joints (poses_deg: scan configurations) | sim_row (the synthetic row)
    sim:         greenhouse_seed, nodes, row_distance_m, base_below_node_m, X_T_C (the true
                 camera mount of the simulated cell; default :func:`default_X_T_C`)
    log:         path (JSON lines, one per cycle)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from harvest_core.config import ConfigModel
from harvest_core.errors import ConfigError
from harvest_core.transforms import Transform, rotation_from_rotvec

UNIT_SUFFIXES = {"_m": "metres", "_mm": "millimetres", "_deg": "degrees", "_rad": "radians", "_s": "seconds",
                 "_ms": "milliseconds", "_px": "pixels", "_m_s": "m/s", "_hz": "hertz"}
REPO = Path(__file__).resolve().parent.parent


class CellConfigError(ConfigError):
    """The cell config is invalid (names the key and what to write instead)."""


# ---------------------------------------------------------------------------- the model
class CameraSection(ConfigModel):
    kind: Literal["simulated", "realsense", "dataset"] = "simulated"
    mounting: Literal["eye_in_hand", "eye_to_hand"] = "eye_in_hand"
    noise: Literal["l515", "d435", "ideal"] = "l515"
    """simulated camera's depth noise model"""
    image_scale: float = Field(0.5, gt=0.05, le=1.0)
    """simulated camera: the L515's 1280x720 colour intrinsics scaled by this"""
    serial: str | None = None
    recording: str | None = None
    """realsense: play back a .bag/.db3 recording instead of a live device"""
    dataset: str | None = None
    record_to: str | None = None
    """record mode: every capture is also saved in our dataset format here (a new folder)"""
    record_overwrite: bool = False
    """replace an earlier recording in ``record_to`` (default: refuse, before anything moves)"""


class ArmSection(ConfigModel):
    kind: Literal["simulated", "ur_rtde"] = "simulated"
    model: str = "ur5e"
    host: str = "127.0.0.1"
    start_emulator: bool = False
    """ur_rtde only: start the loopback UR emulator (``harvest ur-emulator``) on ``host``"""
    realtime: bool = False
    """simulated only: follow the wall clock (False: as fast as the CPU allows)"""
    stream_watchdog_hz: float = Field(50.0, ge=1.0, le=500.0)
    """ur_rtde only: while streaming, the controller stops the robot when no command came for
    1/this seconds (the control script's RTDE watchdog)"""
    stall_timeout_s: float = Field(0.025, gt=0.0, le=2.0)
    """ur_rtde only: no new robot state for this long counts as a lost connection (a real
    controller sends every 2 ms; a loopback emulator on a busy machine needs more)"""
    rt_priority: int | None = Field(None, ge=1, le=99)
    """ur_rtde only: run the client's stream under SCHED_FIFO at this priority (needs root or
    CAP_SYS_NICE; skipped without it). Measured here: SCHED_FIFO keeps the longest state gap near
    6 ms, which the 25 ms stall timeout and a 50 Hz watchdog fit; without it, under load, budget
    ``harvest.arm.realtime.stream_budgets(False)`` (200 ms, 5 Hz)"""


class CalibrationSection(ConfigModel):
    file: str
    """hand-eye result file (``harvest calibrate solve``); relative paths: to the config file"""


class KeypointSection(ConfigModel):
    source: Literal["detector", "ground_truth"] = "detector"
    weights: str = "models/detector_light.pt"
    """detector run folder or weights file (local file only)"""
    detector_config: str | None = None
    min_score: float = Field(0.5, ge=0.0, le=1.0)
    """detections below this confidence ask for a second view"""
    confirm_below_score: float | None = Field(None, ge=0.0, le=1.0)
    """a trusted view whose detection scored below this is cut on only when another trusted
    view agrees with it (``perception.confirm_tolerance_mm`` / ``confirm_angle_deg``), or a
    view at or above it replaces it: the detector's less confident estimates that pass every
    trust rule are where its cuts out of tolerance come from. On a fixed camera (one view), or
    with ``perception.second_view`` off, such a view is never cut. null: one trusted view
    suffices (the detector source only; the scale is the detector's own)"""

    @model_validator(mode="after")
    def _confirm_above_min(self) -> KeypointSection:
        if self.confirm_below_score is not None and self.confirm_below_score <= self.min_score:
            raise ValueError(f"keypoints.confirm_below_score ({self.confirm_below_score}) must be above "
                             f"keypoints.min_score ({self.min_score}): below min_score a view is not trusted at all; "
                             "raise it, or set it to null to cut on one trusted view")
        return self


class PerceptionSection(ConfigModel):
    method: Literal["paper", "improved"] = "improved"
    max_residual_mm: float = Field(4.0, gt=0)
    """3D fit residual above this asks for a second view"""
    min_points: int = Field(12, ge=1)
    max_peduncle_mm: float = Field(90.0, gt=0)
    """an estimated N..P longer than this is implausible (an occluder or background in the fit)"""
    max_out_of_plane_deg: float = Field(40.0, gt=0, le=90.0)
    """the peduncle pointing this far out of the image plane: a poor view of the node (V1 sees it
    flat), unless its depth leaves N continuously (``slanted_peduncle_deg``)"""
    slanted_peduncle_deg: float | None = Field(60.0, gt=0, le=90.0)
    """(improved method) up to this far out of the image plane a peduncle is still trusted when
    at least ``min_connected_share`` of its band is depth-connected to N
    (``LineQuality.connected``): a slanted peduncle whose depth leaves the node continuously is
    measured as well as one across the image, while a fit that slants because it lies on an
    occluder jumps away from N's depth (its connected share is near 0). null: none beyond
    ``max_out_of_plane_deg``"""
    min_connected_share: float = Field(0.3, ge=0.0, le=1.0)
    min_peduncle_image_mm: float = Field(10.0, ge=0.0)
    """N..P across the image shorter than this (at N's depth) is a peduncle seen end-on: its depth
    profile cannot be told from this view (the few pixels between N and P see the stem)"""
    max_stem_tilt_deg: float = Field(30.0, gt=0, le=90.0)
    """an estimated stem (D..U) tilted further from vertical is implausible"""
    max_see_through: float = Field(0.2, ge=0.0, le=1.0)
    """(improved method) a fitted stem half or peduncle along which more than this share of the
    pixels see a surface well behind the fitted tube is not trusted: the camera looks through
    where the fit put the tube, so the fit lies on an occluder in front of the node"""
    max_behind_mm: float = Field(5.0, gt=0)
    """(improved method) N or P whose pixels see nothing nearer than this far behind the fitted
    tube is not trusted: a keypoint sees its own tube or an occluder, never what lies behind"""
    viewpoints: list[Literal["V1", "V2", "V3", "V4", "V5"]] = Field(default_factory=lambda: ["V2", "V1"])
    """preferred viewpoints, best first (the paper: V1 canonical and V2 higher best, V5 right worst)"""
    second_view: bool = True
    max_views: int = Field(3, ge=1, le=6)
    """views per node at most (the scan view included) while the estimate is not trusted"""
    confirm_view: bool = False
    """cut only when a second trusted view agrees with the first (N within
    ``confirm_tolerance_mm``, peduncle within ``confirm_angle_deg``): catches occluders that
    fool one view, at the cost of one more view per node"""
    confirm_tolerance_mm: float = Field(12.0, gt=0)
    confirm_angle_deg: float = Field(25.0, gt=0, le=90.0)
    view_distance_m: float = Field(0.5, ge=0.25, le=1.2)
    view_offset_deg: float = Field(45.0, ge=0.0, le=80.0)
    max_aim_offset_mm: float | None = Field(300.0, gt=0.0)
    """an estimated N farther than this from where the camera was aimed (the scan's aim point,
    or the node a second view looks at) is another row's node or no node at all: not trusted,
    never cut. At 300 mm a neighbour on the same plant (150-250 mm away) may still be cut; where
    the scan aims from a row map good to a centimetre or two, set it just above the estimates'
    own spread (the simulated cell, whose map is exact: 30 mm, twice the 99th percentile) and
    the cycle cuts the node it was sent to or none (not a neighbour, nor a leaf node 50 mm up
    the stem). null: no check. Applies where the depth gate does."""
    max_pick_offset_mm: float | None = Field(80.0, gt=0.0)
    """a detection whose N lies farther than this across the image from where the camera was
    aimed (measured at the aimed depth) is another node, a neighbour on the same plant
    (~150-250 mm away) or a leaf node beside it, and is not chosen: the cycle cuts the node
    it was sent to or none. null: any detection may be chosen. Applies where the depth gate
    does."""
    max_depth_offset_m: float | None = Field(0.2, gt=0.0)
    """a detection whose N the depth image puts this much nearer or farther than the node the
    camera is aimed at is another row's node (the paper's section 4.2: depth tells the
    background apart) and is not chosen; null: no depth gate. Applies to second views and to
    scan views of ``scan.kind: sim_row`` on an eye-in-hand camera, whose aim is known."""

    @model_validator(mode="after")
    def _slant(self) -> PerceptionSection:
        if self.slanted_peduncle_deg is not None and self.slanted_peduncle_deg < self.max_out_of_plane_deg:
            raise ValueError(f"slanted_peduncle_deg ({self.slanted_peduncle_deg:g}) must be >= max_out_of_plane_deg "
                             f"({self.max_out_of_plane_deg:g}), or null to trust no peduncle beyond it")
        return self


class PlanningSection(ConfigModel):
    robot: str = "ur5e"
    cutter: str = "default"
    speed_fraction: float = Field(1.0, gt=0.0, le=1.0)
    floor_z_m: float = Field(-0.6, le=0.0)
    """lowest obstacle-free height in the base frame (the trolley / floor) [m]"""
    cut_distance_mm: float = Field(15.0, ge=3.0, le=60.0)
    drop_deg: list[float] | None = Field(None, min_length=6, max_length=6)
    drop_window_mm: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0], min_length=3, max_length=3)
    """half-sizes [mm] (x, y, z in the base frame) of the box around the drop pose's TCP where the
    cutter may release the truss: the crate's opening less a margin for the truss. The arm then
    drops where the way on to the next scan pose is quickest; zeros: always at drop_deg"""
    home_deg: list[float] | None = Field(None, min_length=6, max_length=6)

    @model_validator(mode="after")
    def _window(self) -> PlanningSection:
        bad = [w for w in self.drop_window_mm if not 0.0 <= w <= 500.0]
        if bad:
            raise ValueError(f"drop_window_mm must be 3 half-sizes between 0 and 500 mm (the crate's opening around "
                             f"the drop pose's TCP), got {self.drop_window_mm}")
        return self


class ScanSection(ConfigModel):
    kind: Literal["joints", "sim_row"] = "joints"
    poses_deg: list[list[float]] = Field(default_factory=list)
    """scan configurations [deg], one per scan target (kind joints)"""

    @model_validator(mode="after")
    def _poses(self) -> ScanSection:
        if self.kind == "joints" and not self.poses_deg:
            raise ValueError("scan.kind joints needs scan.poses_deg (a list of 6 joint angles in degrees)")
        for p in self.poses_deg:
            if len(p) != 6:
                raise ValueError(f"each scan pose needs 6 joint angles [deg], got {len(p)}")
        return self


class PoseSection(ConfigModel):
    translation_m: list[float] = Field(..., min_length=3, max_length=3)
    rotvec_deg: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0], min_length=3, max_length=3)

    def transform(self) -> Transform:
        return Transform.from_rotvec(np.radians(self.rotvec_deg), self.translation_m)


class SimSection(ConfigModel):
    greenhouse_seed: int = 1
    scene: str | None = None
    """plant preset of the synthetic greenhouse: a name in configs/sim/ (default, stress, paper)
    or a YAML path; null: the built-in default (= default and stress)"""
    nodes: int = Field(5, ge=1, le=200)
    """how many nodes of the harvest row to visit (sorted along the row)"""
    first_node: int = Field(0, ge=0)
    """start at this node of the row (0 = the first along +x)"""
    row_distance_m: float = Field(0.65, ge=0.3, le=1.2)
    """horizontal distance from the robot base to the row at each stop of the trolley"""
    base_below_node_m: float = Field(0.3, ge=-0.3, le=0.8)
    """the lift puts the base this far below the node it scans for"""
    X_T_C: PoseSection | None = None
    """true camera mount, eye-in-hand (default: the mount of the shipped sim calibration)"""
    X_B_C: PoseSection | None = None
    """true fixed camera pose on the trolley, eye-to-hand (default: harvest.simworld.default_X_B_C)"""
    calibration_error_mm: float = Field(0.0, ge=0.0, le=50.0)


class LogSection(ConfigModel):
    path: str = "logs/cycles.jsonl"


class CellConfig(ConfigModel):
    name: str = "cell"
    camera: CameraSection = Field(default_factory=CameraSection)
    arm: ArmSection = Field(default_factory=ArmSection)
    calibration: CalibrationSection
    keypoints: KeypointSection = Field(default_factory=KeypointSection)
    perception: PerceptionSection = Field(default_factory=PerceptionSection)
    planning: PlanningSection = Field(default_factory=PlanningSection)
    scan: ScanSection
    sim: SimSection = Field(default_factory=SimSection)
    log: LogSection = Field(default_factory=LogSection)

    @model_validator(mode="after")
    def _consistent(self) -> CellConfig:
        if self.keypoints.source == "ground_truth" and self.camera.kind != "simulated":
            raise ValueError("keypoints.source ground_truth needs the simulated camera (it reads the scene's truth)")
        if self.scan.kind == "sim_row" and self.camera.kind != "simulated":
            raise ValueError("scan.kind sim_row needs camera.kind simulated")
        if self.arm.start_emulator and self.arm.kind != "ur_rtde":
            raise ValueError("arm.start_emulator needs arm.kind ur_rtde")
        return self


# ---------------------------------------------------------------------------- unit checks
def _split_unit(key: str) -> tuple[str, str]:
    for suffix in sorted(UNIT_SUFFIXES, key=len, reverse=True):
        if key.endswith(suffix):
            return key[: -len(suffix)], suffix
    return key, ""


def check_units(data: Any, model: type[ConfigModel], where: str = "") -> list[str]:
    """Messages for keys whose stem matches a known key but whose unit suffix differs."""
    problems = []
    if not isinstance(data, dict):
        return problems
    fields = model.model_fields
    for key, value in data.items():
        path = f"{where}{key}"
        if key in fields:
            ann = fields[key].annotation
            sub = ann if isinstance(ann, type) and issubclass(ann, ConfigModel) else None
            if sub is None:
                for arg in getattr(ann, "__args__", ()):
                    if isinstance(arg, type) and issubclass(arg, ConfigModel):
                        sub = arg
            if sub is not None:
                problems += check_units(value, sub, f"{path}.")
            continue
        stem, unit = _split_unit(str(key))
        for known in fields:
            kstem, kunit = _split_unit(known)
            if kstem == stem and kunit != unit:
                given = UNIT_SUFFIXES.get(unit, "no unit")
                problems.append(f"{path}: wrong unit ({given}); this key is {where}{known} in "
                                f"{UNIT_SUFFIXES.get(kunit, 'no unit')} -- convert the value and rename the key")
    return problems


def default_X_T_C() -> Transform:
    """The simulated cell's camera mount X_T_C (``sim.X_T_C`` when not given): optical axis
    along the flange's z (the cutter's direction), turned 180 deg about it so that the image
    is upright at the planner's scan configuration; 70 mm off the flange axis (above the
    cutter), 30 mm in front of the flange."""
    return Transform(rotation_from_rotvec([0.0, 0.0, np.pi]), [0.0, 0.07, 0.03])
