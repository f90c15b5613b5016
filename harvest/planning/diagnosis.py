"""Why a node was not harvested: what blocks it, as a value (:class:`Blocker`) and a sentence.

The planner records every cut candidate it looked at with its outcome (``CutPose.tried``, the
failure messages of :class:`~harvest.planning.plan.Planner`); :func:`blocker_of` reads one
outcome, :func:`diagnose_planning` sums them over a node's candidates. The categories:

* ``stem``: the stem (above or below N) is in the cutter's way, or crosses the blade plane;
* ``truss``: the truss (the fruit hanging from P) is in the way;
* ``neighbour``: another node's truss, peduncle or stem (only where a scene knows them: the
  planner's model holds the node's own plant alone; ``bench harvest`` checks the true scene);
* ``reach``: outside the arm's workspace from this trolley stop (no IK, near a singularity,
  the floor or trolley deck, no scan view reachable);
* ``joint_limit``: solutions exist, but outside the joint limits, or the arm in its own way;
* ``perception``: the estimate is what failed (not trusted, no node seen, no depth), or it was
  wrong enough that the cut missed or went to a neighbour, or it plans as blocked where the
  true pose does not (benchmarks, which know the truth);
* ``other``: an arm or camera fault, an interruption (nothing about the node).
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass, field


class Blocker(enum.StrEnum):
    NONE = "none"
    STEM = "stem"
    TRUSS = "truss"
    NEIGHBOUR = "neighbour"
    REACH = "reach"
    JOINT_LIMIT = "joint_limit"
    PERCEPTION = "perception"
    OTHER = "other"
    """an arm or camera fault, an interruption: nothing about the node"""


_ARM_PARTS = ("base", "shoulder", "upper_arm", "elbow", "forearm", "wrist_1", "wrist_2", "wrist_3", "cutter")
_PAIR = re.compile(r"([a-z_0-9]+)-([a-z_0-9]+)")
_TIMES = re.compile(r" x (\d+) candidates")


def obstacle_blocker(name: str) -> Blocker:
    """The category of an obstacle (or robot part, for self-collision) by its name."""
    if name.startswith("neighbour"):
        return Blocker.NEIGHBOUR
    if "stem" in name:
        return Blocker.STEM
    if "truss" in name or "fruit" in name:
        return Blocker.TRUSS
    if "floor" in name:
        return Blocker.REACH
    if any(name.startswith(p) for p in _ARM_PARTS):
        return Blocker.JOINT_LIMIT  # the arm in its own way (self-collision)
    return Blocker.REACH


def blocker_of(outcome: str) -> Blocker | None:
    """The category of one candidate's outcome or one failure message (None for a success or
    an outcome that names nothing)."""
    text = outcome.strip()
    if text.startswith("ok"):
        return None
    if "crosses the blade plane" in text:
        return Blocker.TRUSS if "truss" in text.split("crosses")[0] else Blocker.STEM
    for name, cat in (("OutOfReachError", Blocker.REACH), ("SingularityError", Blocker.REACH),
                      ("IKConvergenceError", Blocker.REACH), ("JointLimitError", Blocker.JOINT_LIMIT)):
        if name in text:
            return cat
    if "joint limit" in text or "breaks a limit" in text or "over the limit" in text:
        return Blocker.JOINT_LIMIT
    pairs = _PAIR.findall(text)
    for a, b in pairs:
        # a robot part against an obstacle (or a robot part: self-collision)
        if a.startswith(_ARM_PARTS) or a.startswith("cutter"):
            return obstacle_blocker(b)
    if "collision" in text or "collides" in text:
        return Blocker.STEM if "stem" in text else Blocker.TRUSS if "truss" in text else None
    if "out of reach" in text or "singular" in text:
        return Blocker.REACH
    return None


@dataclass(frozen=True)
class Diagnosis:
    """What blocks a node: the main :class:`Blocker`, a sentence, and the count of candidates
    per blocker (from the planner's record, where there is one)."""

    blocker: Blocker
    detail: str
    counts: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"blocker": self.blocker.value, "detail": self.detail,
                "counts": {k.value if isinstance(k, Blocker) else str(k): v for k, v in self.counts.items()}}


def candidate_counts(tried) -> dict:
    """Candidates per :class:`Blocker` over ``tried`` [(rotation_deg, outcome)] (an outcome
    that summarises "x N candidates" counts N)."""
    counts: dict = {}
    for _deg, outcome in tried:
        b = blocker_of(outcome)
        if b is None:
            continue
        m = _TIMES.search(outcome)
        counts[b] = counts.get(b, 0) + (int(m.group(1)) if m else 1)
    return counts


def diagnose_planning(tried, error: str = "") -> Diagnosis:
    """The blocker of a node the planner found no cycle for: the category of the final error
    where it names one (a trajectory that collided, a limit), else the most common category
    among the candidates, out of reach only when nothing else blocked."""
    counts = candidate_counts(tried)
    main = blocker_of(error) if error else None
    if main is None or "no collision-free approach" in error or "out of reach for every approach" in error:
        ranked = sorted(counts.items(), key=lambda kv: -kv[1])
        others = [k for k, _ in ranked if k != Blocker.REACH]
        main = others[0] if others else (ranked[0][0] if ranked else main or Blocker.REACH)
    share = ", ".join(f"{k.value} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))
    first = error.split(" (")[0] if error else ""
    detail = f"{first}; candidates blocked by: {share}" if share else first
    return Diagnosis(main, detail, counts)


def diagnose_outcome(outcome: str, message: str, tried=None) -> Diagnosis:
    """The blocker of a cycle that ended with ``outcome`` (``harvest.cycle.Outcome`` values)
    and ``message``: perception outcomes are perception, no scan pose is reach, the planning
    outcomes are what the planner's record says (:func:`diagnose_planning`; ``tried`` where
    known, else the message alone)."""
    if outcome in ("harvested", "planned"):
        return Diagnosis(Blocker.NONE, "")
    if outcome in ("no_node", "low_quality", "no_depth", "bad_input"):
        return Diagnosis(Blocker.PERCEPTION, f"{outcome}: {message.splitlines()[0] if message else ''}")
    if outcome == "no_scan_pose":
        return Diagnosis(Blocker.REACH, f"no scan view reachable: {message}")
    if outcome in ("collision", "out_of_reach", "planning_failed"):
        return diagnose_planning(tried or [], message)
    return Diagnosis(Blocker.OTHER, f"{outcome}: {message.splitlines()[0] if message else ''}")


def replan_record(rec: dict):
    """(planner, node, q_start, q_drop, tried, error) for a logged cycle that has base-frame
    keypoints: its best estimate re-planned with the cell's planning settings (as ``harvest
    replay`` does), the candidates' record collected; None when the record has no estimate."""
    import numpy as np

    from harvest.planning.cut_geometry import NodeKeypoints
    from harvest.planning.cut_search import CutSettings
    from harvest.planning.cutpose import iter_cut_poses
    from harvest.planning.plan import Planner, PlanSettings
    from harvest.robot import RobotModel
    from harvest_core.errors import PlanningError

    views = [v for v in rec.get("views", []) if v.get("keypoints_B")]
    if not views or "planning" not in rec:
        return None
    trusted = [v for v in views if v.get("quality_ok")]  # the cycle plans on a trusted view's estimate
    pl = rec["planning"]
    robot = RobotModel.load(pl["robot"], cutter=pl["cutter"])
    planner = Planner(robot, PlanSettings(speed_fraction=pl["speed_fraction"], floor_z_m=pl["floor_z_m"],
                                          cut=CutSettings(cut_distance_m=pl["cut_distance_mm"] / 1000)))
    view = (trusted or views)[-1]
    kp = view["keypoints_B"]
    try:
        node = NodeKeypoints.from_points(kp["N"], kp["P"], kp["U"], kp["D"])
    except PlanningError:
        return None
    q_start, q_drop = np.radians(view["q_deg"]), np.radians(pl["q_drop_deg"])
    tried: list = []
    error = ""
    try:
        planner.plan(node, q_start, q_drop)
    except PlanningError as exc:
        error = str(exc)
        try:
            planner.set_scene(node)
            for _ in iter_cut_poses(node, q_start, planner.solver, planner.checker, planner.settings.cut, tried):
                pass
        except PlanningError:
            pass
    return planner, node, q_start, q_drop, tried, error
