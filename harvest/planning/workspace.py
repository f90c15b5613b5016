"""The arm's standard configurations (the scan pose it starts from, the drop pose and where in the
crate's window to drop instead) and random plausible nodes inside its reach, for tests, benches
and dry runs."""

from __future__ import annotations

import numpy as np

from harvest.planning.cut_geometry import NodeKeypoints, _rotate_about
from harvest.robot import RobotModel

SCAN_DEG = (90.0, -120.0, 110.0, 10.0, 90.0, 0.0)
"""start (scan) configuration: elbow up, the cutter level and pointing along -y (the plant row)"""


def scan_configuration(robot: RobotModel) -> np.ndarray:
    """The default start configuration [rad] (:data:`SCAN_DEG`, for every UR size)."""
    return np.radians(SCAN_DEG)


def drop_configuration(robot: RobotModel) -> np.ndarray:
    """Drop pose: the scan configuration turned 90 deg about the base (the cutter over the +x side)."""
    q = scan_configuration(robot)
    q[0] += np.pi / 2
    return q


def drop_candidates(robot: RobotModel, solver, limits, position_limits, window_m, q_retreat, q_drop, q_next,
                    dt: float = 0.002, cache: dict | None = None) -> list:
    """Drop configurations to try, best first: the drop pose ``q_drop``, preceded by one inside
    the drop window (half-sizes ``window_m`` [m] in B around the drop pose's TCP) when that makes
    retreat -> drop -> ``q_next`` quicker (the moves' Ruckig durations at ``limits``). That one is
    the IK solution, seeded half-way between the retreat and next configurations, for that
    half-way configuration's cutter orientation (the truss falls whatever it is) at its TCP
    position clamped into the window. Without ``q_next`` or a window: ``[q_drop]``. ``cache``: a
    dict kept across calls with the same robot and limits (a planner's), where what depends on
    ``q_drop`` and ``q_next`` alone is kept (the drop pose's TCP, the move drop -> next)."""
    from harvest.planning.trajectory import move_duration
    from harvest_core.errors import PlanningError
    from harvest_core.transforms import Transform

    half = np.asarray(window_m, float)
    if q_next is None or not np.any(half > 0):
        return [q_drop]
    cache = {} if cache is None else cache
    q_mid = (np.asarray(q_retreat, float) + q_next) / 2
    X_mid = robot.fk(q_mid)
    key = (np.asarray(q_drop, float).tobytes(), np.asarray(q_next, float).tobytes(), dt)
    if key not in cache:
        cache.clear()  # (one drop pose and next configuration at a time)
        cache[key] = robot.fk(q_drop).translation, move_duration(q_drop, q_next, limits, dt)
    centre, drop_to_next = cache[key]
    target = Transform(X_mid.rotation, np.clip(X_mid.translation, centre - half, centre + half))
    try:
        q = solver.solve(target, q_mid).q
    except PlanningError:
        return [q_drop]
    if not position_limits.within(q):
        return [q_drop]

    via_window = move_duration(q_retreat, q, limits, dt) + move_duration(q, q_next, limits, dt)
    via_drop = move_duration(q_retreat, q_drop, limits, dt) + drop_to_next
    return [q, q_drop] if via_window < via_drop - dt else [q_drop]


def synthetic_node(rng: np.random.Generator, robot: RobotModel) -> NodeKeypoints:
    """A random plausible node in front of the robot (-y side, 0.65-0.85 of the upper arm +
    forearm length away) inside its reach: vertical-ish
    stem (tilt <= 15 deg), peduncle 35-70 mm long at 95-135 deg from N->U, turned toward the
    robot by at most 75 deg."""
    reach = abs(robot.dh[1][1]) + abs(robot.dh[1][2])
    N = np.array([rng.uniform(-0.3, 0.3) * reach, -rng.uniform(0.65, 0.85) * reach,
                  robot.dh[0][0] + rng.uniform(-0.15, 0.45) * reach])
    tilt = np.radians(rng.uniform(0, 15))
    az = rng.uniform(0, 2 * np.pi)
    up = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    toward_robot = np.array([0.0, 1.0, 0.0])
    side = toward_robot - (toward_robot @ up) * up
    side /= np.linalg.norm(side)
    side = _rotate_about(up, side, np.radians(rng.uniform(-75, 75)))
    alpha = np.radians(rng.uniform(95, 135))  # angle between N->P and N->U
    p_dir = np.cos(alpha) * up + np.sin(alpha) * side
    length = rng.uniform(0.035, 0.07)
    return NodeKeypoints(N=N, P=N + length * p_dir, U=N + 0.04 * up, D=N - 0.04 * up)
