"""What a cycle keeps: one record per view (:class:`View`) and one per cycle (:class:`CycleResult`).

Decides nothing; the values the deciding parts read and fill in, and their summaries for the
cycle log. A view carries its verdicts twice: as codes for code (``failure``, a
:class:`~harvest.cycle.outcomes.ViewFailure`, when it gave no estimate; ``doubts``, the
:class:`~harvest.cycle.trust.Doubt` codes of an estimate not trusted) and as sentences for
people (``error``, ``quality_reason``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvest.cycle.keypoints import Candidate
from harvest.cycle.outcomes import Outcome, ViewFailure
from harvest.cycle.trust import Doubt
from harvest_core.transforms import Transform


@dataclass(eq=False)
class View:
    """One capture and what perception made of it (kept in memory for reports); views
    compare by identity."""

    viewpoint: str
    q: np.ndarray
    X_B_T: Transform
    X_B_C: Transform
    frame: Any = None
    candidates: list = field(default_factory=list)
    chosen: Candidate | None = None
    pose: Any = None
    points_B: dict | None = None
    error: str = ""
    quality_ok: bool = False
    quality_reason: str = ""
    failure: ViewFailure | None = None
    """why there is no estimate (``points_B`` is None), else None"""
    doubts: tuple[Doubt, ...] = ()
    """why the estimate is not trusted (empty when it is, or when there is none)"""

    def summary(self) -> dict:
        d = {"viewpoint": self.viewpoint, "q_deg": np.round(np.degrees(self.q), 3).tolist(),
             "X_B_T": self.X_B_T.to_dict(), "X_B_C": self.X_B_C.to_dict(),
             "detections": [c.to_dict() for c in self.candidates[:5]],
             "chosen": self.chosen.to_dict() if self.chosen else None,
             "pose_C": self.pose.to_dict() if self.pose is not None else None,
             "keypoints_B": {k: [float(x) for x in v] for k, v in self.points_B.items()} if self.points_B else None,
             "quality_ok": self.quality_ok, "quality_reason": self.quality_reason, "error": self.error,
             "failure": self.failure.value if self.failure is not None else None,
             "doubts": [d.value for d in self.doubts]}
        return d


@dataclass
class CycleResult:
    index: int
    target: Any
    outcome: Outcome
    message: str
    views: list[View]
    plan: Any
    timings: dict
    transitions: list
    record: dict
    failure: Any = None
    """for the planning outcomes, what the planning error says for code (a
    :class:`~harvest.planning.verdicts.PlanFailure`: its blocker and check); else None"""

    @property
    def best_view(self) -> View | None:
        ok = [v for v in self.views if v.points_B is not None]
        return ok[-1] if ok else (self.views[-1] if self.views else None)
