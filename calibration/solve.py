"""From samples to a calibration: detect, PnP, every OpenCV method, best by residual, refine.

:func:`solve_observations` works on poses (and corners if there are images);
:func:`solve_folder` runs the whole chain on a sample folder written by
:class:`calibration.samples.SampleWriter`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import field_validator

from calibration.board import BoardConfig
from calibration.detect import BoardDetector
from calibration.errors import BoardNotFoundError, TooFewSamplesError
from calibration.handeye import ALL_METHODS, MIN_SAMPLES, HandEyeSolution, check_samples, solve_all_methods
from calibration.refine import refine
from calibration.refine_types import NoiseSettings, Observation, RefinedSolution
from calibration.samples import SampleSet, load_samples
from harvest_core.camera import CameraIntrinsics
from harvest_core.config import ConfigModel, load_config
from harvest_core.errors import ConfigError, InputError
from harvest_core.transforms import Transform


class SolveConfig(ConfigModel):
    """How to solve (``configs/calibration/solve.yaml``). Noise levels are estimated from the
    data; the values here are where the estimate starts and the bounds it stays within."""

    methods: list[str] = list(ALL_METHODS)
    refine: bool = True
    estimate_noise: bool = True
    """Estimate the noise levels from the data (false: weigh with the values below as they are)."""
    corner_sigma_px: float = 0.2
    corner_sigma_bounds_px: tuple[float, float] = (0.005, 3.0)
    robot_sigma_mm: float | None = 0.03
    """Robot pose noise per axis (start of the estimate); ``null`` trusts the robot poses exactly."""
    robot_sigma_deg: float = 0.01
    robot_sigma_bounds_mm: tuple[float, float] = (0.002, 5.0)
    robot_sigma_bounds_deg: tuple[float, float] = (0.0005, 1.0)
    board_pose_scale_bounds: tuple[float, float] = (1.0, 100.0)
    """Bounds of the factor on each image's board-pose covariance (errors its corners share)."""
    outlier_alpha: float = 0.001
    """Significance of the per-sample robot-pose consistency test (chi-square/F with 6 degrees of freedom)."""
    image_outlier_factor: float = 3.0
    """An image whose corner noise is above this times the median (and 3.5 robust sigma above it) is rejected ..."""
    image_outlier_min_px: float = 0.5
    """... if its corner noise is also above this (a noisier image is only weighted less)."""
    max_rejected_fraction: float = 0.34
    heldout_check: bool = True
    """Compare the refinement with the method it starts from on held-out samples (leave-one-out
    reprojection from the robot pose); keep the starting method if it predicts them better ..."""
    heldout_margin_se: float = 1.0
    """... by more than this many standard errors of the difference (0: whenever it is lower)."""
    max_pnp_rms_px: float = 2.0
    """A view whose own PnP reprojection RMS is above this is skipped (bad detection)."""
    min_recommended_samples: int = 8
    """Fewer usable samples than this give a warning (the solve still runs from 3)."""

    @field_validator("methods")
    @classmethod
    def _known(cls, v: list[str]) -> list[str]:
        bad = [m for m in v if m not in ALL_METHODS]
        if bad or not v:
            raise ValueError(f"unknown methods {bad}; choose from {', '.join(ALL_METHODS)}")
        return v

    @field_validator("outlier_alpha")
    @classmethod
    def _alpha(cls, v: float) -> float:
        if not 0 < v < 0.5:
            raise ValueError("outlier_alpha is a significance level in (0, 0.5), e.g. 0.001")
        return v

    @property
    def robot_sigma(self) -> tuple[float, float] | None:
        if self.robot_sigma_mm is None:
            return None
        return self.robot_sigma_mm * 1e-3, np.deg2rad(self.robot_sigma_deg)

    def noise(self, camera_sigma: tuple[float, float] = (0.005, 0.002)) -> NoiseSettings:
        try:
            return NoiseSettings(
                corner_sigma_px=self.corner_sigma_px, corner_sigma_bounds_px=self.corner_sigma_bounds_px,
                robot_sigma_mm=self.robot_sigma_mm, robot_sigma_deg=self.robot_sigma_deg,
                robot_sigma_bounds_mm=self.robot_sigma_bounds_mm, robot_sigma_bounds_deg=self.robot_sigma_bounds_deg,
                board_pose_scale_bounds=self.board_pose_scale_bounds, camera_sigma=camera_sigma,
                estimate=self.estimate_noise)
        except InputError as exc:
            raise ConfigError(f"solve config: {exc}") from None


def load_solve_config(name_or_path: str | Path = "solve") -> SolveConfig:
    return load_config(SolveConfig, name_or_path, "calibration")


@dataclass(frozen=True)
class CalibrationOutcome:
    """Every method's solution (best first), the refined one, and what was left out."""

    mounting: str
    observations: tuple[Observation, ...]
    initial: tuple[HandEyeSolution, ...]
    refined: RefinedSolution | None
    skipped: tuple[tuple[str, str], ...] = field(default_factory=tuple)
    failed: tuple[tuple[str, str], ...] = field(default_factory=tuple)
    """Methods that could not run, with the reason."""
    warnings: tuple[str, ...] = field(default_factory=tuple)
    intrinsics: CameraIntrinsics | None = None
    intrinsics_source: str = ""

    @property
    def X_camera(self) -> Transform:
        return self.refined.X_camera if self.refined else self.initial[0].X_camera

    @property
    def X_board(self) -> Transform:
        return self.refined.X_board if self.refined else self.initial[0].X_board

    @property
    def method(self) -> str:
        return self.refined.method if self.refined else self.initial[0].method


def observe(
    sample_set: SampleSet, config: SolveConfig | None = None, progress: bool = False
) -> tuple[list[Observation], list[tuple[str, str]]]:
    """Detect the board and its pose in every sample; returns (observations, skipped)."""
    config = config or SolveConfig()
    from tqdm import tqdm

    detector = BoardDetector(sample_set.session.board)
    intr = sample_set.intrinsics
    obs, skipped = [], []
    for s in tqdm(sample_set.samples, desc="detecting board", unit="image", disable=not progress):
        try:
            det = detector.detect(s.image())
            pose = detector.pose(det, intr)
        except BoardNotFoundError as exc:
            skipped.append((s.name, str(exc).split(":")[0]))
            continue
        if pose.reprojection_rms_px > config.max_pnp_rms_px:
            skipped.append((s.name, f"board pose reprojection {pose.reprojection_rms_px:.2f} px > {config.max_pnp_rms_px} px"))
            continue
        obs.append(Observation(s.X_B_T, pose.X_C_G, detector.object_points(det), det.corners_px, s.name))
    return obs, skipped


def solve_observations(
    observations: Sequence[Observation],
    mounting: str,
    intrinsics: CameraIntrinsics | None = None,
    board: BoardConfig | None = None,
    config: SolveConfig | None = None,
    camera_sigma: tuple[float, float] = (0.005, 0.002),
    skipped: Sequence[tuple[str, str]] = (),
    intrinsics_source: str = "",
) -> CalibrationOutcome:
    """All methods, best by residual, then (if configured) the refinement.

    ``camera_sigma`` (m, rad) is the starting board-pose noise when there are no images (pose mode)."""
    config = config or SolveConfig()
    obs = list(observations)
    if len(obs) < MIN_SAMPLES:
        why = ""
        if skipped:
            why = f" ({len(skipped)} skipped: " + "; ".join(f"{n}: {r}" for n, r in list(skipped)[:5]) + ")"
        raise TooFewSamplesError(
            f"{len(obs)} usable sample(s){why}; hand-eye calibration needs at least {MIN_SAMPLES} "
            "(15 or more recommended): capture more samples with the whole board in view"
        )
    warnings = []
    if len(obs) < config.min_recommended_samples:
        warnings.append(
            f"only {len(obs)} usable samples (fewer than {config.min_recommended_samples}): the noise estimate, the "
            "outlier tests and the uncertainty rest on few degrees of freedom; collect 15 or more"
        )
    X_B_T = [o.X_B_T for o in obs]
    X_C_G = [o.X_C_G for o in obs]
    check_samples(X_B_T, X_C_G)
    outline = board.outline_G() if board is not None else None
    initial, failed = solve_all_methods(X_B_T, X_C_G, mounting, config.methods, points_G=outline, check=False)
    refined = None
    if config.refine:
        best = initial[0]
        refined = refine(
            obs, mounting, best.X_camera, best.X_board, initial_method=best.method, intrinsics=intrinsics,
            noise=config.noise(camera_sigma), outlier_alpha=config.outlier_alpha,
            image_outlier_factor=config.image_outlier_factor, image_outlier_min_px=config.image_outlier_min_px,
            max_rejected_fraction=config.max_rejected_fraction,
            heldout=config.heldout_check, heldout_margin_se=config.heldout_margin_se,
        )
        warnings += list(refined.warnings)
    return CalibrationOutcome(mounting, tuple(obs), tuple(initial), refined, tuple(skipped),
                              tuple(sorted(failed.items())), tuple(warnings), intrinsics, intrinsics_source)


def solve_folder(
    folder: str | Path,
    config: SolveConfig | None = None,
    fk: Callable[[np.ndarray], Transform] | None = None,
    progress: bool = False,
    intrinsics: str = "auto",
) -> tuple[CalibrationOutcome, SampleSet]:
    """Load, check, detect and solve a sample folder.

    ``intrinsics``: ``auto`` (``FOLDER/intrinsics.yaml`` when it is there, else the session's
    camera), ``session`` or a path; the outcome says which was used and why."""
    from calibration.intrinsics import resolve_intrinsics

    config = config or SolveConfig()
    intr, source = resolve_intrinsics(folder, intrinsics)
    sample_set = load_samples(folder, fk=fk, intrinsics=intr, intrinsics_source=source)
    obs, skipped = observe(sample_set, config, progress)
    outcome = solve_observations(
        obs, sample_set.session.mounting, sample_set.intrinsics, sample_set.session.board, config, skipped=skipped,
        intrinsics_source=source,
    )
    return outcome, sample_set
