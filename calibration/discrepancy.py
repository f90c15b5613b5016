"""The refinement's measurement model: each image's board pose and its covariance from the
corners (:func:`measure_board`), and the board-pose discrepancy of every sample as a function
of the unknowns ``(X, Y)``, with its Jacobians and covariance components (:class:`Problem`).

Rotations are perturbed on the right, ``R = R0 exp(w)``; translations additively.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.handeye import rotation_error
from calibration.refine_types import Observation
from harvest_core.camera import CameraIntrinsics
from harvest_core.errors import InputError
from harvest_core.transforms import Transform, rotations_from_rotvecs, rotvecs_from_rotations


# ----------------------------------------------------------------------------- rotations
def transposed(R: np.ndarray) -> np.ndarray:
    return np.swapaxes(R, -1, -2)


# ----------------------------------------------------------------------------- board poses from corners
@dataclass(frozen=True)
class BoardMeasurement:
    """An image's board pose ``X_C_G`` (the corners' least-squares optimum), its covariance
    for unit corner noise ``Q`` (6x6: rotation about the board axes, translation in the
    camera frame) and the image's corner noise ``sigma_px`` with ``dof`` degrees of freedom."""

    X_C_G: Transform
    Q: np.ndarray
    sigma_px: float
    dof: int
    rms_px: float


def _pixel_residuals(intr: CameraIntrinsics, R: np.ndarray, t: np.ndarray, pts: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(m, 3, 3), (m, 3) board poses -> (m, 2K) residuals of the K corners."""
    pc = np.einsum("mij,kj->mki", R, pts) + t[:, None, :]
    m, k = pc.shape[:2]
    flat = pc.reshape(-1, 3).copy()
    flat[:, 2] = np.maximum(flat[:, 2], 1e-6)
    return (intr.project(flat).reshape(m, k, 2) - uv[None]).reshape(m, 2 * k)


def measure_board(obs: Observation, intr: CameraIntrinsics, iterations: int = 3) -> BoardMeasurement:
    """Polish the PnP pose by Gauss-Newton on the corners and return its covariance."""
    pts = np.asarray(obs.points_G, float)
    uv = np.asarray(obs.corners_px, float)
    if len(pts) < 4 or pts.shape != (len(uv), 3):
        raise InputError(f"sample {obs.name}: needs >= 4 corners with matching board points")
    R, t = obs.X_C_G.rotation.copy(), obs.X_C_G.translation.copy()
    h = np.array([1e-6] * 3 + [1e-7] * 3)
    J = r0 = None
    for it in range(iterations + 1):
        d = np.concatenate([np.zeros((1, 6)), np.diag(h), -np.diag(h)])
        Rs = R[None] @ rotations_from_rotvecs(d[:, :3])
        ts = t[None] + d[:, 3:]
        r = _pixel_residuals(intr, Rs, ts, pts, uv)
        r0 = r[0]
        J = ((r[1:7] - r[7:13]) / (2 * h[:, None])).T
        if it == iterations:
            break
        step = np.linalg.lstsq(J, -r0, rcond=None)[0]
        R = R @ rotations_from_rotvecs(step[:3])
        t = t + step[3:]
    dof = max(2 * len(pts) - 6, 1)
    s2 = float(r0 @ r0) / dof
    Q = np.linalg.pinv(J.T @ J)
    rms = float(np.sqrt(np.mean(r0.reshape(-1, 2) ** 2) * 2))
    return BoardMeasurement(Transform(R, t), Q, float(np.sqrt(s2)), dof, rms)


# ----------------------------------------------------------------------------- the problem
@dataclass(frozen=True)
class Pose:
    """A pose inside the solver (no checks: products of proper rotations), as a Transform at the end."""

    rotation: np.ndarray
    translation: np.ndarray

    def transform(self) -> Transform:
        return Transform(self.rotation, self.translation)


def as_pose(X) -> Pose:
    return Pose(np.asarray(X.rotation, float), np.asarray(X.translation, float))


_H = np.array([1e-6] * 3 + [1e-7] * 3)
_H12 = np.concatenate([_H, _H])


class Problem:
    """Board-pose discrepancies of a set of samples as functions of ``(X, Y)``."""

    def __init__(self, mounting: str, R_BT, t_BT, R_Z, t_Z, A: np.ndarray, robot: bool) -> None:
        self.mounting = mounting
        self.R_BT, self.t_BT, self.R_Z, self.t_Z = R_BT, t_BT, R_Z, t_Z
        self.R_Zt = transposed(R_Z)
        self.A = A
        self.robot = robot
        self.n = len(R_BT)

    def subset(self, idx) -> Problem:
        idx = np.asarray(idx, int)
        return Problem(self.mounting, self.R_BT[idx], self.t_BT[idx], self.R_Z[idx], self.t_Z[idx], self.A[idx],
                        self.robot)

    def discrepancy(self, RX, tX, RY, tY, R_BT=None, t_BT=None) -> np.ndarray:
        """Batched over leading dimensions: ``RX`` (m, 3, 3) ... -> (m, n, 6): rotation
        log(R_Z^T R_P) [rad], translation t_P - t_Z [m]. ``R_BT`` (m, n, 3, 3) replaces the robot poses."""
        R_BT = self.R_BT[None] if R_BT is None else R_BT
        t_BT = self.t_BT[None] if t_BT is None else t_BT
        if self.mounting == "eye_in_hand":
            R_M = transposed(R_BT)
            t_M = -np.einsum("...ji,...j->...i", R_BT, t_BT)
        else:
            R_M, t_M = R_BT, t_BT
        RXt = transposed(RX)[:, None]
        R_P = RXt @ R_M @ RY[:, None]
        inner = (R_M @ tY[:, None, :, None])[..., 0] + t_M - tX[:, None]
        t_P = (RXt @ inner[..., None])[..., 0]
        rot = rotvecs_from_rotations(self.R_Zt[None] @ R_P)
        return np.concatenate([rot, t_P - self.t_Z[None]], axis=-1)

    @staticmethod
    def unpack(X0: Transform, Y0: Transform, P: np.ndarray):
        """Parameter sets (m, 12) -> batched (RX, tX, RY, tY)."""
        P = np.atleast_2d(P)
        return (X0.rotation[None] @ rotations_from_rotvecs(P[:, 0:3]), X0.translation[None] + P[:, 3:6],
                Y0.rotation[None] @ rotations_from_rotvecs(P[:, 6:9]), Y0.translation[None] + P[:, 9:12])

    def e_and_jacobian(self, X0: Transform, Y0: Transform) -> tuple[np.ndarray, np.ndarray]:
        """``e`` (n, 6) at ``(X0, Y0)`` and ``d e / d(w_X, t_X, w_Y, t_Y)`` (n, 6, 12), central differences."""
        P = np.concatenate([np.zeros((1, 12)), np.diag(_H12), -np.diag(_H12)])
        E = self.discrepancy(*self.unpack(X0, Y0, P))
        J = (E[1:13] - E[13:25]) / (2 * _H12[:, None, None])
        return E[0], np.transpose(J, (1, 2, 0))

    def e(self, X0: Transform, Y0: Transform) -> np.ndarray:
        return self.discrepancy(*self.unpack(X0, Y0, np.zeros(12)))[0]

    def robot_jacobian(self, X: Transform, Y: Transform) -> np.ndarray:
        """(n, 6, 6): d e_i / d(rho, tau) of the robot-pose errors (base frame)."""
        D = np.concatenate([np.diag(_H), -np.diag(_H)])
        R_BT = rotations_from_rotvecs(D[:, :3])[:, None] @ self.R_BT[None]
        t_BT = self.t_BT[None] + D[:, None, 3:]
        args = (X.rotation[None], X.translation[None], Y.rotation[None], Y.translation[None])
        E = self.discrepancy(*args, R_BT=R_BT, t_BT=t_BT)
        G = (E[:6] - E[6:]) / (2 * _H[:, None, None])
        return np.transpose(G, (1, 2, 0))

    def components(self, X: Transform, Y: Transform) -> list[np.ndarray]:
        """Covariance components of ``e_i`` (each for its variance component at 1): board pose,
        robot rotation, robot translation."""
        comps = [self.A]
        if self.robot:
            G = self.robot_jacobian(X, Y)
            comps += [G[:, :, :3] @ transposed(G[:, :, :3]), G[:, :, 3:] @ transposed(G[:, :, 3:])]
        return comps


def pose_residuals(X, Y, M, Z) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: translation [mm] and rotation [deg] between the board pose predicted from the
    robot measurement, ``X^-1 M Y``, and the measured one ``Z``."""
    t_mm, r_deg = [], []
    for m, z in zip(M, Z):
        pred = X.inverse() @ m @ Y
        t_mm.append(np.linalg.norm(pred.translation - z.translation) * 1e3)
        r_deg.append(np.rad2deg(rotation_error(pred.rotation, z.rotation)))
    return np.asarray(t_mm), np.asarray(r_deg)
