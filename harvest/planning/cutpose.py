"""Cut poses from a peduncle node: where to put the cutter, and how much error it tolerates.

Input: the node's keypoints in the robot base frame B [m]: N (node), P (peduncle, where it
starts to bend), U and D (stem above and below N). Output: the cutter pose X_B_K at the
cut, a pre-cut pose and a retreat pose, with the joint solutions and the cut's margins.

This module is the entry point (:func:`generate_cut_pose`, :func:`iter_cut_poses`,
:func:`with_stroke`, and the error when no cut works); the parts, each with its own account:

* :mod:`harvest.planning.cut_geometry` — the keypoints, the cut point and blade frame, the
  stems against the blade plane;
* :mod:`harvest.planning.cut_search` — the settings, the score, the nominal and the wide search;
* :mod:`harvest.planning.cut_tolerance` — the cut's tolerance model (:func:`cut_margins`).

Their public names are importable from here too.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from harvest.planning.cut_geometry import (
    MIN_STEM_PEDUNCLE_ANGLE_DEG,
    NodeKeypoints,
    _backed_off_matrix,
    _plate_reach,
    _stem_crossing,
    cut_frame,
    stem_segments,
)
from harvest.planning.cut_search import (
    CLEARANCE_REF_M,
    W_CLEARANCE,
    W_DISTANCE,
    W_ROTATION,
    W_TILT,
    CutPose,
    CutSettings,
    _cuts_at_distance,
    _Search,
    _wide_cuts,
)
from harvest.planning.cut_tolerance import CutMargins, cut_margins, footprint_angle_limit, footprint_half_widths_mm
from harvest.planning.errors import (
    CollisionError,
    IKConvergenceError,
    JointLimitError,
    OutOfReachError,
    SingularityError,
)
from harvest.planning.ik import IKSolver
from harvest.planning.verdicts import Blocker, Check, CutCandidate, obstacle_blocker
from harvest_core.errors import InputError
from harvest_core.transforms import Transform

__all__ = ["CLEARANCE_REF_M", "MIN_STEM_PEDUNCLE_ANGLE_DEG", "W_CLEARANCE", "W_DISTANCE", "W_ROTATION", "W_TILT",
           "CutMargins", "CutPose", "CutSettings", "NodeKeypoints", "cut_frame", "cut_margins", "footprint_angle_limit",
           "footprint_half_widths_mm", "generate_cut_pose", "iter_cut_poses", "stem_segments", "with_stroke"]


def generate_cut_pose(node: NodeKeypoints, q_start, solver: IKSolver, checker=None,
                      settings: CutSettings | None = None) -> CutPose:
    """The best feasible cut for ``node`` seen from joints ``q_start`` (see :mod:`harvest.planning.cut_search`).

    ``solver``: an :class:`IKSolver` for a robot with a cutter (its ``min_singular_value``
    decides what counts as singular); ``checker``: an optional
    :class:`harvest.robot.collision.CollisionChecker` (obstacles and self-collision).
    Raises a :class:`PlanningError` subclass naming the reason when no candidate works.
    """
    tried: list[CutCandidate] = []
    for cut in iter_cut_poses(node, q_start, solver, checker, settings, tried):
        return cut
    raise _failure(node, tried)


def iter_cut_poses(node: NodeKeypoints, q_start, solver: IKSolver, checker=None,
                   settings: CutSettings | None = None, tried: list | None = None):
    """Feasible cuts, best first: the nominal search (by score within a cut distance; nearer
    distances first), then the wide search (:mod:`harvest.planning.cut_search`).

    Lazy: the planner takes the next one when a trajectory through the first fails a check,
    so the wide search only runs when every nominal cut failed (or there was none).
    ``tried`` collects a :class:`~harvest.planning.verdicts.CutCandidate` for every candidate looked at.
    """
    settings = settings or CutSettings()
    robot = solver.robot
    if robot.cutter is None:
        raise InputError("cut poses need a robot model with a cutter: RobotModel.load(name, cutter='default')")
    q_start = np.asarray(q_start, dtype=float)
    tried = [] if tried is None else tried
    point, x, z0, cut_d, length = cut_frame(node, robot.cutter, settings.cut_distance_m)
    # where the stem crowds the blade plane (sharp stem-peduncle angles), cut further out,
    # in steps of distance_step_m, never past P
    distances = [cut_d]
    while distances[-1] + settings.distance_step_m <= length - settings.keep_from_p_m and \
            len(distances) < settings.max_distance_steps:
        distances.append(distances[-1] + settings.distance_step_m)
    stems = stem_segments(checker) if checker is not None else []
    reach = _plate_reach(robot.cutter)
    ctx = _Search(node, x, length, q_start, solver, checker, settings, tried)
    for cut_d in distances:
        point = node.N + cut_d * x
        hit = _stem_crossing(stems, x, point, reach)
        if hit:
            tried.append(CutCandidate(0.0, f"collision (the {hit} crosses the blade plane inside the cutter) at "
                                           f"{cut_d * 1e3:.0f} mm", Check.BLADE_PLANE, "CollisionError", obstacle=hit))
            continue
        yield from _cuts_at_distance(ctx, point, cut_d, z0)
    if settings.wide:  # (lazily: only when the consumer wants more cuts than the nominal ones)
        yield from _wide_cuts(ctx, stems, reach, set(distances))


def with_stroke(cut: CutPose, distance_m: float, solver: IKSolver, checker=None,
                max_joint_change_rad: float = 0.7) -> CutPose | None:
    """``cut`` with its pre-cut and retreat poses backed off ``distance_m`` along the approach
    axis instead (a longer straight stroke is a via pose on that axis: the joint moves then end
    and start farther from the plant); None when that pose is not reachable on the cut's
    branch, jumps, or collides."""
    X_cut = cut.cut.as_matrix()
    X_pre = _backed_off_matrix(X_cut, distance_m)
    try:
        q_pre = solver.solve(X_pre, cut.q_cut).q
    except (OutOfReachError, JointLimitError, SingularityError, IKConvergenceError):
        return None
    if float(np.max(np.abs(q_pre - cut.q_cut))) > max_joint_change_rad:
        return None
    if checker is not None and not checker.is_free(q_pre):
        return None
    pose = Transform(X_pre[:3, :3], X_pre[:3, 3])
    return replace(cut, pre_cut=pose, retreat=pose, q_pre_cut=q_pre, q_retreat=q_pre.copy())


def _no_cut_blocker(head: Check, examples: list[CutCandidate]) -> Blocker | None:
    """What the no-cut error names, from the facts of the (first two) candidates it quotes and
    its head, the first that decides: a stem across the blade plane (the truss where a candidate
    quoted before it hit the truss), an IK failure (reach before joint limits), the joint-limits
    head, the first collision's obstacle, a collision that names none (nothing), the reach and
    singularity heads; else nothing. (Where it names nothing, and for the collision and
    out-of-reach heads, the diagnosis counts the candidates instead.)"""
    for i, c in enumerate(examples):
        if c.check is Check.BLADE_PLANE:
            return Blocker.TRUSS if any(e.blocker is Blocker.TRUSS for e in examples[:i]) else Blocker.STEM
    errors = {c.error for c in examples if c.check in (Check.NO_IK, Check.STROKE_IK, Check.STROKE_JUMP)}
    if errors & {"OutOfReachError", "SingularityError", "IKConvergenceError"}:
        return Blocker.REACH
    if "JointLimitError" in errors or head is Check.NO_CUT_JOINT_LIMIT:
        return Blocker.JOINT_LIMIT
    for c in examples:
        if c.obstacle:
            return obstacle_blocker(c.obstacle)
    if head is Check.NO_CUT_COLLISION or any(c.error == "CollisionError" for c in examples):
        return None
    if head in (Check.NO_CUT_REACH, Check.NO_CUT_SINGULARITY):
        return Blocker.REACH
    return None


def _failure(node, tried: list[CutCandidate]) -> Exception:
    """One error for a node where no candidate worked: the class of the most common reason
    (out of reach only when every candidate was), the counts and a few examples."""
    cats: dict[str, int] = {}
    for c in tried:
        if not c.feasible:
            cats[c.error or "other"] = cats.get(c.error or "other", 0) + 1
    counts = ", ".join(f"{n} x {k.replace('Error', '')}" for k, n in sorted(cats.items(), key=lambda kv: -kv[1]))
    examples = "; ".join(f"{c.rotation_deg:+.0f} deg: {c.text}" for c in tried[:2])
    summary = f"{len(tried)} candidates: {counts}; e.g. {examples}"
    at = np.round(node.N, 3).tolist()

    def named(head: Check) -> dict:
        return {"blocker": _no_cut_blocker(head, tried[:2]), "cause": head}

    if not cats or set(cats) == {"OutOfReachError"}:
        return OutOfReachError(f"node at {at} m is out of reach for every approach ({summary}): move the robot "
                               "closer or the plant", **named(Check.NO_CUT_REACH))
    main = max((k for k in cats if k != "OutOfReachError"), key=lambda k: cats[k])
    if main == "CollisionError":
        return CollisionError(f"no collision-free approach to the node at {at} m ({summary}): clear the scene, "
                              "allow a longer cut distance or use a slimmer cutter", **named(Check.NO_CUT_COLLISION))
    if main == "JointLimitError":
        return JointLimitError(f"no approach to the node at {at} m within the joint limits ({summary})",
                               **named(Check.NO_CUT_JOINT_LIMIT))
    if main == "SingularityError":
        return SingularityError(f"every approach to the node at {at} m passes near a singularity ({summary}): "
                                "move the robot base or the start configuration", **named(Check.NO_CUT_SINGULARITY))
    return OutOfReachError(f"no approach to the node at {at} m works ({summary})", **named(Check.NO_CUT))
