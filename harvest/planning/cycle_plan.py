"""The planned cut cycle as one trajectory: :class:`CyclePlan` (the segments joined into 500 Hz
samples, the cut pose, the check report, timings) and :func:`concatenate`, which joins segments."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.planning.checks import CheckReport
from harvest.planning.cut_geometry import NodeKeypoints
from harvest.planning.cut_search import CutPose
from harvest.planning.trajectory import Segment


@dataclass(frozen=True)
class CyclePlan:
    node: NodeKeypoints
    cut_pose: CutPose
    segments: list
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    report: CheckReport
    through_speed_m_s: float
    timings_ms: dict

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def waypoints(self) -> dict[str, np.ndarray]:
        c = self.cut_pose
        return {"start": self.q[0], "pre_cut": c.q_pre_cut, "cut": c.q_cut, "retreat": c.q_retreat,
                "drop": self.q[-1]}

    def to_dict(self) -> dict:
        """The plan for the cycle log (JSON). ``cut_pose.tried``: [rotation_deg, sentence, blocker]
        per candidate (the blocker's value or null; logs written before it was there hold
        [rotation_deg, sentence] pairs, which name no blocker)."""
        c = self.cut_pose
        return {
            "node": self.node.to_dict(),
            "cut_pose": {"cut": c.cut.to_dict(), "pre_cut": c.pre_cut.to_dict(), "retreat": c.retreat.to_dict(),
                         "rotation_deg": c.rotation_deg, "score": c.score, "cut_distance_m": c.cut_distance_m,
                         "tried": [t.to_list() for t in c.tried]},
            "margins": c.margins.to_dict(),
            "waypoints_rad": {k: [float(x) for x in v] for k, v in self.waypoints().items()},
            "segments": [{"name": s.name, "kind": s.kind, "duration_s": s.duration} for s in self.segments],
            "duration_s": self.duration_s,
            "through_speed_m_s": self.through_speed_m_s,
            "checks": self.report.to_dict(),
            "timings_ms": self.timings_ms,
            "dt_s": float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0,
        }


def concatenate(segments: list[Segment]):
    """Join segments end to start (the shared sample appears once): t, q, qd, qdd and the
    per-step cutter motion bound (NaN where only the joint bound applies)."""
    ts, qs, qds, qdds, tools = [], [], [], [], []
    offset = 0.0
    for i, s in enumerate(segments):
        k = 0 if i == 0 else 1
        ts.append(s.t[k:] + offset)
        qs.append(s.q[k:])
        qds.append(s.qd[k:])
        qdds.append(s.qdd[k:])
        tools.append(s.tool_steps if s.tool_steps is not None else np.full(len(s.t) - 1, np.nan))
        offset += s.duration
    return (np.concatenate(ts), np.concatenate(qs), np.concatenate(qds), np.concatenate(qdds),
            np.concatenate(tools))
