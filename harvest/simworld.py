"""The simulated cell: the synthetic greenhouse in front of a UR on a trolley with a lift,
a camera on the flange (eye-in-hand), and its calibration file.

World W is the greenhouse's (row 0 along +x at y = 0, aisle at y < 0, z up). At every scan
target the trolley stops in front of the node it aims at: the base B stands
``row_distance_m`` into the aisle, ``base_below_node_m`` below the node, turned so that
its -y axis faces the row (the planner's scan configuration looks along -y). So
``X_W_B = [Rz(pi), (x_node, -row_distance_m, z_node - base_below_node_m)]``; the robot
never sees W: the cycle works in B only, with the TCP pose at capture and the calibration.

The camera renders from ``X_W_C = X_W_B @ X_B_T(q at capture) @ X_T_C`` with the TRUE mount
``X_T_C`` (``sim.X_T_C`` or :func:`harvest.cell_config.default_X_T_C`); the cycle uses the mount in
the calibration file (``write_calibration`` writes the true one, optionally perturbed).

Eye-to-hand (``camera.mounting: eye_to_hand``): the camera stands on the trolley at the
fixed ``X_B_C`` (``sim.X_B_C`` or :func:`default_X_B_C`), so ``X_W_C = X_W_B @ X_B_C``; the
arm waits at its home configuration while the camera looks (it is not rendered), and there
is no second view.

Scan targets stand in for a row map (plant and truss positions a grower knows): for each
node of the harvest row, the camera pose of the first preferred viewpoint (V2, V1, ...) at
``view_distance_m`` that the arm reaches without collision.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harvest.cell_config import default_X_T_C
from harvest.planning.camera_ik import camera_ik
from harvest.targets import ScanTarget
from harvest_core.transforms import Transform, rotation_from_rotvec


def base_pose_for(N_W, row_distance_m: float, base_below_node_m: float) -> Transform:
    """X_W_B of the trolley stop in front of a node at ``N_W``."""
    return Transform(rotation_from_rotvec([0.0, 0.0, np.pi]),
                     [float(N_W[0]), -row_distance_m, float(N_W[2]) - base_below_node_m])


@dataclass
class SimWorld:
    greenhouse: object
    X_T_C: Transform
    """the true camera mount (eye-in-hand)"""
    sim: object
    X_B_C: Transform | None = None
    """the true fixed camera pose on the trolley (eye-to-hand), else None"""
    X_W_B: Transform = field(default_factory=Transform.identity)
    q_preflight: np.ndarray | None = None

    @classmethod
    def build(cls, config, robot, calibration) -> SimWorld:
        from harvest.sim.scene import Greenhouse
        from harvest.sim.scene_config import load_scene_config

        gh = Greenhouse.generate(config.sim.greenhouse_seed, load_scene_config(config.sim.scene))
        X_T_C = config.sim.X_T_C.transform() if config.sim.X_T_C else default_X_T_C()
        nodes = row_nodes(gh)
        first = base_pose_for(nodes[0].N, config.sim.row_distance_m, config.sim.base_below_node_m)
        X_B_C = None
        if config.camera.mounting == "eye_to_hand":
            X_B_C = config.sim.X_B_C.transform() if config.sim.X_B_C else default_X_B_C(config.sim.base_below_node_m,
                                                                                          config.sim.row_distance_m)
        return cls(gh, X_T_C, config.sim, X_B_C=X_B_C, X_W_B=first)

    def set_station(self, X_W_B: Transform) -> None:
        self.X_W_B = X_W_B

    def camera_pose_source(self, arm, robot):
        from harvest.arm.interface import NotConnected

        def pose() -> Transform:
            if self.X_B_C is not None:
                return self.X_W_B @ self.X_B_C
            try:
                q = arm.joint_positions()
            except NotConnected:
                q = self.q_preflight if self.q_preflight is not None else np.zeros(6)
            return self.X_W_B @ robot.fk_flange(q) @ self.X_T_C
        return pose

    def scan_targets(self, solver, q_seed, perception) -> list:
        """One target per node of the harvest row (the first ``sim.nodes`` along +x)."""
        from harvest.sim.viewpoints import camera_pose_for

        targets = []
        if self.X_B_C is not None:  # eye-to-hand: the arm waits at home while the fixed camera looks
            for node in row_nodes(self.greenhouse)[self.sim.first_node: self.sim.first_node + self.sim.nodes]:
                X_W_B = base_pose_for(node.N, self.sim.row_distance_m, self.sim.base_below_node_m)
                targets.append(ScanTarget(f"node {node.node_id}", np.asarray(q_seed, float), "fixed", X_W_B,
                                          node.node_id))
            return targets
        for node in row_nodes(self.greenhouse)[self.sim.first_node: self.sim.first_node + self.sim.nodes]:
            X_W_B = base_pose_for(node.N, self.sim.row_distance_m, self.sim.base_below_node_m)
            X_B_W = X_W_B.inverse()
            chosen = None
            for vp in perception.viewpoints:
                X_W_C = camera_pose_for(node, vp, perception.view_distance_m, np.random.default_rng(node.node_id),
                                        offset_deg=perception.view_offset_deg, roll_deg=0.0)
                q = camera_ik(solver, X_B_W @ X_W_C, self.X_T_C, q_seed)
                if q is not None:
                    chosen = (vp, q)
                    break
            if chosen is None:
                targets.append(ScanTarget(f"node {node.node_id}", None, "none", X_W_B, node.node_id,
                                          "no preferred viewpoint is reachable from this trolley stop"))
            else:
                targets.append(ScanTarget(f"node {node.node_id}", chosen[1], chosen[0], X_W_B, node.node_id))
        return targets

    # truth for benchmarks ------------------------------------------------------------
    def node(self, node_id: int):
        return self.greenhouse.node(node_id)

    def node_in_base(self, node, X_W_B: Transform) -> dict:
        X_B_W = X_W_B.inverse()
        return {k: X_B_W.apply(getattr(node, k)) for k in ("N", "P", "U", "D")}


def row_nodes(greenhouse) -> list:
    """Harvest-row (row 0) peduncle nodes along +x (then up)."""
    return sorted([n for n in greenhouse.nodes if n.row == 0], key=lambda n: (round(float(n.N[0]), 1), float(n.N[2])))


def default_X_B_C(base_below_node_m: float = 0.3, row_distance_m: float = 0.65) -> Transform:
    """Eye-to-hand: a camera on the trolley 0.35 m beside the base, at the height of the node
    the trolley stops for plus 0.25 m, looking at that node (0.55-0.6 m away) from above."""
    from harvest_core.transforms import look_at

    node_B = np.array([0.0, -row_distance_m, base_below_node_m])
    eye = np.array([0.35, -row_distance_m + 0.45, base_below_node_m + 0.25])
    return look_at(eye, node_B)


def write_calibration(path: str | Path, X_camera: Transform, intrinsics, error_mm: float = 0.0, seed: int = 0,
                      mounting: str = "eye_in_hand") -> Path:
    """A hand-eye result file for the simulated camera: ``X_camera`` is X_T_C (eye-in-hand) or
    X_B_C (eye-to-hand); ``error_mm`` perturbs the translation (random direction) to study
    calibration error."""
    from calibration.board import BoardConfig
    from calibration.result import RESULT_FORMAT, PoseModel, ResultFile, SampleResidual, save_result

    X = X_camera
    if error_mm > 0:
        d = np.random.default_rng(seed).normal(size=3)
        X = Transform(X.rotation, X.translation + error_mm / 1000 * d / np.linalg.norm(d))
    eih = mounting == "eye_in_hand"
    model = ResultFile(
        format=RESULT_FORMAT, mounting=mounting, camera_pose_name="X_T_C" if eih else "X_B_C",
        camera_pose=PoseModel.of(X, "T (tool flange)" if eih else "B (robot base)",
                                 "C (camera, optical: +X right, +Y down, +Z forward)"),
        board_pose_name="X_B_G" if eih else "X_T_G",
        board_pose=PoseModel.of(Transform.identity(), "B (robot base)" if eih else "T (tool flange)", "G (unused)"),
        method="park", initial_method="park", date="2026-12-13T00:00:00+00:00",
        camera={"name": "simulated L515", "intrinsics": intrinsics.to_dict()}, board=BoardConfig(),
        samples_total=1, samples_used=1, rejected=[],
        residuals={"rms_translation_mm": error_mm, "rms_rotation_deg": 0.0, "rms_reprojection_px": None,
                   "note": "simulated cell: the true camera mount, written by harvest.simworld"},
        per_sample=[SampleResidual(name="simulated (exact mount)", translation_mm=error_mm, rotation_deg=0.0)],
    )
    return save_result(model, path)
