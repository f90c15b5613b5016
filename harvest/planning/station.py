"""Where to stop the trolley: another stop along the row (and lift height) when the arm cannot
look at or cut a node from the one in front of it.

A trolley on the heating pipes moves along the row (x of the row) and lifts the arm (z); its
distance to the row is fixed by the rails. The default stop stands in front of the node
(``base_pose_for``: the base ``row_distance_m`` into the aisle, ``base_below_node_m`` below
N, facing the row). Where a node's views or its cut need the arm to reach sideways along the
row (a peduncle pointing into the aisle puts the square-on view V1 beside the node), a stop
shifted along the row, or lifted, brings them inside the arm's reach.

:func:`station_offsets` lists the candidate shifts nearest first; :func:`find_station` returns
the first stop where a test (a reachable scan view, a plannable cut) passes;
:func:`restation_targets` gives a simulated row's targets without a reachable scan view
another stop, :func:`cut_station` the stop from which an estimated node's cut plans. The cycle
and the simulated row call these; this module only decides (it moves nothing).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from harvest_core.transforms import Transform

ALONG_ROW_M = (0.1, -0.1, 0.2, -0.2, 0.3, -0.3)
"""trolley shifts along the row tried (nearest first) [m]"""
LIFT_M = (0.0, 0.1, -0.1, 0.2)
"""lift changes tried at each shift [m] (the lift's travel is what the cell allows; these are
small against a high-wire lift's ~2 m)"""


@dataclass(frozen=True)
class Station:
    """A trolley stop: its pose ``X_W_B`` and its shift from the default stop [m]."""

    X_W_B: Transform
    along_row_m: float
    lift_m: float

    @property
    def shifted(self) -> bool:
        return self.along_row_m != 0.0 or self.lift_m != 0.0

    def describe(self) -> str:
        if not self.shifted:
            return "the stop in front of the node"
        return f"the stop {self.along_row_m * 100:+.0f} cm along the row, lift {self.lift_m * 100:+.0f} cm"


def station_offsets(along_row_m=ALONG_ROW_M, lift_m=LIFT_M) -> list[tuple[float, float]]:
    """(along the row, lift) shifts [m], nearest first (the lift counts double: it is slower than
    the trolley and changes how the arm sees the node more)."""
    offsets = {(0.0, 0.0)} | {(float(a), float(z)) for a in (0.0,) + tuple(along_row_m) for z in lift_m}
    return sorted(offsets, key=lambda o: (abs(o[0]) + 2 * abs(o[1]), -o[0], o[1]))


def shifted_station(X_W_B: Transform, row_axis_W, along_row_m: float, lift_m: float) -> Transform:
    """``X_W_B`` moved by ``along_row_m`` along the row axis (a unit vector in W) and
    ``lift_m`` up (the orientation stays)."""
    axis = np.asarray(row_axis_W, float)
    axis = axis / np.linalg.norm(axis)
    return Transform(X_W_B.rotation, X_W_B.translation + along_row_m * axis + np.array([0.0, 0.0, lift_m]))


def find_station(X_W_B: Transform, test: Callable[[Transform], object], row_axis_W=(1.0, 0.0, 0.0),
                 offsets: list | None = None) -> tuple[Station, object] | None:
    """The first stop (nearest first, the default one first) where ``test(X_W_B)`` returns
    something other than None, with what it returned; None when no stop passes."""
    for along, lift in offsets if offsets is not None else station_offsets():
        X = X_W_B if along == 0.0 and lift == 0.0 else shifted_station(X_W_B, row_axis_W, along, lift)
        got = test(X)
        if got is not None:
            return Station(X, along, lift), got
    return None


def scan_view_test(node, viewpoints, view_distance_m: float, view_offset_deg: float, solver, X_T_C: Transform,
                   q_seed, camera_pose_for, camera_ik) -> Callable[[Transform], tuple | None]:
    """A test for :func:`find_station`: the first of ``viewpoints`` whose camera pose (from
    ``camera_pose_for(node, vp, distance, rng, offset_deg=..., roll_deg=0)``, in W) the arm
    reaches from a stop (``camera_ik(solver, X_B_C, X_T_C, q_seed)``, joints or None):
    (viewpoint, joints) or None. (The functions come from the caller: the simulated row passes
    :func:`harvest.sim.viewpoints.camera_pose_for` and :func:`harvest.planning.camera_ik.camera_ik`.)"""

    def test(X_W_B: Transform):
        X_B_W = X_W_B.inverse()
        for vp in viewpoints:
            X_W_C = camera_pose_for(node, vp, view_distance_m, np.random.default_rng(node.node_id),
                                    offset_deg=view_offset_deg, roll_deg=0.0)
            q = camera_ik(solver, X_B_W @ X_W_C, X_T_C, q_seed)
            if q is not None:
                return vp, q
        return None

    return test


def restation_targets(targets: list, world, solver, q_seed, perception) -> list:
    """The scan targets of a simulated row with every target that has no reachable scan pose
    (``q_scan is None``) moved to the nearest trolley stop from which one of the preferred
    viewpoints is reachable (:func:`find_station`, :func:`scan_view_test`); the others as they
    are. A target moved says so in its ``note`` (and ``restationed``); one that no stop helps keeps its note.

    This is the call ``SimWorld.scan_targets`` needs at its end (``return restation_targets(
    targets, self, solver, q_seed, perception)``); until it is wired there, ``bench harvest``
    applies it to the cell's targets."""
    from dataclasses import replace

    from harvest.planning.camera_ik import camera_ik
    from harvest.sim.viewpoints import camera_pose_for

    out = []
    for t in targets:
        if t.q_scan is not None or t.X_W_B is None or t.node_id is None:
            out.append(t)
            continue
        node = world.node(t.node_id)
        test = scan_view_test(node, perception.viewpoints, perception.view_distance_m, perception.view_offset_deg,
                              solver, world.X_T_C, q_seed, camera_pose_for, camera_ik)
        found = find_station(t.X_W_B, test)
        if found is None:
            out.append(t)
            continue
        station, (vp, q) = found
        out.append(replace(t, q_scan=q, viewpoint=vp, X_W_B=station.X_W_B, restationed=True,
                           note=f"no preferred viewpoint from the stop in front of the node: {station.describe()}"))
    return out


def cut_station(planner, node_B, X_W_B: Transform, q_start, q_drop, row_axis_W=(1.0, 0.0, 0.0),
                offsets: list | None = None):
    """Another trolley stop from which the cut of a node estimated at ``node_B`` (keypoints in
    the base frame of the stop ``X_W_B``) plans, when it does not from this one (out of reach,
    a joint limit, the arm in the plant's way): (Station, CyclePlan) for the nearest such stop
    (its plan from ``q_start``, the scan configuration, to ``q_drop`` with the node moved into
    that stop's base frame), or None. The cycle then moves the trolley there, looks again and
    plans on the new estimate (this only says where to go: the cut itself is planned there)."""
    from harvest.planning.cut_geometry import NodeKeypoints
    from harvest_core.errors import PlanningError

    X_W_N = {k: X_W_B.apply(getattr(node_B, k)) for k in ("N", "P", "U", "D")}

    def test(X_W_B2: Transform):
        if X_W_B2 is X_W_B:
            return None  # (the caller's stop: it has failed already)
        X_B2_W = X_W_B2.inverse()
        moved = NodeKeypoints.from_points(*(X_B2_W.apply(X_W_N[k]) for k in ("N", "P", "U", "D")))
        try:
            return planner.plan(moved, q_start, q_drop)
        except PlanningError:
            return None

    return find_station(X_W_B, test, row_axis_W, offsets)
