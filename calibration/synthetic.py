"""Synthetic hand-eye data sets and rigs with exact ground truth.

:func:`make_handeye_scene` builds a physically plausible set of robot poses for either mounting
(board kept in view, tilts about several axes); :class:`SyntheticRig` renders what its camera sees
for a flange pose; :func:`write_synthetic_samples` writes a sample folder. The images come from
:mod:`calibration.render` (its names are importable from here too).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.board import BoardConfig
from calibration.render import CameraEffects, RenderOptions, motion_kernel, render_board, render_view
from harvest_core.camera import CameraIntrinsics
from harvest_core.errors import InputError
from harvest_core.transforms import Transform, look_at

__all__ = ["CameraEffects", "HandEyeScene", "Mounting", "RenderOptions", "SyntheticRig", "board_in_view",
           "make_handeye_scene", "make_rig", "motion_kernel", "perturb", "render_board", "render_view",
           "write_synthetic_samples"]

Mounting = str  # "eye_in_hand" | "eye_to_hand"


def board_in_view(board: BoardConfig, intrinsics: CameraIntrinsics, X_C_G: Transform, margin_px: float = 10.0) -> bool:
    """Whether the whole board lies in front of the camera and inside the image."""
    p = X_C_G.apply(board.outline_G())
    if np.any(p[:, 2] <= 0.05):
        return False
    return bool(np.all(intrinsics.contains(intrinsics.project(p), margin_px)))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _rot(axis_angle) -> np.ndarray:
    return Transform.from_rotvec(axis_angle).rotation


@dataclass(frozen=True)
class HandEyeScene:
    """Ground truth of one synthetic set.

    ``X_camera`` is ``X_T_C`` (eye-in-hand) or ``X_B_C`` (eye-to-hand); ``X_board`` is
    ``X_B_G`` (eye-in-hand) or ``X_T_G`` (eye-to-hand); ``X_B_T`` are the true flange poses
    and ``X_C_G`` the true board poses in the camera.
    """

    mounting: str
    X_camera: Transform
    X_board: Transform
    X_B_T: tuple[Transform, ...]
    X_C_G: tuple[Transform, ...]


def make_handeye_scene(
    mounting: Mounting,
    board: BoardConfig,
    intrinsics: CameraIntrinsics,
    n_samples: int,
    rng: np.random.Generator,
    max_tilt_deg: float = 30.0,
) -> HandEyeScene:
    """A random but realistic calibration set: every view sees the whole board."""
    if mounting not in ("eye_in_hand", "eye_to_hand"):
        raise InputError(f"mounting must be eye_in_hand or eye_to_hand, got {mounting!r}")
    c = board.center_G()
    if mounting == "eye_in_hand":
        # camera on the wrist: ~60-100 mm off the flange, looking roughly along tool +Z
        X_T_C = Transform(
            _rot(rng.normal(0, 0.08, 3)) @ _rot([0, 0, rng.uniform(-np.pi, np.pi)]),
            np.array([rng.uniform(-0.06, 0.06), rng.uniform(0.05, 0.10), rng.uniform(0.02, 0.06)]),
        )
        # board lying on a table in front of the robot, rotated about vertical
        X_B_G = Transform(_rot([np.pi, 0, 0]) @ _rot([0, 0, rng.uniform(-np.pi, np.pi)]),
                          np.array([rng.uniform(0.35, 0.55), rng.uniform(-0.2, 0.2), rng.uniform(0.0, 0.05)]))
        target_B = X_B_G.apply(c)
        X_B_T, X_C_G = [], []
        tries = 0
        while len(X_B_T) < n_samples:
            tries += 1
            if tries > 1000 * n_samples:
                raise InputError("could not place the board in view: use a wider camera or a smaller board")
            dist = rng.uniform(0.30, 0.55)
            tilt = np.deg2rad(rng.uniform(5, max_tilt_deg))
            az = rng.uniform(-np.pi, np.pi)
            direction = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
            eye = target_B + dist * direction
            aim = target_B + rng.normal(0, 0.02, 3)
            X_B_C = look_at(eye, aim, roll_rad=rng.uniform(-np.pi, np.pi))
            x_cg = X_B_C.inverse() @ X_B_G
            if not board_in_view(board, intrinsics, x_cg, 20.0):
                continue
            X_B_T.append(X_B_C @ X_T_C.inverse())
            X_C_G.append(x_cg)
        return HandEyeScene(mounting, X_T_C, X_B_G, tuple(X_B_T), tuple(X_C_G))
    # eye-to-hand: fixed camera ~1 m from the workspace; board on the flange
    # printed face outward (board +Z toward the flange), centre ~10 mm in front of the flange
    R_T_G = _rot(rng.normal(0, 0.05, 3)) @ _rot([np.pi, 0, 0]) @ _rot([0, 0, rng.uniform(-np.pi, np.pi)])
    X_T_G = Transform(R_T_G, np.array([0, 0, 0.01]) + rng.normal(0, 0.01, 3) - R_T_G @ c)
    work_B = np.array([rng.uniform(0.35, 0.5), rng.uniform(-0.15, 0.15), rng.uniform(0.3, 0.45)])
    cam_B = work_B + np.array([rng.uniform(0.45, 0.65), rng.uniform(-0.3, 0.3), rng.uniform(0.1, 0.3)])
    X_B_C = look_at(cam_B, work_B, roll_rad=rng.uniform(-0.3, 0.3))
    X_B_T, X_C_G = [], []
    tries = 0
    while len(X_B_T) < n_samples:
        tries += 1
        if tries > 1000 * n_samples:
            raise InputError("could not place the board in view: use a wider camera or a smaller board")
        # board centre anywhere in the central part of the image, 0.45-0.8 m deep, facing the camera, tilted
        u = rng.uniform(0.3, 0.7) * intrinsics.width
        v = rng.uniform(0.3, 0.7) * intrinsics.height
        p_C = intrinsics.deproject(np.array([u, v]), rng.uniform(0.45, 0.8))
        facing = _rot(_unit(rng.normal(0, 1, 3)) * np.deg2rad(rng.uniform(5, max_tilt_deg)))
        R_C_G = facing @ _rot([0, 0, rng.uniform(-np.pi, np.pi)])
        x_cg = Transform(R_C_G, p_C - R_C_G @ c)
        if not board_in_view(board, intrinsics, x_cg, 20.0):
            continue
        X_C_G.append(x_cg)
        X_B_T.append(X_B_C @ x_cg @ X_T_G.inverse())
    return HandEyeScene(mounting, X_B_C, X_T_G, tuple(X_B_T), tuple(X_C_G))


def perturb(X: Transform, rng: np.random.Generator, sigma_m: float, sigma_rad: float) -> Transform:
    """``X`` with Gaussian noise: translation sigma [m] per axis, rotation sigma [rad] per axis."""
    return Transform(_rot(rng.normal(0, sigma_rad, 3)) @ X.rotation, X.translation + rng.normal(0, sigma_m, 3))


@dataclass
class SyntheticRig:
    """A simulated camera and board around a robot: renders what the camera sees for a given
    true flange pose. ``X_camera``/``X_board`` as in :class:`HandEyeScene`."""

    mounting: str
    board: BoardConfig
    intrinsics: CameraIntrinsics
    X_camera: Transform
    X_board: Transform
    rng: np.random.Generator
    options: RenderOptions = RenderOptions()

    def X_C_G(self, X_B_T: Transform) -> Transform:
        if self.mounting == "eye_in_hand":
            return (X_B_T @ self.X_camera).inverse() @ self.X_board
        return self.X_camera.inverse() @ X_B_T @ self.X_board

    def render(self, X_B_T: Transform) -> np.ndarray:
        """The camera image for the true flange pose (grey background if the board is out of view)."""
        x = self.X_C_G(X_B_T)
        if np.any(x.apply(self.board.outline_G())[:, 2] <= 0.05):
            return np.full((self.intrinsics.height, self.intrinsics.width, 3), self.options.background, np.uint8)
        return render_board(self.board, self.intrinsics, x, self.rng, self.options)


def make_rig(
    mounting: str,
    X_B_T0: Transform,
    board: BoardConfig,
    intrinsics: CameraIntrinsics,
    rng: np.random.Generator,
    distance_m: float = 0.55,
) -> SyntheticRig:
    """A rig whose board is centred in view, ``distance_m`` away, at the start pose ``X_B_T0``.

    Eye-in-hand: the camera sits ~70 mm off the flange axis looking along tool +Z (random
    roll), so the board centre is near tool point ``(0, 0.07, distance)``. Eye-to-hand: the
    board is on the flange, centre 10 mm in front of it, and the camera looks at it.
    """
    c = board.center_G()
    if mounting == "eye_in_hand":
        X_T_C = Transform(_rot(rng.normal(0, 0.03, 3)) @ _rot([0, 0, rng.uniform(-np.pi, np.pi)]),
                          np.array([0.0, 0.07, 0.03]) + rng.normal(0, 0.005, 3))
        R_C_G = _rot([0, 0, rng.uniform(-np.pi, np.pi)])
        X_C_G0 = Transform(R_C_G, np.array([0.0, 0.0, distance_m]) - R_C_G @ c)
        return SyntheticRig(mounting, board, intrinsics, X_T_C, X_B_T0 @ X_T_C @ X_C_G0, rng)
    if mounting != "eye_to_hand":
        raise InputError(f"mounting must be eye_in_hand or eye_to_hand, got {mounting!r}")
    R_T_G = _rot([np.pi, 0, 0]) @ _rot([0, 0, rng.uniform(-np.pi, np.pi)])
    X_T_G = Transform(R_T_G, np.array([0, 0, 0.01]) - R_T_G @ c)
    R_C_G = _rot(rng.normal(0, 0.05, 3)) @ _rot([0, 0, rng.uniform(-np.pi, np.pi)])
    X_C_G0 = Transform(R_C_G, np.array([0.0, 0.0, distance_m]) - R_C_G @ c)
    X_B_C = X_B_T0 @ X_T_G @ X_C_G0.inverse()
    return SyntheticRig(mounting, board, intrinsics, X_B_C, X_T_G, rng)


def write_synthetic_samples(
    folder,
    mounting: str,
    n_samples: int,
    rng: np.random.Generator,
    intrinsics: CameraIntrinsics | None = None,
    board: BoardConfig | None = None,
    robot_sigma: tuple[float, float] = (0.0, 0.0),
) -> HandEyeScene:
    """A sample folder of rendered views (as ``harvest calibrate collect`` writes), with the
    robot poses optionally perturbed; returns the ground truth."""
    from calibration.samples import SampleWriter, SessionConfig

    board = board or BoardConfig()
    intrinsics = intrinsics or CameraIntrinsics(1280, 720, 913.7, 913.9, 639.4, 361.2)
    scene = make_handeye_scene(mounting, board, intrinsics, n_samples, rng)
    writer = SampleWriter(folder, SessionConfig(mounting=mounting, camera_name="synthetic",
                                                intrinsics=intrinsics.to_dict(), board=board))
    for xbt, xcg in zip(scene.X_B_T, scene.X_C_G):
        measured = perturb(xbt, rng, *robot_sigma) if robot_sigma[0] or robot_sigma[1] else xbt
        writer.add(render_board(board, intrinsics, xcg, rng), measured)
    return scene
