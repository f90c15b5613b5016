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
    tried: list[tuple[float, str]] = []
    for cut in iter_cut_poses(node, q_start, solver, checker, settings, tried):
        return cut
    raise _failure(node, tried)


def iter_cut_poses(node: NodeKeypoints, q_start, solver: IKSolver, checker=None,
                   settings: CutSettings | None = None, tried: list | None = None):
    """Feasible cuts, best first: the nominal search (by score within a cut distance; nearer
    distances first), then the wide search (:mod:`harvest.planning.cut_search`).

    Lazy: the planner takes the next one when a trajectory through the first fails a check,
    so the wide search only runs when every nominal cut failed (or there was none).
    ``tried`` collects (rotation_deg, outcome) for every candidate looked at.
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
            tried.append((0.0, f"collision (the {hit} crosses the blade plane inside the cutter) at {cut_d * 1e3:.0f} mm"))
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


def _category(outcome: str) -> str:
    for name in ("OutOfReachError", "JointLimitError", "SingularityError", "IKConvergenceError", "CollisionError"):
        if name in outcome:
            return name
    return "CollisionError" if "collision" in outcome else "other"


def _failure(node, tried) -> Exception:
    """One error for a node where no candidate worked: the class of the most common reason
    (out of reach only when every candidate was), the counts and a few examples."""
    cats: dict[str, int] = {}
    for _, o in tried:
        if not o.startswith("ok"):
            cats[_category(o)] = cats.get(_category(o), 0) + 1
    counts = ", ".join(f"{n} x {k.replace('Error', '')}" for k, n in sorted(cats.items(), key=lambda kv: -kv[1]))
    examples = "; ".join(f"{d:+.0f} deg: {o}" for d, o in tried[:2])
    summary = f"{len(tried)} candidates: {counts}; e.g. {examples}"
    at = np.round(node.N, 3).tolist()
    if not cats or set(cats) == {"OutOfReachError"}:
        return OutOfReachError(f"node at {at} m is out of reach for every approach ({summary}): move the robot "
                               "closer or the plant")
    main = max((k for k in cats if k != "OutOfReachError"), key=lambda k: cats[k])
    if main == "CollisionError":
        return CollisionError(f"no collision-free approach to the node at {at} m ({summary}): clear the scene, "
                              "allow a longer cut distance or use a slimmer cutter")
    if main == "JointLimitError":
        return JointLimitError(f"no approach to the node at {at} m within the joint limits ({summary})")
    if main == "SingularityError":
        return SingularityError(f"every approach to the node at {at} m passes near a singularity ({summary}): "
                                "move the robot base or the start configuration")
    return OutOfReachError(f"no approach to the node at {at} m works ({summary})")
