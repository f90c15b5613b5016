"""Rigid transforms in SE(3) as small frozen values.

``Transform(rotation, translation)`` is the pose ``X_A_B`` of frame B in frame A (see
:mod:`harvest_core` for the naming convention): ``p_A = X_A_B @ p_B``. Rotations are proper
orthonormal 3x3 matrices; translations are metres.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from harvest_core.errors import InputError

_ORTHO_TOL = 1e-6
_EYE3 = np.eye(3)
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_SCIPY: tuple = ()


def _scipy():
    """(scipy's ``Rotation``, its ``from_matrix`` options), imported on first use (scipy.spatial
    takes most of a second to import, and ``harvest --help`` imports this module)."""
    global _SCIPY
    if not _SCIPY:
        from scipy.spatial.transform import Rotation

        try:  # scipy >= 1.16 skips the orthogonalisation of matrices known to be rotations
            Rotation.from_matrix(np.eye(3), assume_valid=True)
            valid = {"assume_valid": True}
        except TypeError:  # pragma: no cover - older scipy
            valid = {}
        _SCIPY = (Rotation, valid)
    return _SCIPY


def _as_vector(value, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise InputError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or infinity: {arr.tolist()}")
    return arr


def skew(v) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_from_rotvec(rotvec) -> np.ndarray:
    """Rodrigues: axis-angle vector [rad] -> rotation matrix (scipy's ``Rotation``)."""
    return _scipy()[0].from_rotvec(_as_vector(rotvec, 3, "rotation vector")).as_matrix()


def rotvec_from_rotation(rotation) -> np.ndarray:
    """Rotation matrix -> axis-angle vector [rad], angle in [0, pi] (scipy's ``Rotation``,
    stable near 0 and pi)."""
    return _rotation(rotation).as_rotvec()


def rotations_from_rotvecs(rotvecs) -> np.ndarray:
    """Batched Rodrigues: rotation vectors (..., 3) [rad] -> matrices (..., 3, 3), unchecked (for
    inner loops that build their own inputs; :func:`rotation_from_rotvec` checks one)."""
    w = np.asarray(rotvecs, dtype=float)
    return _scipy()[0].from_rotvec(w.reshape(-1, 3)).as_matrix().reshape(w.shape[:-1] + (3, 3))


def rotvecs_from_rotations(rotations) -> np.ndarray:
    """Batched :func:`rotvec_from_rotation`: proper rotation matrices (..., 3, 3) -> rotation
    vectors (..., 3) [rad], taken as valid (no orthogonalisation)."""
    r = np.asarray(rotations, dtype=float)
    return _rotation(r.reshape(-1, 3, 3)).as_rotvec().reshape(r.shape[:-2] + (3,))


def _rotation(matrix):
    """A proper rotation matrix as a scipy ``Rotation`` (taken as valid: no orthogonalisation,
    which would cost ten times the conversion; :class:`Transform` checks its rotations)."""
    rotation, valid = _scipy()
    return rotation.from_matrix(np.asarray(matrix, dtype=float), **valid)


def rotation_angle(rotation) -> float:
    """Angle [rad] of a rotation matrix, in [0, pi]."""
    r = np.asarray(rotation, dtype=float)
    return float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))


def project_to_rotation(matrix) -> np.ndarray:
    """Nearest proper rotation (SVD) to a 3x3 matrix."""
    u, _, vt = np.linalg.svd(np.asarray(matrix, dtype=float))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def rotation_from_axes(x=None, y=None, z=None) -> np.ndarray:
    """Right-handed rotation whose columns are the given axes.

    Give two axes (the first given is kept exactly, the second is orthogonalised
    against it); the third follows from the right-hand rule.
    """
    given = {k: v for k, v in (("x", x), ("y", y), ("z", z)) if v is not None}
    if len(given) != 2:
        raise InputError("rotation_from_axes needs exactly two of x, y, z")
    (n1, a1), (n2, a2) = list(given.items())
    a1 = _as_vector(a1, 3, f"axis {n1}")
    a2 = _as_vector(a2, 3, f"axis {n2}")
    if np.linalg.norm(a1) < 1e-12:
        raise InputError(f"axis {n1} has zero length")
    a1 = a1 / np.linalg.norm(a1)
    a2 = a2 - (a2 @ a1) * a1
    if np.linalg.norm(a2) < 1e-9:
        raise InputError(f"axes {n1} and {n2} are parallel: cannot build a frame")
    a2 = a2 / np.linalg.norm(a2)
    cols = {n1: a1, n2: a2}
    order = "xyz"
    missing = next(c for c in order if c not in cols)
    # cyclic right-hand rule: x = y cross z, y = z cross x, z = x cross y
    i = order.index(missing)
    cols[missing] = np.cross(cols[order[(i + 1) % 3]], cols[order[(i + 2) % 3]])
    return np.column_stack([cols["x"], cols["y"], cols["z"]])


def look_at(eye, target, up=(0.0, 0.0, 1.0), roll_rad: float = 0.0) -> Transform:
    """Camera pose (optical frame: +Z forward, +Y down) at ``eye`` with +Z toward ``target``
    and +Y toward -``up`` (orthogonalised), then rolled by ``roll_rad`` about its +Z."""
    eye = _as_vector(eye, 3, "eye")
    z = _as_vector(target, 3, "target") - eye
    if np.linalg.norm(z) < 1e-12:
        raise InputError("look_at: eye and target coincide")
    z = z / np.linalg.norm(z)
    up = np.asarray(up, dtype=float)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight along up
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    x = x / np.linalg.norm(x)
    r = np.column_stack([x, np.cross(z, x), z])
    if roll_rad:
        r = r @ rotation_from_rotvec([0.0, 0.0, roll_rad])
    return Transform(r, eye)


@dataclass(frozen=True)
class Transform:
    """Rigid transform ``X_A_B``: rotation (3x3) and translation (3,) [m]."""

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=float)
        t = np.asarray(self.translation, dtype=float)
        if r.shape != (3, 3):
            raise InputError(f"rotation must be 3x3, got shape {r.shape}")
        if t.shape != (3,):
            raise InputError(f"translation must have shape (3,), got {t.shape}")
        # (array methods and a constant identity: this runs for every pose the planner makes)
        if not (np.isfinite(r).all() and np.isfinite(t).all()):
            raise InputError("transform contains NaN or infinity")
        if np.abs(r.T @ r - _EYE3).max() > _ORTHO_TOL or np.linalg.det(r) < 0:
            raise InputError(
                "rotation is not a proper orthonormal matrix; use "
                "Transform.from_matrix(m, orthonormalize=True) to project it"
            )
        r = r.copy()
        t = t.copy()
        r.flags.writeable = False
        t.flags.writeable = False
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)

    # construction -------------------------------------------------------------
    @classmethod
    def identity(cls) -> Transform:
        return cls()

    @classmethod
    def from_matrix(cls, matrix, orthonormalize: bool = False) -> Transform:
        m = np.asarray(matrix, dtype=float)
        if m.shape != (4, 4):
            raise InputError(f"homogeneous matrix must be 4x4, got shape {m.shape}")
        if not (np.abs(m[3] - _LAST_ROW) <= 1e-9 + 1e-5 * np.abs(_LAST_ROW)).all():  # (np.allclose's test)
            raise InputError(f"last row of a homogeneous matrix must be [0 0 0 1], got {m[3]}")
        r = project_to_rotation(m[:3, :3]) if orthonormalize else m[:3, :3]
        return cls(r, m[:3, 3])

    @classmethod
    def from_rotvec(cls, rotvec, translation=(0.0, 0.0, 0.0)) -> Transform:
        return cls(rotation_from_rotvec(rotvec), _as_vector(translation, 3, "translation"))

    @classmethod
    def from_ur_pose(cls, pose) -> Transform:
        """UR pose vector [x, y, z, rx, ry, rz] (metres, rotation vector in radians)."""
        p = _as_vector(pose, 6, "UR pose")
        return cls.from_rotvec(p[3:], p[:3])

    @classmethod
    def from_quaternion(cls, quat_xyzw, translation=(0.0, 0.0, 0.0)) -> Transform:
        q = _as_vector(quat_xyzw, 4, "quaternion (x, y, z, w)")
        if np.linalg.norm(q) < 1e-12:
            raise InputError("quaternion has zero norm")
        r = _scipy()[0].from_quat(q).as_matrix()  # normalises
        return cls(r, _as_vector(translation, 3, "translation"))

    @classmethod
    def random(cls, rng: np.random.Generator, max_translation: float = 1.0) -> Transform:
        """Uniformly random rotation (Shoemake) and a translation in a cube [m]."""
        u1, u2, u3 = rng.random(3)
        q = (
            np.sqrt(1 - u1) * np.sin(2 * np.pi * u2),
            np.sqrt(1 - u1) * np.cos(2 * np.pi * u2),
            np.sqrt(u1) * np.sin(2 * np.pi * u3),
            np.sqrt(u1) * np.cos(2 * np.pi * u3),
        )
        return cls.from_quaternion(q, rng.uniform(-max_translation, max_translation, 3))

    # conversion ---------------------------------------------------------------
    def as_matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    def as_rotvec(self) -> np.ndarray:
        return rotvec_from_rotation(self.rotation)

    def as_ur_pose(self) -> np.ndarray:
        return np.concatenate([self.translation, self.as_rotvec()])

    def as_quaternion(self) -> np.ndarray:
        """Unit quaternion (x, y, z, w) with w >= 0."""
        return _rotation(self.rotation).as_quat(canonical=True)

    def to_dict(self) -> dict:
        """Human-readable form for files people edit."""
        return {
            "translation_m": [float(v) for v in self.translation],
            "rotation_matrix": [[float(v) for v in row] for row in self.rotation],
        }

    @classmethod
    def from_dict(cls, data: dict) -> Transform:
        try:
            r = np.asarray(data["rotation_matrix"], dtype=float)
            t = np.asarray(data["translation_m"], dtype=float)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(
                "a pose needs 'translation_m' [x, y, z] and 'rotation_matrix' (3x3 rows); "
                f"got {data!r}"
            ) from exc
        return cls(project_to_rotation(r) if r.shape == (3, 3) else r, t)

    # group operations ---------------------------------------------------------
    def inverse(self) -> Transform:
        rt = self.rotation.T
        return Transform(rt, -rt @ self.translation)

    def __matmul__(self, other):
        if isinstance(other, Transform):
            return Transform(
                self.rotation @ other.rotation, self.rotation @ other.translation + self.translation
            )
        return self.apply(other)

    def apply(self, points) -> np.ndarray:
        """Map points (3,) or (N, 3) from frame B to frame A."""
        p = np.asarray(points, dtype=float)
        if p.shape[-1:] != (3,) or p.ndim > 2:
            raise InputError(f"points must have shape (3,) or (N, 3), got {p.shape}")
        return p @ self.rotation.T + self.translation

    def apply_vector(self, vectors) -> np.ndarray:
        """Rotate directions (3,) or (N, 3) from frame B to frame A (no translation)."""
        v = np.asarray(vectors, dtype=float)
        if v.shape[-1:] != (3,) or v.ndim > 2:
            raise InputError(f"vectors must have shape (3,) or (N, 3), got {v.shape}")
        return v @ self.rotation.T

    def distance_to(self, other: Transform) -> tuple[float, float]:
        """(translation error [m], rotation error [rad]) between two poses."""
        delta = self.inverse() @ other
        return float(np.linalg.norm(self.translation - other.translation)), rotation_angle(
            delta.rotation
        )

    def almost_equal(self, other: Transform, atol: float = 1e-9) -> bool:
        # np.allclose's test (rtol 1e-5) without its overhead: the values are finite (checked)
        return bool((np.abs(self.rotation - other.rotation) <= atol + 1e-5 * np.abs(other.rotation)).all()
                    and (np.abs(self.translation - other.translation)
                         <= atol + 1e-5 * np.abs(other.translation)).all())

    def __repr__(self) -> str:
        t = ", ".join(f"{v:.4f}" for v in self.translation)
        r = ", ".join(f"{v:.4f}" for v in self.as_rotvec())
        return f"Transform(t=[{t}] m, rotvec=[{r}] rad)"


def mean_translation(transforms: Iterable[Transform]) -> np.ndarray:
    return np.mean([t.translation for t in transforms], axis=0)
