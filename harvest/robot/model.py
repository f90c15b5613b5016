"""The arm as a Pinocchio model: forward kinematics, Jacobians, joint limits, the tool frame.

``RobotModel.load("ur5e", cutter="default")`` builds the model from the URDF written from
``configs/robots/ur5e.yaml`` (see :mod:`harvest.robot.urdf`) and, when a cutter is given, adds
its TCP as the frame ``tcp`` (frame K of the cutter) on the flange (``tool0``, frame T). The Pinocchio model is
the single source of truth for kinematics; everything else (closed-form IK, collision
geometry) is checked against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from harvest.robot.config import CutterConfig, RobotConfig, load_cutter_config, load_robot_config
from harvest.robot.urdf import JOINT_NAMES, TOOL0, dh_arrays, urdf_from_dh
from harvest_core.errors import InputError
from harvest_core.transforms import Transform

FD_ACCELERATION_TOL_RAD_S2 = 1e-9
"""How far a finite-difference acceleration may lie above its limit [rad/s^2] and pass: the
floating-point round-off of positions sampled exactly at the limit (Ruckig meets it in its
constant-acceleration phases; over 865 checked streams of 300 planned cycles the excess was
at most 2.2e-10). Nothing physical; the one tolerance of :meth:`JointLimits.fd_acceleration_excess`."""


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits (arrays of ``dof``): position [rad], velocity [rad/s],
    acceleration [rad/s^2], jerk [rad/s^3]."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "velocity", "acceleration", "jerk"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    def scaled(self, speed_fraction: float) -> JointLimits:
        """Velocity scaled by ``f``, acceleration by ``f**2`` and jerk by ``f**3`` (the same
        path, ``f`` times slower), ``0 < f <= 1``."""
        f = float(speed_fraction)
        if not (0.0 < f <= 1.0):
            raise InputError(f"speed fraction must be in (0, 1], got {speed_fraction}")
        return replace(self, velocity=self.velocity * f, acceleration=self.acceleration * f**2,
                       jerk=self.jerk * f**3)

    def within(self, q, tol: float = 0.0) -> bool:
        q = np.asarray(q, dtype=float)
        return bool((q >= self.lower - tol).all() and (q <= self.upper + tol).all())

    def fd_acceleration_excess(self, q, dt: float) -> tuple[int, int, float] | None:
        """The first (step ``i``, joint ``j``, acceleration [rad/s^2]) where the second difference
        of the samples ``q`` (n, dof) at ``dt`` [s], ``(q[i+2] - 2 q[i+1] + q[i]) / dt^2``, exceeds
        the acceleration limit by more than :data:`FD_ACCELERATION_TOL_RAD_S2`; None when none
        does (or with fewer than 3 samples). The one finite-difference acceleration check: the
        planner's (:func:`harvest.planning.checks.fd_acceleration_violation`) and the arm's before
        it streams (:func:`harvest.arm.interface.check_trajectory`)."""
        q = np.asarray(q, dtype=float)
        if len(q) < 3:
            return None
        acc = np.diff(q, n=2, axis=0) / dt**2
        over = np.abs(acc) > self.acceleration + FD_ACCELERATION_TOL_RAD_S2
        if not over.any():
            return None
        i, j = np.argwhere(over)[0]
        return int(i), int(j), float(acc[i, j])


def _transform_from_se3(m) -> Transform:
    return Transform(np.asarray(m.rotation), np.asarray(m.translation))


def cutter_transform(cutter: CutterConfig) -> Transform:
    """X_T_K: the cutter frame K (TCP) in the flange frame T."""
    import pinocchio as pin

    rot = pin.rpy.rpyToMatrix(*np.radians(cutter.tcp_rpy_deg))
    return Transform(rot, np.asarray(cutter.tcp_offset_m, float))


@dataclass
class RobotModel:
    """A 6-axis arm: Pinocchio model and data, limits, optional cutter (tool frame K).

    Not thread-safe (one Pinocchio ``Data`` per model): make one ``RobotModel`` per thread.
    """

    config: RobotConfig
    cutter: CutterConfig | None
    model: object  # pinocchio.Model
    data: object = field(repr=False)  # pinocchio.Data
    flange_frame_id: int = 0
    tcp_frame_id: int = 0

    # construction ---------------------------------------------------------------
    @classmethod
    def load(cls, name: str | Path = "ur5e", cutter: str | Path | CutterConfig | None = None) -> RobotModel:
        """Robot by name (``configs/robots/<name>.yaml``) or path; cutter by name, path or config."""
        config = load_robot_config(name)
        if cutter is not None and not isinstance(cutter, CutterConfig):
            cutter = load_cutter_config(cutter)
        return cls.from_config(config, cutter)

    @classmethod
    def from_config(cls, config: RobotConfig, cutter: CutterConfig | None = None) -> RobotModel:
        import pinocchio as pin

        model = pin.buildModelFromXML(urdf_from_dh(config))
        flange = model.getFrameId(TOOL0)  # T
        tcp = flange
        if cutter is not None:
            frame = model.frames[flange]
            placement = frame.placement * pin.SE3(cutter_transform(cutter).as_matrix())
            tcp = model.addFrame(pin.Frame("tcp", frame.parentJoint, flange, placement, pin.FrameType.OP_FRAME))
        return cls(config=config, cutter=cutter, model=model, data=model.createData(), flange_frame_id=flange,
                   tcp_frame_id=tcp)

    def with_cutter(self, cutter: str | Path | CutterConfig | None) -> RobotModel:
        if cutter is not None and not isinstance(cutter, CutterConfig):
            cutter = load_cutter_config(cutter)
        return RobotModel.from_config(self.config, cutter)

    # properties -----------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.config.name

    @property
    def dof(self) -> int:
        return int(self.model.nq)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return JOINT_NAMES

    @property
    def joint_limits(self) -> JointLimits:
        lim = self.config.limits
        return JointLimits(np.radians(lim.position_lower_deg), np.radians(lim.position_upper_deg),
                           np.radians(lim.velocity_deg_s), np.radians(lim.acceleration_deg_s2),
                           np.radians(lim.jerk_deg_s3))

    @property
    def X_T_K(self) -> Transform:
        """Cutter frame in the flange frame (identity without a cutter)."""
        return Transform() if self.cutter is None else cutter_transform(self.cutter)

    @property
    def dh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(d, a, alpha) DH arrays [m, m, rad]."""
        return dh_arrays(self.config)

    # kinematics -----------------------------------------------------------------
    def _check_q(self, q) -> np.ndarray:
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.dof,):
            raise InputError(f"joint vector must have {self.dof} values [rad], got shape {arr.shape}")
        if not np.isfinite(arr).all():
            raise InputError(f"joint vector contains NaN or infinity: {arr.tolist()}")
        return arr

    def fk_matrix(self, q, frame: str = "tcp") -> np.ndarray:
        """4x4 pose of the TCP (``frame="tcp"``, the flange without a cutter) or the flange in B."""
        import pinocchio as pin

        q = self._check_q(q)
        fid = self.tcp_frame_id if frame == "tcp" else self.flange_frame_id
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, fid).homogeneous

    def fk(self, q) -> Transform:
        """X_B_K: TCP pose in the base frame (X_B_T, the flange, when no cutter is set)."""
        return Transform.from_matrix(self.fk_matrix(q), orthonormalize=False)

    def fk_flange(self, q) -> Transform:
        """X_B_T: flange pose in the base frame."""
        return Transform.from_matrix(self.fk_matrix(q, frame="flange"))

    def tcp_pose_ur(self, q) -> np.ndarray:
        """The TCP pose as UR reports it (``getActualTCPPose``): [x, y, z, rx, ry, rz], metres and
        a rotation vector in radians, in the controller's base frame (set the same TCP offset on
        the controller)."""
        return self.fk(q).as_ur_pose()

    def jacobian(self, q, frame: str = "tcp", reference: str = "local") -> np.ndarray:
        """6xN frame Jacobian [v; w]: ``reference="local"`` (in the frame itself) or ``"world"``
        (LOCAL_WORLD_ALIGNED: in base axes, at the frame origin)."""
        import pinocchio as pin

        q = self._check_q(q)
        fid = self.tcp_frame_id if frame == "tcp" else self.flange_frame_id
        ref = pin.ReferenceFrame.LOCAL if reference == "local" else pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        return pin.computeFrameJacobian(self.model, self.data, q, fid, ref)

    def joint_placements(self, q) -> np.ndarray:
        """(dof + 2, 4, 4): base, every joint frame after ``q``, and the TCP (for plots, geometry)."""
        import pinocchio as pin

        q = self._check_q(q)
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacement(self.model, self.data, self.tcp_frame_id)
        out = [np.eye(4)] + [self.data.oMi[j].homogeneous for j in range(1, self.model.njoints)]
        out.append(self.data.oMf[self.tcp_frame_id].homogeneous)
        return np.array(out)

    def random_configuration(self, rng: np.random.Generator, span: float = np.pi) -> np.ndarray:
        """Uniform joint values in ``[-span, span]`` clipped to the limits [rad]."""
        lim = self.joint_limits
        return np.clip(rng.uniform(-span, span, self.dof), lim.lower, lim.upper)
