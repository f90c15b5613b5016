"""Collision geometry (coal, through Pinocchio's ``GeometryModel``) and path checks.

The arm's links are bounded by capsules built from the DH geometry (segments between the
joint origins, moved sideways by the shoulder and elbow offsets along the joint axes; radii
from ``configs/robots/<name>.yaml``), the cutter by a capsule (body) and boxes (jaws,
throat, and the open gap between the jaws, which must stay clear of everything but the
peduncle) in its own frame, and the scene by simple shapes in the base frame: the main stem
as a cylinder, the truss as a sphere, the floor as a half-space.

Path checking is complete for the motion between samples by *conservative advancement*:
a point at distance ``r`` from joint j's axis moves at most ``r |dq_j|`` when joint j turns
by ``dq_j``, so no point of link group g (base, shoulder, upper arm, forearm, wrists 1-3,
cutter) moves more than ``delta_g = sum_j R[j, g] * (accumulated |dq_j|)``, where
``R[j, g]`` bounds the distance from joint j's axis to any point of group g (the DH link
lengths between them plus the part's size; see ``group_reach``, tested against sampled
part surfaces). For joint moves the r of each joint is instead measured at the current
configuration (each part's distance from each joint axis at anchor samples, plus how far the
later joints can move it; proof in :meth:`CollisionChecker.motion_steps`): about 0.6 of the
constant bound, ~30 % fewer queries. The pairs are checked in three classes: cutter and wrist 3 against the
obstacles, the other links against the obstacles, and self-collision. For a self pair the
bound is the distal part's own ``delta_g``: the pairs put a base, shoulder or upper-arm part
p against a distal part g (wrist 2, wrist 3, cutter), the joints up to p's move both
together, and seen from p each later joint j moves g's points by at most
``R[j, g] |dq_j|``, so their relative motion is at most ``sum_{j after p} R[j, g] |dq_j|
<= delta_g`` (tested on sampled part surfaces); joint 1 drops out too, as the base capsule
lies on its axis (:meth:`CollisionChecker.step_bounds`, tested on coal distances). If a class's smallest distance at a checked sample is
``d``, every configuration along the path until that class's ``delta`` reaches
``d - clearance`` keeps at least ``clearance``; the next check is placed at the first
sample where any class could have used up its margin. Checks are never skipped beyond the
bound, and never placed closer than it needs (dense checking of every 2 ms sample costs
several times more, measured in ``harvest bench plan``). Where a margin does not reach the
next sample, the advancement continues along the straight joint-space step between the
two samples, so the motion between samples is covered too. Where the cutter crawls past an
obstacle (a margin of a sample or two), the cutter and wrist 3 are bounded as one rigid body as
well, from their actual twist (:meth:`CollisionChecker.rigid_tool_steps`: the joints' motions
partly cancel there, and the per-joint bound is ~4-8x the tool's real motion).

Straight strokes move the cutter rigidly at constant orientation: for those the cutter's
pairs are instead covered by :meth:`CollisionChecker.swept_tool_clearance`, an exact lower
bound on the distance of the translating convex parts to the convex obstacles.

The parts: the scene's shapes in :mod:`harvest.robot.obstacles`, the robot's in
:mod:`harvest.robot.collision_parts`, the motion bounds in :mod:`harvest.robot.motion_bounds`,
the cutter-alone queries in :mod:`harvest.robot.tool_clearance`; this module builds the
checker from them and walks paths.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field

import numpy as np

from harvest.robot.collision_parts import SELF_PAIRS, Part, robot_parts
from harvest.robot.model import RobotModel
from harvest.robot.motion_bounds import MotionBounds, group_reach
from harvest.robot.obstacles import Box, Cylinder, Floor, Obstacle, Sphere, obstacle_geometry
from harvest.robot.tool_clearance import ToolClearance
from harvest_core.errors import InputError

# the obstacle shapes live in harvest.robot.obstacles; they stay importable from here
__all__ = ["Box", "CollisionChecker", "Cylinder", "Floor", "Obstacle", "PathCheck", "Sphere", "pair_parts",
           "set_obstacle_pose"]


RIGID_CRAWL = 2
"""the tool class certifying at most this many samples ahead starts the rigid-body bound"""
RIGID_WINDOW = 96
"""samples it covers then (each time)"""


@dataclass(frozen=True)
class PathCheck:
    ok: bool
    first_collision: int
    """index of the first sample closer than the clearance (-1: none)"""
    checks: int
    """distance queries made (one query = the closest pair of one class at one configuration)"""
    min_distance_m: float
    """smallest distance seen at the checked samples"""
    closest_pair: str


@dataclass
class CollisionChecker(MotionBounds, ToolClearance):
    """Distances between the robot (with its cutter, if any) and itself and the obstacles.

    ``min_clearance`` [m]: a configuration is free when every checked pair is at least this
    far apart. Not thread-safe (one Pinocchio ``GeometryData``). The motion bounds come from
    :class:`~harvest.robot.motion_bounds.MotionBounds`, the cutter-alone queries from
    :class:`~harvest.robot.tool_clearance.ToolClearance`.
    """

    robot: RobotModel
    obstacles: tuple = ()
    min_clearance: float = 0.0
    geom_model: object = field(init=False, repr=False)
    geom_data: object = field(init=False, repr=False)
    parts: list = field(init=False, repr=False)
    tool_parts: list = field(init=False, repr=False)
    pair_names: list = field(init=False, repr=False)
    pair_moving: np.ndarray = field(init=False, repr=False)
    reach_bound: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        import pinocchio as pin

        robot = self.robot
        gm = pin.GeometryModel()
        parts: list[Part] = []

        def add(name, group, joint, geometry, placement: np.ndarray):
            gm.addGeometryObject(pin.GeometryObject(name, joint, pin.SE3(placement[:3, :3].copy(),
                                                                          placement[:3, 3].copy()), geometry))
            parts.append(Part(name, group, joint))

        # link capsules from the zero configuration, the cutter in the flange frame
        placements = robot.joint_placements(np.zeros(robot.dof))  # base, joints 1..6, tcp
        robot_prims, tool_length = robot_parts(robot, placements)
        for name, group, joint, geometry, placement in robot_prims:
            add(name, group, joint, geometry, placement)
        n_robot = len(parts)
        for ob in self.obstacles:
            if "-" in ob.name:
                raise InputError(f"obstacle name {ob.name!r} contains '-', which joins the names of a pair")
            group, geometry, placement = obstacle_geometry(ob)
            add(ob.name, group, 0, geometry, placement)

        pair_names, moving, pair_list = [], [], []
        for i in range(n_robot):
            for j in range(i + 1, len(parts)):
                gi, gj = parts[i].group, parts[j].group
                if j < n_robot:
                    if (gi, gj) not in SELF_PAIRS:
                        continue
                    moving.append(2.0)
                else:
                    if gi == 0 or (gj == -2 and gi <= 1):  # the base stands on the floor, never moves
                        continue
                    moving.append(1.0)
                gm.addCollisionPair(pin.CollisionPair(i, j))
                pair_list.append((i, j))
                pair_names.append(f"{parts[i].name}-{parts[j].name}")
        # the same pairs split in three classes, each in its own model so that one
        # computeDistances call returns the class's closest pair: cutter and wrist 3 against
        # obstacles, the other links against obstacles, and self-collision
        classes = {"tool": [], "arm": [], "self": []}
        for i, j in pair_list:
            key = "self" if j < n_robot else ("tool" if parts[i].group >= 6 else "arm")
            classes[key].append((i, j))
        self._class_models = {}
        for key, pairs in classes.items():
            if not pairs:
                continue
            sub = pin.GeometryModel()
            for obj in gm.geometryObjects:
                sub.addGeometryObject(pin.GeometryObject(obj))
            for i, j in pairs:
                sub.addCollisionPair(pin.CollisionPair(i, j))
            self._class_models[key] = (sub, pin.GeometryData(sub))
        self.geom_model = gm
        self.geom_data = pin.GeometryData(gm)
        self.parts = parts
        self.pair_names = pair_names
        self.pair_moving = np.asarray(moving)
        self._init_tool_clearance(gm, parts)
        self.reach_bound, self.group_reach = group_reach(robot, tool_length)
        self._init_motion_bounds(gm, parts, n_robot, placements)

    # queries -----------------------------------------------------------------------
    def distances(self, q) -> np.ndarray:
        """Distance [m] of every checked pair at ``q`` (negative: penetration, may be 0)."""
        import pinocchio as pin

        q = np.asarray(q, dtype=float)
        pin.computeDistances(self.robot.model, self.robot.data, self.geom_model, self.geom_data, q)
        return np.array([r.min_distance for r in self.geom_data.distanceResults])

    def min_distance(self, q) -> tuple[float, str]:
        """(smallest distance [m], the pair's name) at ``q`` over every checked pair."""
        import pinocchio as pin

        if not self.pair_names:
            return np.inf, ""
        model, data = self.robot.model, self.robot.data
        pin.forwardKinematics(model, data, np.asarray(q, dtype=float))
        best, best_at = np.inf, None
        for gm, gd in self._class_models.values():
            pin.updateGeometryPlacements(model, data, gm, gd)
            k = pin.computeDistances(gm, gd)
            d = gd.distanceResults[k].min_distance
            if d < best:
                best, best_at = d, (gm, k)
        return float(best), self._pair_name(*best_at)

    @property
    def query_classes(self) -> int:
        """Distance queries one :meth:`min_distance` call makes (one per pair class)."""
        return len(self._class_models)

    def obstacle_radius(self, name: str) -> float | None:
        """Radius [m] of a cylinder or sphere obstacle, None if there is no such obstacle."""
        for k in self._obstacle_ids:
            obj = self.geom_model.geometryObjects[k]
            if obj.name == name and hasattr(obj.geometry, "radius"):
                return float(obj.geometry.radius)
        return None

    def is_free(self, q) -> bool:
        return self.min_distance(q)[0] >= self.min_clearance

    def check_path(self, qs: np.ndarray, tool_steps: np.ndarray | None = None, skip_tool: bool = False,
                   stop: int | None = None) -> PathCheck:
        """Check a densely sampled joint path (n, dof) by conservative advancement (see the
        module docstring). Returns where it first comes closer than ``min_clearance``.

        ``tool_steps`` (n - 1,) [m], optional: a tighter bound on how far any point of the
        wrist-3 link and the cutter moves in each step (e.g. along a straight stroke: the
        TCP's travel plus the measured deviation of the joint spline from the line, where the
        orientation is constant); NaN entries fall back to the joint bound.
        ``skip_tool``: leave the cutter/wrist-3 vs obstacle pairs out of the advancement (the
        caller covers them otherwise, e.g. with :meth:`swept_tool_clearance` on a straight
        stroke); they are still measured at every checked sample.
        ``stop``: end once the path up to sample ``stop`` is certified free (ok), the bounds and
        queries before that being exactly those of the whole path's check: a collision it reports
        is the whole check's first one, and one the whole check reports at ``stop`` or later
        shows as none.
        """
        qs = np.asarray(qs, dtype=float)
        if len(qs) == 0 or not self.pair_names:
            return PathCheck(True, -1, 0, np.inf, "")
        import pinocchio as pin

        steps = self.step_bounds(qs, not skip_tool)  # (n - 1, 11): bound on the motion of any point of each group [m]
        # (per group rows: a max over 2-5 rows of length n is ~5x faster in numpy than over
        # n rows of 2-5; same values, the same cumulative sums, so the same windows)
        rows = np.ascontiguousarray(steps.T)
        tool_col = rows[6:8].max(axis=0)  # (wrist 3 and the cutter)
        if tool_steps is not None:
            ts = np.asarray(tool_steps, float)
            tool_col = np.where(np.isfinite(ts), np.minimum(ts, tool_col), tool_col)
        cum = np.zeros((3, len(qs)))
        np.cumsum(tool_col, out=cum[0, 1:])
        np.cumsum(rows[1:6].max(axis=0), out=cum[1, 1:])
        # self pairs: the distal part's motion relative to the proximal one (base, shoulder or
        # upper arm) is at most its own bound (module docstring); this was the sum of both
        # parts' bounds, which counts the joints before the proximal part twice although they
        # move both parts together (~16 % of the self-collision queries saved); nor does
        # joint 1 change a distance to the base (step_bounds' columns 8-10)
        np.cumsum(rows[8:].max(axis=0), out=cum[2, 1:])
        # Speed (the loop below runs ~100 times per segment, so its Python overhead is most of
        # the cost of a query): the travel columns as Python lists searched with bisect (a
        # numpy searchsorted call on a scalar costs ~10x more), each class's distance-result
        # vector looked up once, and the pair's name only built for the answer. The queries,
        # their order and the windows are exactly those of the plain loop.
        travel = dict(zip(("tool", "arm", "self"), cum.tolist()))
        # each class keeps its own certified window: it is evaluated again only where its
        # window ends (most checks then query one class, not three)
        keys = [k for k in self._class_models if not (skip_tool and k == "tool")]
        classes = [(*self._class_models[k], travel[k]) for k in keys]
        if not classes:
            return PathCheck(True, -1, 0, np.inf, "")
        model, data = self.robot.model, self.robot.data
        clearance = self.min_clearance
        fk, update, distances = pin.forwardKinematics, pin.updateGeometryPlacements, pin.computeDistances
        n = len(qs)
        cols = [col for _gm, _gd, col in classes]
        results = [gd.distanceResults for _gm, gd, _col in classes]
        nc = len(classes)
        # where the tool class crawls (a margin of a sample or two: the cutter passing close to
        # the stem), the next RIGID_WINDOW steps get the tool's rigid-body bound too
        # (rigid_tool_steps: ~0.2 ms for them, worth it only there; a smaller valid bound ahead
        # of the certified windows leaves the check complete)
        use_rigid = "tool" in keys and self.rigid_tool_bound and self._rigid_tool is not None
        tool_class = keys.index("tool") if use_rigid else -1
        rigid_upto = 0  # (the samples before have the rigid-body bound already)
        certified = [-1] * nc  # last sample index each class has certified
        checks, best, best_at = 0, np.inf, None
        last = n - 1

        i = 0
        while True:
            fk(model, data, qs[i])
            for c in range(nc):
                cert = certified[c]
                if cert > i or (cert == i and i == last):
                    continue
                gm, gd, _ = classes[c]
                checks += 1
                update(model, data, gm, gd)
                k = distances(gm, gd)
                dist = results[c][k].min_distance
                if dist < best:
                    best, best_at = dist, (gm, k)
                if dist < clearance:
                    return PathCheck(False, i, checks, dist, self._pair_name(*best_at))
                if i == last:
                    certified[c] = i
                    continue
                col = cols[c]
                j = bisect_right(col, col[i] + dist - clearance) - 1
                if c == tool_class and j <= i + RIGID_CRAWL and i >= rigid_upto:
                    rigid_upto = min(i + RIGID_WINDOW, last)
                    tool_col[i:rigid_upto] = np.minimum(tool_col[i:rigid_upto], self.rigid_tool_steps(qs[i:rigid_upto + 1]))
                    col[i + 1:] = (col[i] + np.cumsum(tool_col[i:])).tolist()
                    j = bisect_right(col, col[i] + dist - clearance) - 1
                if j <= i:
                    # the margin does not reach the next sample: advance along the straight
                    # joint-space step between the two samples
                    step = col[i + 1] - col[i]
                    t = 0.0
                    for _ in range(64):
                        t += (dist - clearance) / step if step > 0 else 1.0
                        if t >= 1.0:
                            break
                        fk(model, data, qs[i] + t * (qs[i + 1] - qs[i]))
                        checks += 1
                        update(model, data, gm, gd)
                        k = distances(gm, gd)
                        dist = results[c][k].min_distance
                        if dist < best:
                            best, best_at = dist, (gm, k)
                        if dist < clearance:
                            return PathCheck(False, i, checks, dist, self._pair_name(*best_at))
                    else:
                        return PathCheck(False, i, checks, dist, self._pair_name(*best_at))
                    fk(model, data, qs[i])
                    j = i + 1
                certified[c] = j
            low = min(certified)
            if (stop is not None and low >= stop) or (low >= last and i == last):
                return PathCheck(True, -1, checks, best, self._pair_name(*best_at) if best_at else "")
            i = min(max(low, i + 1), last)

    def _pair_name(self, gm, k: int) -> str:
        pair = gm.collisionPairs[k]
        return f"{self.parts[pair.first].name}-{self.parts[pair.second].name}"


def pair_parts(pair: str) -> tuple[str, str]:
    """The two names in a pair's name as the checker reports it (``"cutter_body-stem"``: the robot
    part first, then the obstacle, or for self-collision the other robot part); ``("", "")`` for
    ``""`` (no pair). Names hold no ``-``, so this is the inverse of joining them."""
    first, _, second = pair.partition("-")
    return first, second


def set_obstacle_pose(checker: CollisionChecker, name: str, rotation, translation) -> None:
    """Move obstacle ``name`` (its shape and size stay) to a new pose in the base frame."""
    import pinocchio as pin

    gid = checker.geom_model.getGeometryId(name)
    if gid >= len(checker.geom_model.geometryObjects):
        raise InputError(f"no obstacle named {name!r}; known: {[p.name for p in checker.parts if p.group < 0]}")
    placement = pin.SE3(np.asarray(rotation, float).copy(), np.asarray(translation, float).copy())
    checker.geom_model.geometryObjects[gid].placement = placement
    checker._tool_obstacles_placed = False
    for sub, _data in checker._class_models.values():
        sub.geometryObjects[gid].placement = placement
