"""Why a node was not harvested: what blocks it, as a value (:class:`Blocker`) and a sentence.

The planner records every cut candidate it looked at (``CutPose.tried``: a
:class:`~harvest.planning.verdicts.CutCandidate` each, with the facts its blocker follows from)
and raises errors that carry the blocker of their cause (``exc.blocker``, ``exc.cause``; a
cycle keeps them as a :class:`~harvest.planning.verdicts.PlanFailure`). :func:`candidate_counts`
sums the candidates, :func:`diagnose_planning` names the main blocker of a node; the messages
only make the sentence. The categories:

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

from dataclasses import dataclass, field

from harvest.planning.verdicts import Blocker, CutCandidate, PlanFailure, failure_of, obstacle_blocker

__all__ = ["Blocker", "CutCandidate", "Diagnosis", "PlanFailure", "candidate_counts", "diagnose_outcome",
           "diagnose_planning", "failure_of", "obstacle_blocker", "replan_record"]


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
    """Candidates per :class:`Blocker` over ``tried`` (:class:`CutCandidate` records; one that
    sums up N candidates counts N; feasible ones and those that name nothing are left out)."""
    counts: dict = {}
    for c in tried:
        b = c.blocker
        if b is not None:
            counts[b] = counts.get(b, 0) + c.count
    return counts


def diagnose_planning(tried, error="", failure: PlanFailure | None = None) -> Diagnosis:
    """The blocker of a node the planner found no cycle for: the one its error names (a
    trajectory that collided, a limit; ``failure``, or the error's own when ``error`` is the
    exception), else the most common among the candidates, out of reach only when nothing else
    blocked (also where the error sums up the candidates: no collision-free cut, none in reach).
    ``error``: the exception or its message (the sentence's first part); without a failure the
    error names nothing."""
    if not isinstance(error, str):
        failure = failure if failure is not None else failure_of(error)
        error = str(error)
    counts = candidate_counts(tried)
    main = failure.blocker if failure is not None else None
    if failure is None or failure.candidates_decide:
        ranked = sorted(counts.items(), key=lambda kv: -kv[1])
        others = [k for k, _ in ranked if k != Blocker.REACH]
        main = others[0] if others else (ranked[0][0] if ranked else main or Blocker.REACH)
    share = ", ".join(f"{k.value} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))
    first = error.split(" (")[0] if error else ""
    detail = f"{first}; candidates blocked by: {share}" if share else first
    return Diagnosis(main, detail, counts)


def diagnose_outcome(outcome: str, message: str, tried=None, failure: PlanFailure | None = None) -> Diagnosis:
    """The blocker of a cycle that ended with ``outcome`` (``harvest.cycle.Outcome`` values)
    and ``message``: perception outcomes are perception, no scan pose is reach, the planning
    outcomes are what the planning error (``failure``) and the planner's record (``tried``,
    where known) say (:func:`diagnose_planning`)."""
    if outcome in ("harvested", "planned"):
        return Diagnosis(Blocker.NONE, "")
    if outcome in ("no_node", "low_quality", "no_depth", "bad_input"):
        return Diagnosis(Blocker.PERCEPTION, f"{outcome}: {message.splitlines()[0] if message else ''}")
    if outcome == "no_scan_pose":
        return Diagnosis(Blocker.REACH, f"no scan view reachable: {message}")
    if outcome in ("collision", "out_of_reach", "planning_failed"):
        return diagnose_planning(tried or [], message, failure)
    return Diagnosis(Blocker.OTHER, f"{outcome}: {message.splitlines()[0] if message else ''}")


def replan_record(rec: dict):
    """(planner, node, q_start, q_drop, tried, error) for a logged cycle that has base-frame
    keypoints: its best estimate re-planned with the cell's planning settings (as ``harvest
    replay`` does), the candidates' record collected, the planning error (None: it plans now);
    None when the record has no estimate."""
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
    error = None
    try:
        planner.plan(node, q_start, q_drop)
    except PlanningError as exc:
        error = exc
        try:
            planner.set_scene(node)
            for _ in iter_cut_poses(node, q_start, planner.solver, planner.checker, planner.settings.cut, tried):
                pass
        except PlanningError:
            pass
    return planner, node, q_start, q_drop, tried, error
