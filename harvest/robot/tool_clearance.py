"""The cutter alone against the obstacles, placed by its TCP pose (no IK needed): the exact
distance at one pose, vectorised upper bounds that reject many poses at once, and a lower bound
over a straight stroke at constant orientation (convex parts translating past convex obstacles)."""

from __future__ import annotations

import numpy as np

from harvest_core.errors import InputError


class ToolClearance:
    """The cutter's clearance queries of :class:`~harvest.robot.collision.CollisionChecker`
    (mixed into it): :meth:`_init_tool_clearance` runs during its construction, once the
    robot's parts and the obstacles are in its geometry model."""

    def _init_tool_clearance(self, gm, parts: list) -> None:
        """The cutter's parts and the obstacles as the queries below use them: ``gm``, the
        checker's geometry model, holds ``parts`` in order."""
        import coal

        robot = self.robot
        j6_K = robot.model.frames[robot.flange_frame_id].placement.homogeneous @ robot.X_T_K.as_matrix()
        self._X_J6_K_inv = np.linalg.inv(j6_K)
        self._obstacle_ids = [k for k, p in enumerate(parts) if p.group == -1]
        self._req, self._res = coal.DistanceRequest(), coal.DistanceResult()
        self._tool_obstacles_placed = False  # (tool_clearance: copied into its model since they last moved)
        self.tool_parts = [k for k, p in enumerate(parts) if p.group == 7]
        self._X_K_parts = [self._X_J6_K_inv @ gm.geometryObjects[k].placement.homogeneous for k in self.tool_parts]
        # the cutter parts and the obstacles in a model of their own, every (part, obstacle)
        # pair, parts first (tool_clearance)
        import pinocchio as pin

        tool_gm = pin.GeometryModel()
        for k in self.tool_parts + self._obstacle_ids:
            tool_gm.addGeometryObject(pin.GeometryObject(gm.geometryObjects[k]))
        n_tool = len(self.tool_parts)
        self._tool_pair_names = []
        for a, k in enumerate(self.tool_parts):
            for b, o in enumerate(self._obstacle_ids, start=n_tool):
                tool_gm.addCollisionPair(pin.CollisionPair(a, b))
                self._tool_pair_names.append(f"{gm.geometryObjects[k].name}-{gm.geometryObjects[o].name}")
        self._tool_model = (tool_gm, pin.GeometryData(tool_gm))
        self._tool_and_wrist = [k for k, p in enumerate(parts) if p.group >= 6]
        self._all_obstacles = [k for k, p in enumerate(parts) if p.group < 0]

    def tool_clearance(self, X_B_K, stop_below: float = -np.inf) -> tuple[float, str]:
        """(smallest distance [m], pair) between the cutter alone, placed at the TCP pose
        X_B_K (no IK needed), and the obstacles (not the floor, not the arm). With
        ``stop_below``, where a pair is closer than that, the first such pair (cutter parts in
        order, each against the obstacles in order) and its distance: a rejection."""
        import pinocchio as pin

        if not self.tool_parts:
            return np.inf, ""
        M = X_B_K.as_matrix() if hasattr(X_B_K, "as_matrix") else np.asarray(X_B_K)
        # every pair in one native call (a geometry model of the cutter parts and the
        # obstacles alone, the parts placed from the TCP pose): ~2x quicker than a Python loop
        # over coal.distance; the obstacles' placements are copied in when they moved
        gm, gd = self._tool_model
        if not self._tool_obstacles_placed:
            objs = self.geom_model.geometryObjects
            for local, o in enumerate(self._obstacle_ids, start=len(self.tool_parts)):
                gd.oMg[local] = objs[o].placement
            self._tool_obstacles_placed = True
        for local, X_K_part in enumerate(self._X_K_parts):
            part = M @ X_K_part
            gd.oMg[local] = pin.SE3(part[:3, :3], part[:3, 3])
        k = pin.computeDistances(gm, gd)
        results = gd.distanceResults
        best = results[k].min_distance
        if best < stop_below:
            k = next(i for i, r in enumerate(results) if r.min_distance < stop_below)
            best = results[k].min_distance
        return float(best), self._tool_pair_names[k]

    def tool_clearance_upper_bounds(self, Ms: np.ndarray, spacing_m: float = 0.004) -> tuple[np.ndarray, list]:
        """(bounds (C,) [m], pair names) for C cutter poses ``Ms`` (C, 4, 4): upper bounds on
        :meth:`tool_clearance`, vectorised, and the cutter part and obstacle each bound comes
        from. A pose whose bound is below a clearance is sure to collide: a sound rejection
        before the exact check (the bound decides nothing else).

        Every cylinder obstacle is replaced by the capsule on its axis shortened by its radius at
        both ends (it lies inside the cylinder, so a distance to it bounds the distance to the
        cylinder from above); spheres are exact. Against the cutter's capsules the distance is
        exact (segment to segment, less the radii); against its boxes it is measured from points
        every ``spacing_m`` along the capsule's axis near the poses (each point bounds from
        above). Boxes that tile their common bounding box (the jaws, gap and throat do) are
        measured as that one box: the distance to a union is the smallest of its parts'."""
        Ms = np.asarray(Ms, float)
        C = len(Ms)
        if not self.tool_parts or C == 0:
            return np.full(C, np.inf), [""] * C
        objs = self.geom_model.geometryObjects
        spheres, segments = [], []
        for o in self._obstacle_ids:
            g, pl = objs[o].geometry, objs[o].placement
            if hasattr(g, "halfLength") and hasattr(g, "radius"):  # a cylinder (or capsule)
                a = np.asarray(pl.rotation)[:, 2]
                half = max(float(g.halfLength) - float(g.radius), 0.0)
                c = np.asarray(pl.translation)
                segments.append((objs[o].name, c - half * a, c + half * a, float(g.radius)))
            elif hasattr(g, "radius"):  # a sphere
                spheres.append((objs[o].name, np.asarray(pl.translation), float(g.radius)))
        parts = self._screen_parts()
        centre = Ms[:, :3, 3].mean(axis=0)
        spread = float(np.max(np.linalg.norm(Ms[:, :3, 3] - centre, axis=1)))
        bounds, which = [], []
        for name, kind, X_K_part, size in parts:
            W = Ms @ X_K_part  # (C, 4, 4): the part's frame in B
            Rw, tw = W[:, :3, :3], W[:, :3, 3]
            if kind == "capsule":
                half, rad = size
                a0, a1 = tw - half * Rw[:, :, 2], tw + half * Rw[:, :, 2]
                for ob, c, r in spheres:
                    bounds.append(_point_segment_distance(c[None], a0, a1) - rad - r)
                    which.append(f"{name}-{ob}")
                for ob, b0, b1, r in segments:
                    bounds.append(_segment_segment_distance(a0, a1, b0[None], b1[None]) - rad - r)
                    which.append(f"{name}-{ob}")
                continue
            h = size
            reach = float(np.linalg.norm(X_K_part[:3, 3])) + float(np.linalg.norm(h))
            for ob, c, r in spheres:
                local = ((c[None] - tw)[:, None, :] @ Rw)[:, 0]
                bounds.append(np.linalg.norm(np.maximum(np.abs(local) - h, 0.0), axis=1) - r)
                which.append(f"{name}-{ob}")
            for ob, b0, b1, r in segments:
                n = max(2, int(np.ceil(np.linalg.norm(b1 - b0) / spacing_m)) + 1)
                pts = b0[None] + np.linspace(0.0, 1.0, n)[:, None] * (b1 - b0)[None]  # (n, 3)
                near = np.linalg.norm(pts - centre, axis=1) <= spread + reach + r + 0.01
                if not near.any():
                    near[np.argmin(np.linalg.norm(pts - centre, axis=1))] = True
                local = (pts[near][None] - tw[:, None]) @ Rw  # (C, n, 3): the points in the box frame
                bounds.append(np.linalg.norm(np.maximum(np.abs(local) - h, 0.0), axis=2).min(axis=1) - r)
                which.append(f"{name}-{ob}")
        if not bounds:
            return np.full(C, np.inf), [""] * C
        B = np.array(bounds)
        k = np.argmin(B, axis=0)
        return B[k, np.arange(C)], [which[i] for i in k]

    def _screen_parts(self) -> list:
        """The cutter's parts for :meth:`tool_clearance_upper_bounds`: (name, "capsule" |
        "box", X_K_part, (half length, radius) | half sides), with boxes that tile their
        common bounding box (axis-aligned in one frame) merged into it. Cached."""
        cached = getattr(self, "_screen_cache", None)
        if cached is not None:
            return cached
        objs = self.geom_model.geometryObjects
        parts, boxes = [], []
        for k, X_K_part in zip(self.tool_parts, self._X_K_parts):
            g = objs[k].geometry
            if hasattr(g, "halfLength"):
                parts.append((objs[k].name, "capsule", X_K_part, (float(g.halfLength), float(g.radius))))
            else:
                boxes.append((objs[k].name, X_K_part, np.asarray(g.halfSide, float)))
        merged = _tiled_box(boxes)
        if merged is not None:
            parts.append(("cutter_jaws", "box", merged[0], merged[1]))
        else:
            parts += [(name, "box", X, h) for name, X, h in boxes]
        self._screen_cache = parts
        return parts

    def _tool_distance_and_slope(self, M: np.ndarray, v: np.ndarray, part: int, obstacle: int):
        """Distance [m] between a tool part (cutter frame at M) and an obstacle, and its rate of
        change [m/m] when the tool translates along the unit vector v. (One query with no
        caching: the plain form that ``swept_tool_clearance``'s inner query is tested against.)"""
        import coal

        objs = self.geom_model.geometryObjects
        X = M @ self._X_J6_K_inv @ objs[part].placement.homogeneous
        pl = objs[obstacle].placement
        req, res = self._req, self._res
        res.clear()
        d = coal.distance(objs[part].geometry, coal.Transform3s(X[:3, :3].copy(), X[:3, 3].copy()),
                          objs[obstacle].geometry, coal.Transform3s(pl.rotation, pl.translation), req, res)
        n = np.asarray(res.getNearestPoint1()) - np.asarray(res.getNearestPoint2())
        norm = float(np.linalg.norm(n))
        slope = float(n @ v) / norm if norm > 1e-12 else -1.0
        return float(d), slope

    def swept_tool_clearance(self, X_start, X_end, depth: int = 6) -> tuple[float, str]:
        """Lower bound [m] on the distance between the obstacles and the cutter and wrist-3
        link while the TCP translates from X_start to X_end at constant orientation.

        For a convex part translating along a line and a convex obstacle, the distance is a
        convex function of the travel t with slope given by the nearest points, so it lies
        above both endpoint tangents: their intersection bounds the minimum. Where that bound
        is below the clearance the interval is split at the intersection (up to ``depth``
        times); the value returned is never above the true minimum.
        """
        A = X_start.as_matrix() if hasattr(X_start, "as_matrix") else np.asarray(X_start)
        B = X_end.as_matrix() if hasattr(X_end, "as_matrix") else np.asarray(X_end)
        if np.abs(A[:3, :3] - B[:3, :3]).max() > 1e-9:
            raise InputError("swept_tool_clearance needs a pure translation (same orientation at both ends)")
        delta = B[:3, 3] - A[:3, 3]
        length = float(np.linalg.norm(delta))
        v = delta / length if length > 0 else np.zeros(3)
        import coal

        objs = self.geom_model.geometryObjects
        best, best_pair = np.inf, ""
        # Speed (this runs for every stroke): the parts' placements in the cutter frame and the
        # obstacles' coal transforms are computed once per call, not per distance query, and
        # pairs that cannot matter are skipped. Along the travel the distance changes by at
        # most 1 m per m (a translation), and every bound below is at least the distance at
        # the start less the length (each tangent's slope is >= -1; a split interval's bound
        # is at least its own start's distance less its length); so a pair whose start
        # distance less the length is not below the best bound so far cannot lower it. Pairs
        # are taken nearest first so that this happens early. The value returned is the same.
        parts = [(objs[k].name, objs[k].geometry, self._X_J6_K_inv @ objs[k].placement.homogeneous)
                 for k in self._tool_and_wrist if objs[k].parentJoint == 6]
        obstacles = [(objs[o].name, objs[o].geometry,
                      coal.Transform3s(objs[o].placement.rotation, objs[o].placement.translation))
                     for o in self._all_obstacles]
        req, res = self._req, self._res

        def distance_and_slope(M, part, ob):
            """Distance [m] between the part (cutter frame at M) and the obstacle, and its rate of
            change [m/m] when the part translates along v."""
            X = M @ part[2]
            res.clear()
            d = coal.distance(part[1], coal.Transform3s(X[:3, :3].copy(), X[:3, 3].copy()), ob[1], ob[2], req, res)
            n = res.getNearestPoint1() - res.getNearestPoint2()
            norm = float(np.sqrt(n @ n))
            return float(d), (float(n @ v) / norm if norm > 1e-12 else -1.0)

        def at(t):
            M = A.copy()
            M[:3, 3] = A[:3, 3] + t * v
            return M

        pairs = [(*distance_and_slope(A, part, ob), part, ob) for part in parts for ob in obstacles]
        pairs.sort(key=lambda pair: pair[0])
        for fa0, ga0, part, ob in pairs:
            if fa0 - length >= best:
                continue  # cannot lower the bound (see above)
            stack = [(0.0, length, fa0, ga0, *distance_and_slope(B, part, ob), 0)]
            lower = np.inf
            while stack:
                a, b, fa, ga, fb, gb, lvl = stack.pop()
                if fa < self.min_clearance or fb < self.min_clearance or b - a < 1e-9:
                    lower = min(lower, fa, fb)
                    continue
                # tangents fa + ga (t - a) and fb + gb (t - b) meet at tm
                if ga >= 0:  # increasing from a: minimum at a
                    lb, tm = fa, a
                elif gb <= 0:  # decreasing until b
                    lb, tm = fb, b
                else:
                    tm = (fb - fa + ga * a - gb * b) / (ga - gb)
                    tm = min(max(tm, a), b)
                    lb = fa + ga * (tm - a)
                lb = max(lb, min(fa, fb) - (b - a))  # distance changes by at most 1 m per m
                if lb >= self.min_clearance or lvl >= depth or tm in (a, b):
                    lower = min(lower, lb if lvl < depth else min(lb, fa, fb))
                    continue
                fm, gm = distance_and_slope(at(tm), part, ob)
                stack.append((a, tm, fa, ga, fm, gm, lvl + 1))
                stack.append((tm, b, fm, gm, fb, gb, lvl + 1))
            if lower < best:
                best, best_pair = lower, f"{part[0]}-{ob[0]}"
        return float(best), best_pair


def _tiled_box(boxes: list) -> tuple[np.ndarray, np.ndarray] | None:
    """(frame, half sides) of the bounding box of ``boxes`` [(name, X_K_box, half sides)] when
    they share one orientation and their union is exactly that box (every cell of the grid of
    their faces lies in one of them), else None."""
    if len(boxes) < 2:
        return None
    R0 = boxes[0][1][:3, :3]
    if any(not np.allclose(X[:3, :3], R0, atol=1e-12) for _, X, _ in boxes):
        return None
    lo = np.array([R0.T @ X[:3, 3] - h for _, X, h in boxes])  # corners in the common frame
    hi = np.array([R0.T @ X[:3, 3] + h for _, X, h in boxes])
    edges = [np.unique(np.round(np.concatenate([lo[:, i], hi[:, i]]), 12)) for i in range(3)]
    for cx in (edges[0][:-1] + edges[0][1:]) / 2:
        for cy in (edges[1][:-1] + edges[1][1:]) / 2:
            for cz in (edges[2][:-1] + edges[2][1:]) / 2:
                c = np.array([cx, cy, cz])
                if not np.any(np.all((lo <= c) & (c <= hi), axis=1)):
                    return None
    X = np.eye(4)
    X[:3, :3] = R0
    X[:3, 3] = R0 @ ((lo.min(axis=0) + hi.max(axis=0)) / 2)
    return X, (hi.max(axis=0) - lo.min(axis=0)) / 2


def _point_segment_distance(c: np.ndarray, a0: np.ndarray, a1: np.ndarray) -> np.ndarray:
    """Distances from points ``c`` to segments ``a0``-``a1`` (broadcast over the first axis)."""
    d = a1 - a0
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", c - a0, d) / dd, 0.0, 1.0)
    return np.linalg.norm(a0 + t[:, None] * d - c, axis=1)


def _segment_segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Distances between segments p0-p1 and q0-q1 (broadcast over the first axis): the closest
    points by the clamped parameters of the two lines (Ericson, Real-Time Collision Detection,
    5.1.9), exact also for parallel and degenerate segments."""
    p0, p1, q0, q1 = np.broadcast_arrays(p0, p1, q0, q1)
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    denom = a * e - b * b
    eps = 1e-18
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.maximum(denom, eps), 0.0, 1.0), 0.0)
    s = np.where(a > eps, s, 0.0)
    s = np.where((e <= eps) & (a > eps), np.clip(-c / np.maximum(a, eps), 0.0, 1.0), s)
    t = np.where(e > eps, (b * s + f) / np.maximum(e, eps), 0.0)
    # t outside [0, 1]: clamp it and recompute s for that end
    t_c = np.clip(t, 0.0, 1.0)
    s = np.where((t < 0.0) & (a > eps), np.clip(-c / np.maximum(a, eps), 0.0, 1.0), s)
    s = np.where((t > 1.0) & (a > eps), np.clip((b - c) / np.maximum(a, eps), 0.0, 1.0), s)
    cp = p0 + s[:, None] * d1
    cq = q0 + t_c[:, None] * d2
    return np.linalg.norm(cp - cq, axis=1)
