"""The arm's TF tree and what one cycle becomes in an MCAP recording (its views, plan and
outcome), and dry-runs and replays recorded after the fact (:func:`record_dry_run`,
:func:`record_replay`). The file and its messages are :mod:`.mcap_log`."""

from __future__ import annotations

import numpy as np

from harvest.interop.mcap_log import McapRecording, now_ns
from harvest_core import frames
from harvest_core.errors import InputError
from harvest_core.transforms import Transform, rotation_from_axes


# ---------------------------------------------------------------------- the arm's frames
class ArmFrames:
    """The TF tree of the arm at joints ``q``: base -> shoulder_link -> ... -> wrist_3_link ->
    flange -> tool0 (the URDF's joints, ur_description's names), base -> base_link, tool0 ->
    cutter_tcp, the camera (tool0 -> camera_color_optical_frame eye-in-hand, base -> ... eye-to-hand),
    world -> base when the station is known, and whatever :attr:`extra` holds (node, cut pose)."""

    def __init__(self, robot, calibration=None):
        from harvest.robot.urdf import LINK_NAMES, fixed_frames

        self.robot = robot
        self.links = LINK_NAMES
        self._data = robot.model.createData()  # the robot's own Data may be in use elsewhere
        self.static = [(p, c, Transform.from_matrix(X)) for _, p, c, X in fixed_frames(robot.config)]
        if robot.cutter is not None:
            self.static.append((frames.TOOL0, frames.CUTTER_TCP, robot.X_T_K))
        if calibration is not None:
            parent = frames.TOOL0 if calibration.mounting == "eye_in_hand" else frames.BASE
            self.static.append((parent, frames.CAMERA_OPTICAL, calibration.X_camera))
        self.X_W_B: Transform | None = None
        self.extra: dict[str, tuple[str, Transform]] = {}

    def at(self, q) -> list[tuple[str, str, Transform]]:
        import pinocchio as pin

        model = self.robot.model
        pin.forwardKinematics(model, self._data, np.asarray(q, float))
        items = [(self.links[j - 1], self.links[j], Transform.from_matrix(self._data.liMi[j].homogeneous))
                 for j in range(1, model.njoints)]
        items += self.static
        if self.X_W_B is not None:
            items.append((frames.WORLD, frames.BASE, self.X_W_B))
        items += [(parent, child, X) for child, (parent, X) in self.extra.items()]
        return items


def node_frame(points_B: dict) -> Transform | None:
    """X_B_N from base-frame keypoints: origin N, +Z up the stem (D -> U), +X toward the peduncle."""
    try:
        N, P, U, D = (np.asarray(points_B[k], float) for k in "NPUD")
        return Transform(rotation_from_axes(z=U - D, x=P - N), N)
    except (InputError, KeyError):
        return None


def record_view(rec: McapRecording, arm: ArmFrames, t_ns: int, view, joints: bool) -> None:
    """One capture: TF (and the joints, when ``joints``), the image, its camera info, the
    detections, the point cloud and the node pose."""
    if joints:
        rec.joint_states(t_ns, view.q)
    if view.points_B is not None:
        X_B_N = view.X_B_C @ view.pose.X_C_N if view.pose is not None else node_frame(view.points_B)
        if X_B_N is not None:
            arm.extra[frames.NODE] = (frames.BASE, X_B_N)
            rec.pose("node", t_ns, X_B_N)
    rec.transforms(t_ns, arm.at(view.q))
    if view.frame is not None:
        rec.image(t_ns, view.frame)
        shown = view.candidates[:5]
        if view.chosen is not None and not any(c is view.chosen for c in shown):
            shown = [*shown, view.chosen]
        rec.annotations(t_ns, shown, view.chosen)
        rec.point_cloud(t_ns, view.frame)


def record_plan(rec: McapRecording, arm: ArmFrames, t_ns: int, plan) -> None:
    """A plan: the cut pose (pose, TF frame cut_pose), its margins, the planned path, the summary."""
    arm.extra[frames.CUT_POSE] = (frames.BASE, plan.cut_pose.cut)
    rec.pose("cut", t_ns, plan.cut_pose.cut)
    rec.json("margins", t_ns, plan.cut_pose.margins.to_dict())
    d = plan.to_dict()
    rec.json("plan", t_ns, {k: d[k] for k in ("segments", "duration_s", "waypoints_rad", "through_speed_m_s", "dt_s")}
             | {"checks": d["checks"], "cut_distance_m": d["cut_pose"]["cut_distance_m"]})
    rec.trajectory(t_ns, arm.robot, plan)


def outcome_level(outcome) -> str:
    value = getattr(outcome, "value", str(outcome))
    if value in ("harvested", "planned"):
        return "info"
    return "error" if getattr(outcome, "ends_run", False) else "warning"


def record_offline(rec: McapRecording, arm: ArmFrames, t_ns: int, result) -> None:
    """A dry-run result (one frame): its view(s), plan and outcome, all at ``t_ns``."""
    for view in result.views:
        record_view(rec, arm, t_ns, view, joints=True)
    if result.plan is not None:
        record_plan(rec, arm, t_ns, result.plan)
        rec.transforms(t_ns, arm.at(result.views[-1].q if result.views else result.plan.q[0]))
    rec.log(t_ns, f"{result.outcome.value}: {result.message}", name=result.target.name,
            level=outcome_level(result.outcome))


def frame_time_ns(sample, frame, index: int, start_ns: int) -> int:
    """A frame's time for the recording: its recording's epoch time when it has one (after
    2001), else ``start_ns`` + ``index`` seconds."""
    for t in (getattr(sample, "extra", {}).get("timestamp_s"), getattr(frame, "timestamp_s", None)):
        if t is not None and float(t) > 1e9:
            return int(round(float(t) * 1e9))
    return start_ns + index * 1_000_000_000


# ---------------------------------------------------------------------- offline runs
def record_dry_run(rec: McapRecording, results: list, samples: list, robot, calibration) -> None:
    """A dry-run, frame by frame at each frame's time (:func:`frame_time_ns`)."""
    arm = ArmFrames(robot, calibration)
    start = now_ns()
    for res, sample in zip(results, samples):
        frame = res.views[0].frame if res.views else None
        arm.extra.clear()
        record_offline(rec, arm, frame_time_ns(sample, frame, res.index, start), res)
    rec.keep()


def record_replay(rec: McapRecording, cycles: list[dict], rows: list[dict], plans: list) -> None:
    """A replay: per logged cycle, at its logged time, the arm at the plan's start, the logged
    node (TF and pose), the new plan and a log line comparing it with the logged one."""
    from harvest.robot import RobotModel

    robots: dict = {}
    start = now_ns()
    for i, (rec_in, row, plan) in enumerate(zip(cycles, rows, plans)):
        t = int(round(float(rec_in["time_unix_s"]) * 1e9)) if rec_in.get("time_unix_s") else start + i * 1_000_000_000
        pl = rec_in.get("planning") or {}
        key = (pl.get("robot", "ur5e"), pl.get("cutter"))
        if key not in robots:
            robots[key] = ArmFrames(RobotModel.load(key[0], cutter=key[1]))
        arm = robots[key]
        arm.extra.clear()
        X_W_B = (rec_in.get("target") or {}).get("X_W_B")
        arm.X_W_B = Transform.from_dict(X_W_B) if isinstance(X_W_B, dict) else None
        views = [v for v in rec_in.get("views", []) if v.get("keypoints_B")]
        kp = (rec_in.get("plan") or {}).get("node") or (views[-1]["keypoints_B"] if views else None)
        X_B_N = node_frame(kp) if kp else None
        if X_B_N is not None:
            arm.extra[frames.NODE] = (frames.BASE, X_B_N)
            rec.pose("node", t, X_B_N)
        q0 = plan.q[0] if plan is not None else (np.radians(views[-1]["q_deg"]) if views else None)
        if plan is not None:
            record_plan(rec, arm, t, plan)
        if q0 is not None:
            rec.joint_states(t, q0)
            rec.transforms(t, arm.at(q0))
        text = f"logged {row.get('logged_outcome')}, replan {row.get('replan')}"
        if "duration_s" in row:
            text += f", {row['duration_s']:.2f} s"
            if "cut_difference_mm" in row:
                text += f", cut point {row['cut_difference_mm']:.1f} mm from the logged one"
        elif row.get("message"):
            text += f": {row['message'].splitlines()[0]}"
        rec.log(t, text, name=f"cycle {row.get('index')} {row.get('target') or ''}".strip(),
                level="info" if row.get("replan") in ("planned", "skipped") else "warning")
    rec.keep()
