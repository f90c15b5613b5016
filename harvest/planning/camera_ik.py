"""Joints that put a camera on the flange at a wanted pose: inverse kinematics for a view.

Decides one thing: which configuration (if any) places the camera at ``X_B_C``, given the
camera mount ``X_T_C``; it is the arm's IK (:mod:`harvest.planning.ik`) through the cutter
TCP that the solver works in, nearest to the seed, refused when the arm would hit itself or
the floor. The simulated row uses it to choose scan poses, the harvest cycle to reach its
other views.
"""

from __future__ import annotations

import numpy as np

from harvest_core.errors import PlanningError
from harvest_core.transforms import Transform

SELF_CHECK_FLOOR_Z_M = -0.6
"""the floor (base frame, [m]) of the self-collision check of a view's configuration"""
SELF_CHECK_CLEARANCE_M = 0.01


def camera_ik(solver, X_B_C: Transform, X_T_C: Transform, q_seed, checker=None) -> np.ndarray | None:
    """Joints that put the camera at ``X_B_C`` (via the cutter TCP the solver works in), or None.

    The candidates come nearest to ``q_seed`` first; the first that refines onto the pose,
    passes ``checker`` (when given) and keeps the arm clear of itself and the floor is returned."""
    robot = solver.robot
    X_B_K = X_B_C @ X_T_C.inverse() @ robot.X_T_K
    try:
        qs, _, _ = solver.candidates(X_B_K, q_seed)
    except PlanningError:
        return None
    for q in qs:
        try:
            q = solver.refine(X_B_K, q)
        except PlanningError:
            continue
        if checker is not None and not checker.is_free(q):
            continue
        if not _self_free(robot, q):
            continue
        return q
    return None


_CHECKERS: dict = {}
"""one self-collision checker per robot model (by id), shared by every caller"""


def _self_free(robot, q) -> bool:
    from harvest.robot.collision import CollisionChecker
    from harvest.robot.obstacles import Floor

    key = id(robot)
    if key not in _CHECKERS:
        _CHECKERS[key] = CollisionChecker(robot, (Floor(SELF_CHECK_FLOOR_Z_M, "floor"),), SELF_CHECK_CLEARANCE_M)
    return bool(_CHECKERS[key].is_free(q))
