"""MCAP recordings for Foxglove: a harvest run, dry-run or replay as one file in 3D over time.

``harvest run|demo|dry-run|replay --mcap PATH`` writes one MCAP file through the
``foxglove-sdk`` (Foxglove's well-known schemas, protobuf-encoded, the schema in the file);
``--live [PORT]`` mirrors the same messages to a Foxglove WebSocket server on 127.0.0.1.
Frames are named as ROS names them (:mod:`harvest_core.frames`). The channels (:data:`TOPICS`):

=================================  ==========================  ================================================
topic                              schema                      what
=================================  ==========================  ================================================
``/tf``                            foxglove.FrameTransforms    the arm's links (ur_description's names), base_link,
                                                               flange, tool0, cutter_tcp, the camera's optical
                                                               frame, peduncle_node and cut_pose; world -> base
                                                               in the simulator (the trolley's station)
``/joint_states``                  foxglove.JointStates        the streamed joint samples at the stream rate
                                                               (500 Hz) and the joints read at each capture
``/camera/color/image``            foxglove.CompressedImage    the colour image (JPEG)
``/camera/color/camera_info``      foxglove.CameraCalibration  its intrinsics
``/camera/color/annotations``      foxglove.ImageAnnotations   detections: boxes, keypoints U N D P, skeleton,
                                                               the chosen one highlighted
``/camera/depth/points``           foxglove.PointCloud         the depth, deprojected, every ``stride``-th pixel
                                                               each way, coloured (camera frame)
``/harvest/node_pose``             foxglove.PoseInFrame        the estimated node pose X_B_N
``/harvest/cut_pose``              foxglove.PoseInFrame        the planned cut pose X_B_K
``/harvest/cut_margins``           JSON                        the margins the cut tolerates [mm, deg]
``/harvest/plan``                  JSON                        the plan's summary (segments, waypoints, checks)
``/harvest/trajectory``            foxglove.SceneUpdate        the cutter's planned path, its waypoints and margins
``/harvest/cutter``                JSON                        the cutter output (closed: true/false)
``/log``                           foxglove.Log                each cycle's state transitions and outcome
=================================  ==========================  ================================================

Timestamps (log time and every message's own ``timestamp``) are nanoseconds since the Unix
epoch: the wall clock of a run; a frame's capture time in a dry-run (its recording's time, or
one second apart when the dataset has none); the logged time of a replayed cycle.

What a cycle becomes in the file, and dry-runs and replays, are :mod:`.mcap_cycle`; a run
recorded as it happens is :mod:`.mcap_live`.
"""

from __future__ import annotations

import functools
import os
import time
from pathlib import Path

import numpy as np

from harvest_core import frames
from harvest_core.errors import InputError
from harvest_core.optional import require
from harvest_core.transforms import Transform

TOPICS = {
    "tf": "/tf", "joints": "/joint_states", "image": "/camera/color/image", "info": "/camera/color/camera_info",
    "annotations": "/camera/color/annotations", "points": "/camera/depth/points", "node": "/harvest/node_pose",
    "cut": "/harvest/cut_pose", "margins": "/harvest/cut_margins", "plan": "/harvest/plan",
    "trajectory": "/harvest/trajectory", "cutter": "/harvest/cutter", "log": "/log",
}
CLOUD_STRIDE_PX = 4
"""the point cloud keeps every 4th pixel each way (1/16 of the depth image)"""
TF_EVERY = 10
"""while the arm streams, the arm's TF goes out every 10th sample (50 Hz at 2 ms); the joint
states go out at every sample"""
JPEG_QUALITY = 90
KEYPOINT_COLOURS = {"U": (0.2, 0.6, 1.0), "N": (1.0, 0.2, 0.2), "D": (0.2, 0.9, 0.9), "P": (1.0, 0.85, 0.1)}


def _obj(properties: dict) -> dict:
    return {"type": "object", "properties": properties}


_NUM = {"type": "number"}
_SCHEMAS = {  # JSON channels: (schema name, JSON schema)
    "margins": ("harvest.CutMargins", _obj({k: _NUM for k in ("lateral_mm", "depth_mm", "along_peduncle_mm",
                                                               "angle_deg", "clearance_mm")})),
    "plan": ("harvest.PlanSummary", {"type": "object"}),
    "cutter": ("harvest.CutterOutput", _obj({"closed": {"type": "boolean"}, "timestamp_ns": {"type": "integer"}})),
}


def now_ns() -> int:
    return time.time_ns()


@functools.cache
def _fg():
    """foxglove.messages (the SDK imported once, with our message when it is missing)."""
    require("foxglove")
    import foxglove.messages as m

    return m


class McapRecording:
    """One MCAP file (and, with ``live_port``, a Foxglove WebSocket server on ``live_host``).

    Like an output folder (:class:`harvest.commands.common.OutputFolder`): an existing file is
    refused unless ``overwrite``; leaving the ``with`` block with an error before :meth:`keep`
    removes the new file and puts a replaced one back. Channels are made when first used.
    """

    def __init__(self, path: str | Path, overwrite: bool = False, live_port: int | None = None,
                 live_host: str = "127.0.0.1", option: str = "--mcap"):
        self.path = Path(path)
        self.overwrite = overwrite
        self.option = option
        self.live_port, self.live_host = live_port, live_host
        self.kept = False
        self.server = None
        self._writer = None
        self._old: Path | None = None
        self._channels: dict = {}
        self.counts: dict[str, int] = {}
        self.before_close: list = []
        """called first by :meth:`close` (a :class:`harvest.interop.mcap_live.CycleRecorder` finishes what it
        was handed)"""
        self.check()

    def check(self) -> None:
        p = self.path
        if p.is_dir():
            raise InputError(f"{self.option} {p} is a folder: give a file name (e.g. {p / 'run.mcap'})")
        if p.exists() and not self.overwrite:
            raise InputError(f"{self.option} {p} exists (an earlier recording?): choose another path, or pass "
                             "--overwrite to replace it")
        if p.exists() and p.read_bytes()[:8] != b"\x89MCAP0\r\n":
            raise InputError(f"{self.option} {p} exists and is not an MCAP file: --overwrite only replaces a "
                             "recording; remove it yourself or choose another path")

    def open(self) -> McapRecording:
        import foxglove

        p = self.path
        if p.exists():
            self._old = p.with_name(f".{p.name}.replaced-{os.getpid()}")
            p.rename(self._old)
        p.parent.mkdir(parents=True, exist_ok=True)
        self.context = foxglove.Context()
        self._writer = foxglove.open_mcap(str(p), context=self.context)
        if self.live_port is not None:
            try:
                self.server = foxglove.start_server(name="harvest", host=self.live_host, port=self.live_port,
                                                    context=self.context)
            except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
                self.close(keep=False)
                raise InputError(f"--live: cannot serve Foxglove on {self.live_host}:{self.live_port} ({exc}): "
                                 "choose another port") from exc
        return self

    @property
    def live_url(self) -> str | None:
        return None if self.server is None else f"ws://{self.live_host}:{self.server.port}"

    def keep(self) -> None:
        """The command has produced something: the recording stays whatever happens next."""
        self.kept = True

    def close(self, keep: bool = True) -> None:
        for fn in self.before_close:
            fn()
        self.before_close = []
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if keep:
            if self._old is not None:
                self._old.unlink(missing_ok=True)
        else:
            self.path.unlink(missing_ok=True)
            if self._old is not None:
                self._old.rename(self.path)
        self._old = None

    def __enter__(self) -> McapRecording:
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(keep=exc_type is None or self.kept)

    # ------------------------------------------------------------------ channels
    def _channel(self, key: str):
        ch = self._channels.get(key)
        if ch is None:
            import foxglove
            import foxglove.channels as c

            topic = TOPICS[key]
            kinds = {"tf": c.FrameTransformsChannel, "joints": c.JointStatesChannel, "image": c.CompressedImageChannel,
                     "info": c.CameraCalibrationChannel, "annotations": c.ImageAnnotationsChannel,
                     "points": c.PointCloudChannel, "node": c.PoseInFrameChannel, "cut": c.PoseInFrameChannel,
                     "trajectory": c.SceneUpdateChannel, "log": c.LogChannel}
            if key in kinds:
                ch = kinds[key](topic, context=self.context)
            else:
                import json

                name, schema = _SCHEMAS[key]
                ch = foxglove.Channel(topic, message_encoding="json", context=self.context, schema=foxglove.Schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()))
            self._channels[key] = ch
        return ch

    def _log(self, key: str, msg, t_ns: int) -> None:
        self._channel(key).log(msg, log_time=int(t_ns))
        self.counts[key] = self.counts.get(key, 0) + 1

    # ------------------------------------------------------------------ messages
    def transforms(self, t_ns: int, items: list[tuple[str, str, Transform]]) -> None:
        m = _fg()
        ts = _timestamp(t_ns)
        self._log("tf", m.FrameTransforms(transforms=[
            m.FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                             translation=_vec(X.translation), rotation=_quat(X)) for parent, child, X in items]), t_ns)

    def joint_states(self, t_ns: int, q, names=frames.ARM_JOINTS) -> None:
        m = _fg()
        self._log("joints", m.JointStates(timestamp=_timestamp(t_ns), joints=[
            m.JointState(name=n, position=float(v)) for n, v in zip(names, q)]), t_ns)

    def image(self, t_ns: int, frame, frame_id: str = frames.CAMERA_OPTICAL) -> None:
        import cv2

        m = _fg()
        ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(frame.color[:, :, ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:  # pragma: no cover - cv2 encodes any uint8 image
            raise InputError("the colour image could not be encoded as JPEG")
        ts = _timestamp(t_ns)
        self._log("image", m.CompressedImage(timestamp=ts, frame_id=frame_id, data=jpg.tobytes(), format="jpeg"), t_ns)
        intr = frame.intrinsics
        coeffs = list(intr.coeffs) if intr.model in ("brown_conrady", "none") else [0.0] * 5
        self._log("info", m.CameraCalibration(
            timestamp=ts, frame_id=frame_id, width=intr.width, height=intr.height, distortion_model="plumb_bob",
            D=coeffs, K=intr.K.ravel().tolist(), R=np.eye(3).ravel().tolist(),
            P=np.hstack([intr.K, np.zeros((3, 1))]).ravel().tolist()), t_ns)

    def annotations(self, t_ns: int, candidates, chosen) -> None:
        """Boxes of the detections (grey; the chosen one green), the chosen one's keypoints and
        skeleton (U-N, N-D, N-P) with their letters and its score."""
        m = _fg()
        ts = _timestamp(t_ns)
        points, texts = [], []
        for c in candidates:
            x, y, w, h = (float(v) for v in c.bbox_xywh)
            colour = _colour(0.1, 0.9, 0.2) if c is chosen else _colour(0.7, 0.7, 0.7, 0.8)
            points.append(m.PointsAnnotation(timestamp=ts, type=m.PointsAnnotationType.LineLoop, thickness=3.0
                                             if c is chosen else 1.5, outline_color=colour,
                                             points=[_p2(x, y), _p2(x + w, y), _p2(x + w, y + h), _p2(x, y + h)]))
            texts.append(m.TextAnnotation(timestamp=ts, position=_p2(x, y - 4), text=f"{c.score:.2f}",
                                          font_size=14.0, text_color=colour,
                                          background_color=_colour(0, 0, 0, 0.5)))
        if chosen is not None:
            kp = {k: np.asarray(v, float) for k, v in zip("UNDP", chosen.keypoints_px)}
            points.append(m.PointsAnnotation(timestamp=ts, type=m.PointsAnnotationType.LineList, thickness=2.0,
                                             outline_color=_colour(1, 1, 1, 0.9), points=[
                                                 _p2(*kp[a]) for pair in ("UN", "ND", "NP") for a in pair]))
            points.append(m.PointsAnnotation(timestamp=ts, type=m.PointsAnnotationType.Points, thickness=8.0,
                                             points=[_p2(*kp[k]) for k in "UNDP"],
                                             outline_colors=[_colour(*KEYPOINT_COLOURS[k]) for k in "UNDP"]))
            texts += [m.TextAnnotation(timestamp=ts, position=_p2(kp[k][0] + 6, kp[k][1]), text=k, font_size=14.0,
                                       text_color=_colour(*KEYPOINT_COLOURS[k]), background_color=_colour(0, 0, 0, 0.5))
                      for k in "UNDP"]
        self._log("annotations", m.ImageAnnotations(timestamp=ts, points=points, texts=texts), t_ns)

    def point_cloud(self, t_ns: int, frame, stride: int = CLOUD_STRIDE_PX,
                    frame_id: str = frames.CAMERA_OPTICAL) -> int:
        """The depth as coloured points in the camera frame; returns how many."""
        m = _fg()
        h, w = frame.depth_m.shape
        grid = np.zeros((h, w), bool)
        grid[::stride, ::stride] = True
        pts, uv = frame.intrinsics.depth_to_points(frame.depth_m, grid)
        rec = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgba", "u1", 4)])
        rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
        rec["rgba"][:, :3] = frame.color[uv[:, 1], uv[:, 0]]
        rec["rgba"][:, 3] = 255
        f32, u8 = m.PackedElementFieldNumericType.Float32, m.PackedElementFieldNumericType.Uint8
        fields = [m.PackedElementField(name=n, offset=o, type=f32) for n, o in (("x", 0), ("y", 4), ("z", 8))]
        fields += [m.PackedElementField(name=n, offset=12 + i, type=u8)
                   for i, n in enumerate(("red", "green", "blue", "alpha"))]
        self._log("points", m.PointCloud(timestamp=_timestamp(t_ns), frame_id=frame_id, pose=_pose(Transform()),
                                         point_stride=rec.itemsize, fields=fields, data=rec.tobytes()), t_ns)
        return len(pts)

    def pose(self, key: str, t_ns: int, X: Transform, frame_id: str = frames.BASE) -> None:
        m = _fg()
        self._log(key, m.PoseInFrame(timestamp=_timestamp(t_ns), frame_id=frame_id, pose=_pose(X)), t_ns)

    def json(self, key: str, t_ns: int, doc: dict) -> None:
        from harvest_core.serialize import to_jsonable

        self._log(key, to_jsonable(doc), t_ns)

    def log(self, t_ns: int, text: str, name: str = "harvest", level: str = "info") -> None:
        m = _fg()
        lv = {"debug": m.LogLevel.Debug, "info": m.LogLevel.Info, "warning": m.LogLevel.Warning,
              "error": m.LogLevel.Error}[level]
        self._log("log", m.Log(timestamp=_timestamp(t_ns), level=lv, message=text, name=name), t_ns)

    def cutter(self, t_ns: int, closed: bool) -> None:
        self.json("cutter", t_ns, {"closed": bool(closed), "timestamp_ns": int(t_ns)})

    def trajectory(self, t_ns: int, robot, plan, stride: int = 5) -> None:
        """The cutter's planned path (every ``stride``-th sample of the plan, FK of the TCP), its
        waypoints (pre-cut green, cut red, retreat blue) and the margins beside the cut."""
        m = _fg()
        tcp = np.array([robot.fk_matrix(q)[:3, 3] for q in plan.q[::stride]] + [robot.fk_matrix(plan.q[-1])[:3, 3]])
        c = plan.cut_pose
        margins = c.margins
        text = (f"cut {c.cut_distance_m * 1e3:.0f} mm from N; lateral {margins.lateral_mm:.1f} mm, depth "
                f"{margins.depth_mm:.1f} mm, along {margins.along_peduncle_mm:.1f} mm, angle {margins.angle_deg:.1f} deg, "
                f"clearance {margins.clearance_mm:.1f} mm")
        ts = _timestamp(t_ns)
        spheres = [m.SpherePrimitive(pose=_pose(Transform(np.eye(3), X.translation)), size=m.Vector3(x=0.015, y=0.015,
                                     z=0.015), color=_colour(*rgb)) for X, rgb in
                   ((c.pre_cut, (0.1, 0.8, 0.2)), (c.cut, (0.9, 0.1, 0.1)), (c.retreat, (0.2, 0.4, 1.0)))]
        entity = m.SceneEntity(
            timestamp=ts, frame_id=frames.BASE, id="plan", lines=[m.LinePrimitive(
                type=m.LinePrimitiveLineType.LineStrip, pose=_pose(Transform()), thickness=0.004,
                points=[m.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in tcp],
                color=_colour(1.0, 0.6, 0.0))], spheres=spheres,
            texts=[m.TextPrimitive(pose=_pose(Transform(np.eye(3), c.cut.translation + [0, 0, 0.04])), billboard=True,
                                   font_size=14.0, scale_invariant=True, color=_colour(1, 1, 1), text=text)])
        self._log("trajectory", m.SceneUpdate(entities=[entity]), t_ns)


# ---------------------------------------------------------------------- helpers
def _timestamp(t_ns: int):
    m = _fg()
    t = int(t_ns)
    return m.Timestamp(t // 1_000_000_000, t % 1_000_000_000)


def _vec(v):
    m = _fg()
    return m.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quat(X: Transform):
    m = _fg()
    x, y, z, w = X.as_quaternion()
    return m.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _pose(X: Transform):
    m = _fg()
    return m.Pose(position=_vec(X.translation), orientation=_quat(X))


def _p2(x, y):
    m = _fg()
    return m.Point2(x=float(x), y=float(y))


def _colour(r, g, b, a=1.0):
    m = _fg()
    return m.Color(r=float(r), g=float(g), b=float(b), a=float(a))
