"""The values the hand-eye refinement takes and gives: a sample (:class:`Observation`), the
noise settings it starts from, and the :class:`RefinedSolution` with its noise estimate,
rejected samples and held-out check (the solver is :func:`calibration.refine.refine`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest_core.errors import InputError
from harvest_core.transforms import Transform


@dataclass(frozen=True)
class Observation:
    """One sample: flange pose ``X_B_T``, PnP board pose ``X_C_G`` and (optionally) the
    detected corners: board points (N, 3) [m] and pixels (N, 2) [px]."""

    X_B_T: Transform
    X_C_G: Transform
    points_G: np.ndarray | None = None
    corners_px: np.ndarray | None = None
    name: str = ""


@dataclass(frozen=True)
class NoiseSettings:
    """Starting values and bounds of the noise levels (see ``configs/calibration/solve.yaml``).

    ``robot_sigma_*`` ``None``: the robot poses are taken as exact (no robot noise term).
    """

    corner_sigma_px: float = 0.2
    corner_sigma_bounds_px: tuple[float, float] = (0.005, 3.0)
    robot_sigma_mm: float | None = 0.03
    robot_sigma_deg: float = 0.01
    robot_sigma_bounds_mm: tuple[float, float] = (0.002, 5.0)
    robot_sigma_bounds_deg: tuple[float, float] = (0.0005, 1.0)
    board_pose_scale_bounds: tuple[float, float] = (1.0, 100.0)
    camera_sigma: tuple[float, float] = (0.005, 0.002)
    """Pose mode only: board-pose noise (m, rad) per axis as a starting value."""
    estimate: bool = True

    def __post_init__(self) -> None:
        vals = [self.corner_sigma_px, *self.corner_sigma_bounds_px, self.robot_sigma_deg, *self.robot_sigma_bounds_mm,
                *self.robot_sigma_bounds_deg, *self.board_pose_scale_bounds, *self.camera_sigma]
        if self.robot_sigma_mm is not None:
            vals.append(self.robot_sigma_mm)
        if min(vals) <= 0:
            raise InputError("noise sigmas and their bounds must be positive")
        for lo, hi, name in ((*self.corner_sigma_bounds_px, "corner"), (*self.robot_sigma_bounds_mm, "robot mm"),
                             (*self.robot_sigma_bounds_deg, "robot deg"), (*self.board_pose_scale_bounds, "scale")):
            if lo > hi:
                raise InputError(f"{name} noise bounds must be (low, high), got ({lo}, {hi})")


@dataclass(frozen=True)
class NoiseEstimate:
    """The noise levels the result was weighted with, and how each was obtained."""

    corner_sigma_px: float | None
    """Median over the used images of each image's own corner noise (image mode)."""
    per_image_sigma_px: np.ndarray | None
    robot_sigma_mm: float | None
    robot_sigma_deg: float | None
    board_pose_scale: float
    redundancy: dict[str, float]
    """Share of the redundancy that each variance component has (how well the data fix it)."""
    how: dict[str, str]
    variance_factor: float
    """``sum e^T S^-1 e / r`` at the end (1 when the estimated noise explains the residuals)."""


@dataclass(frozen=True)
class RejectedSample:
    index: int
    name: str
    reason: str
    kind: str = "pose"
    """``pose`` (robot-pose consistency) or ``image`` (corner residual)."""
    statistic: float = float("nan")
    threshold: float = float("nan")


@dataclass(frozen=True)
class HeldOutCheck:
    """Leave-one-out prediction error of the refinement and of the method it started from: each
    used sample's corners predicted from its robot pose by a solution from the others, RMS [px]
    (without images: the board outline [mm])."""

    refined: float
    initial: float
    initial_method: str
    n: int
    kept: str
    """``refined`` or the initial method's name."""
    note: str


@dataclass(frozen=True)
class RefinedSolution:
    """The result with per-sample residuals of the samples used, its uncertainty and how it was obtained."""

    mounting: str
    mode: str
    X_camera: Transform
    X_board: Transform
    initial_method: str
    used: tuple[int, ...]
    rejected: tuple[RejectedSample, ...]
    residual_mm: np.ndarray
    residual_deg: np.ndarray
    reprojection_rms_px: np.ndarray | None
    """Per used image: RMS of the corners about the image's own board pose (detection noise)."""
    std_translation_mm: np.ndarray
    std_rotation_deg: np.ndarray
    board_std_translation_mm: np.ndarray
    board_std_rotation_deg: np.ndarray
    cost: float
    robot_corrections_mm_deg: np.ndarray | None = None
    method: str = "refined"
    """``refined``, or the initial method's name when the held-out check kept it."""
    noise: NoiseEstimate | None = None
    pose_statistic: np.ndarray | None = None
    """Per used sample: the leave-one-out consistency statistic ``T_i`` (6 degrees of freedom)."""
    pose_threshold: float = float("nan")
    predicted_rms_px: np.ndarray | None = None
    """Per used image: RMS of the corners about the board pose the calibration predicts from the robot pose."""
    covariance: np.ndarray | None = None
    """12x12: camera (rotation, translation), board (rotation, translation) [rad, m]."""
    uncertainty_note: str = ""
    heldout: HeldOutCheck | None = None
    jackknife_std_translation_mm: np.ndarray | None = None
    jackknife_std_rotation_deg: np.ndarray | None = None
    warnings: tuple[str, ...] = field(default_factory=tuple)

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.residual_mm**2)))

    @property
    def rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.residual_deg**2)))

    @property
    def rms_px(self) -> float | None:
        if self.reprojection_rms_px is None:
            return None
        return float(np.sqrt(np.mean(self.reprojection_rms_px**2)))
