"""The search for cut poses around one node: the settings, the score, the nominal search (rotations
about the peduncle) and the wide one (blade tilt, cut distance and the whole approach circle),
each candidate checked cheapest test first (the cutter alone, IK, the arm).

**Nominal search.** Rotations of the approach about the peduncle axis by ``theta`` (default
-90..90 deg in 30 deg steps, then 15 deg either side of the best of those) are tried at each
cut distance; the feasible ones (the cutter alone clear of the stem and truss, IK within the
limits and not singular, the whole arm collision-free with ``min_clearance`` at the cut,
pre-cut and retreat reachable on the same branch) are ranked by the score, lowest first::

    score = dq + w_clear * (1 - min(c, c_ref) / c_ref) + prior
    prior = w_rot * |theta| / (pi / 2) + w_tilt * tilt / max_tilt + w_dist * (d - d_0) / 30 mm

with ``dq`` the weighted joint distance [rad] from the start configuration to the cut,
``c`` the smallest distance [m] from the arm and cutter to the obstacles at the cut and
``c_ref`` = 50 mm (more clearance than that earns nothing), ``w_clear`` = 2, ``w_rot`` = 0.5
(the nominal search has no tilt and ranks within one distance, nearer distances first).

**Wide search**, only when the nominal one yields no cut or every cycle through its cuts
failed (the search is lazy), with the rest of the cutter's tolerance:

* the blade normal tilted away from the peduncle by ``tilts_deg`` (15, 25, 35 deg; the cutter
  takes about 61 deg, so 26 deg or more are left for the estimate's angle error) toward
  ``tilt_directions`` (8) azimuths about it; in the stem-peduncle plane, a tilt away from the
  nearer stem turns the blade plane along that stem, so it crosses the plane far from the cut;
* cut distances from 15 mm in 5 mm steps out to ``wide_keep_from_p_m`` (8 mm) short of P: the
  peduncle is straight from N to P, and the margin covers the estimate's error in P (past P
  it bends into the rachis, whose direction the keypoints do not give);
* the whole approach circle about the (tilted) blade normal, -150..150 deg in 30 deg steps.

Blade planes that a stem crosses inside the cutter are dropped first (analytically, every
rotation at once); the rest are ordered by their prior and checked cheapest test first (the
cutter alone, then IK, then the arm) until ``wide_feasible`` cuts are found, the next prior
exceeds the best score found (a score is never below its prior), or the budgets
(``wide_max_tool_checks`` cutter checks, ``wide_max_ik`` IK solves) run out: the search stays
bounded, and the nominal cuts, when there are any, are exactly what they were.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from harvest.planning.cut_geometry import (
    _backed_off_matrix,
    _matrix,
    _rotate_about,
    _stems_cross,
    _tilted_normals,
)
from harvest.planning.cut_tolerance import CutMargins, cut_margins
from harvest.planning.errors import IKConvergenceError, JointLimitError, OutOfReachError, SingularityError
from harvest.planning.verdicts import Check, CutCandidate
from harvest.robot.collision import pair_parts
from harvest_core.transforms import Transform

CLEARANCE_REF_M = 0.05
W_CLEARANCE = 2.0
W_ROTATION = 0.5
W_TILT = 1.0
"""prior cost of the largest tilt (``max_tilt_deg``): a tilted blade has less of the cutter's
tolerance left for the estimate's error, so it is used where nothing untilted works"""
W_DISTANCE = 0.3
"""prior cost per 30 mm of cut distance beyond the nominal one"""
WIDE_CHUNK = 48
"""wide-search candidates screened together (in the order of their prior)"""


@dataclass(frozen=True)
class CutPose:
    """The chosen cut: cutter poses X_B_K and joint solutions [rad], margins and score."""

    cut: Transform
    pre_cut: Transform
    retreat: Transform
    q_cut: np.ndarray
    q_pre_cut: np.ndarray
    q_retreat: np.ndarray
    rotation_deg: float
    score: float
    margins: CutMargins
    cut_distance_m: float
    tried: list = field(default_factory=list)
    """a :class:`~harvest.planning.verdicts.CutCandidate` for every candidate tried (its check, the
    facts its blocker follows from, and the sentence)"""
    tilt_deg: float = 0.0
    """angle between the blade normal and the peduncle N->P [deg] (0: the nominal search)"""


@dataclass(frozen=True)
class CutSettings:
    cut_distance_m: float = 0.015
    approach_distance_m: float = 0.15
    retreat_distance_m: float = 0.15
    short_approach_m: tuple = (0.06,)
    """shorter strokes tried first (approach and retreat alike) where the pre-cut pose leaves the
    cutter ``short_approach_clearance_m`` from the obstacles [m]; () keeps ``approach_distance_m``"""
    short_approach_clearance_m: float = 0.015
    max_stroke_joint_change_rad: float = 0.7
    """a stroke that needs more joint motion than this passes a singularity: try another cut"""
    stroke_margin_m: float = 0.0015
    """extra clearance [m] the cutter must have at the cut pose, for the stroke's small
    deviation from the straight line (it is measured and checked later)"""
    peduncle_diameter_mm: float = 7.0
    rotations_deg: tuple = tuple(range(-90, 91, 30))
    """coarse rotations of the approach about the peduncle axis [deg]"""
    refine_deg: float = 15.0
    """then the two rotations this far either side of the best coarse one (0: no refinement)"""
    distance_step_m: float = 0.005
    max_distance_steps: int = 5
    keep_from_p_m: float = 0.004
    """a cut moved out along the peduncle stays this far short of P [m]"""
    wide: bool = True
    """the wide search when the nominal one yields no cut (module docstring); False: nominal only"""
    tilts_deg: tuple = (15.0, 25.0, 35.0)
    """tilts of the blade normal away from the peduncle tried by the wide search [deg]"""
    max_tilt_deg: float = 35.0
    """the tilt whose prior cost is ``W_TILT`` [deg]"""
    tilt_directions: int = 8
    """azimuths of the tilt about the peduncle (8: every 45 deg)"""
    wide_rotations_deg: tuple = tuple(range(-150, 151, 30))
    """rotations of the approach about the blade normal in the wide search [deg]"""
    wide_distance_step_m: float = 0.005
    wide_keep_from_p_m: float = 0.008
    """the wide search's cuts stay this far short of the estimated P [m]"""
    wide_feasible: int = 4
    wide_max_tool_checks: int = 250
    wide_max_ik: int = 24
    wide_max_screened: int = 4000
    """candidates of the wide search looked at, at most (most are rejected by the vectorised bound)"""
    wide_score_window: float = 0.0
    """the wide search stops where the next prior exceeds the best score found by more than this"""


class _Search:
    """What the candidates of one node share, and the evaluation of one candidate."""

    def __init__(self, node, u, length, q_start, solver, checker, settings, tried):
        self.node, self.u, self.length, self.q_start = node, u, length, q_start
        self.solver, self.checker, self.settings, self.tried = solver, checker, settings, tried
        self.yielded = 0
        self.tool_checks = 0
        self.ik_solves = 0

    def evaluate(self, point, x, z, cut_d: float, deg: float, tilt_deg: float, prior: float, feasible: list) -> bool:
        """Check one candidate (the cutter alone, IK, the arm at the cut); append the feasible
        one to ``feasible`` as (score, deg, tilt_deg, X_cut, q_cut, clearance, cut_d)."""
        s, checker, solver, tried = self.settings, self.checker, self.solver, self.tried
        at = f"at {cut_d * 1e3:.0f} mm" + (f", tilt {tilt_deg:.0f} deg" if tilt_deg else "")
        X_cut = _matrix(point, x, z)
        if checker is not None:  # the cutter alone first: cheap, and needs no IK
            need = checker.min_clearance + s.stroke_margin_m
            self.tool_checks += 1
            tool_c, pair = checker.tool_clearance(X_cut, stop_below=need)
            if tool_c < need:
                tried.append(CutCandidate(deg, f"collision ({pair}, {tool_c * 1e3:.1f} mm) {at}", Check.CUTTER_COLLISION,
                                          "CollisionError", obstacle=pair_parts(pair)[1], tilt_deg=tilt_deg))
                return False
        self.ik_solves += 1
        try:
            sol = solver.solve(X_cut, self.q_start)
        except (OutOfReachError, JointLimitError, SingularityError, IKConvergenceError) as exc:
            tried.append(CutCandidate(deg, f"{type(exc).__name__} {at}", Check.NO_IK, type(exc).__name__,
                                      tilt_deg=tilt_deg))
            return False
        clearance = np.inf
        if checker is not None:
            clearance, pair = checker.min_distance(sol.q)
            if clearance < checker.min_clearance:
                tried.append(CutCandidate(deg, f"collision ({pair}, {clearance * 1e3:.1f} mm) {at}", Check.ARM_COLLISION,
                                          "CollisionError", obstacle=pair_parts(pair)[1], tilt_deg=tilt_deg))
                return False
        dq = float(np.abs(sol.q - self.q_start) @ solver.weights)
        score = dq + W_CLEARANCE * (1 - min(clearance, CLEARANCE_REF_M) / CLEARANCE_REF_M) + prior
        tried.append(CutCandidate(deg, f"ok score {score:.3f} {at}", Check.FEASIBLE, tilt_deg=tilt_deg,
                                  score=float(score)))
        feasible.append((score, deg, tilt_deg, X_cut, sol.q, clearance, cut_d))
        return True

    def _stroke_poses(self, X_cut, q_cut, same: bool, at: str, deg: float, tilt_deg: float):
        """(X_pre, X_ret, q_pre, q_ret) for the cut: backed off along -z by the first of the
        short approach distances whose pre-cut pose leaves the cutter ``short_approach_clearance_m``
        from the obstacles (room for the estimate's error where the stroke starts), else by
        ``approach_distance_m`` / ``retreat_distance_m``; reachable on the cut's branch, free,
        with no joint jump in the stroke. None (with the reason in ``tried``) when none works."""
        s, checker, solver, tried = self.settings, self.checker, self.solver, self.tried
        options = [(d, d) for d in s.short_approach_m if same and d < s.approach_distance_m]
        options.append((s.approach_distance_m, s.retreat_distance_m))
        failed = None  # the last option's failure
        for k, (d_pre, d_ret) in enumerate(options):
            short = k < len(options) - 1
            X_pre = _backed_off_matrix(X_cut, d_pre)
            if short and checker is not None:
                c, _pair = checker.tool_clearance(X_pre, stop_below=s.short_approach_clearance_m)
                if c < s.short_approach_clearance_m:
                    continue
            X_ret = X_pre if d_ret == d_pre else _backed_off_matrix(X_cut, d_ret)
            # with equal approach and retreat distances (the default) the retreat pose *is* the
            # pre-cut pose: the same IK from the same seed gives the same joints, so solve and
            # check it once
            same_pose = d_ret == d_pre
            try:
                q_pre = solver.solve(X_pre, q_cut).q
                q_ret = q_pre.copy() if same_pose else solver.solve(X_ret, q_cut).q
            except (OutOfReachError, JointLimitError, SingularityError, IKConvergenceError) as exc:
                failed = CutCandidate(deg, f"pre-cut/retreat: {type(exc).__name__} {at}", Check.STROKE_IK,
                                      type(exc).__name__, tilt_deg=tilt_deg)
                continue
            jump = max(float(np.max(np.abs(q_pre - q_cut))), float(np.max(np.abs(q_ret - q_cut))))
            if jump > s.max_stroke_joint_change_rad:
                failed = CutCandidate(deg, f"SingularityError: the stroke changes a joint by {jump:.2f} rad {at}",
                                      Check.STROKE_JUMP, "SingularityError", tilt_deg=tilt_deg)
                continue
            if checker is not None and not (checker.is_free(q_pre) and (same_pose or checker.is_free(q_ret))):
                d_c, pair = checker.min_distance(q_pre)
                failed = CutCandidate(deg, f"pre-cut/retreat: collision ({pair}, {d_c * 1e3:.1f} mm) {at}",
                                      Check.STROKE_COLLISION, "CollisionError", obstacle=pair_parts(pair)[1],
                                      tilt_deg=tilt_deg)
                continue
            return X_pre, X_ret, q_pre, q_ret
        tried.append(failed or CutCandidate(deg, f"pre-cut/retreat: no stroke {at}", Check.NO_STROKE, tilt_deg=tilt_deg))
        return None

    def finish(self, feasible: list):
        """Yield the feasible candidates, best score first, with their pre-cut and retreat
        poses (reachable on the same branch, free, no joint jump in the stroke)."""
        s, robot = self.settings, self.solver.robot
        feasible.sort(key=lambda c: c[0])
        same = s.retreat_distance_m == s.approach_distance_m
        for score, deg, tilt_deg, X_cut, q_cut, clearance, cut_d in feasible:
            at = f"at {cut_d * 1e3:.0f} mm" + (f", tilt {tilt_deg:.0f} deg" if tilt_deg else "")
            got = self._stroke_poses(X_cut, q_cut, same, at, deg, tilt_deg)
            if got is None:
                continue
            X_pre, X_ret, q_pre, q_ret = got
            u_K = X_cut[:3, :3].T @ self.u
            margins = cut_margins(robot.cutter, s.peduncle_diameter_mm, cut_d, self.length, clearance, u_K)
            self.yielded += 1
            # (Transform(R, p) directly: the matrices come from np.eye(4), so from_matrix's check
            # of the last row, ~15 us each, has nothing to find)
            yield CutPose(cut=Transform(X_cut[:3, :3], X_cut[:3, 3]), pre_cut=Transform(X_pre[:3, :3], X_pre[:3, 3]),
                          retreat=Transform(X_ret[:3, :3], X_ret[:3, 3]), q_cut=q_cut, q_pre_cut=q_pre,
                          q_retreat=q_ret, rotation_deg=float(deg), score=float(score), margins=margins,
                          cut_distance_m=cut_d, tried=list(self.tried), tilt_deg=float(tilt_deg))


def _cuts_at_distance(ctx: _Search, point, cut_d, z0):
    """The nominal search at one cut distance: the blade normal along the peduncle, the coarse
    rotations of the approach about it, then the refinement around the best."""
    s, x = ctx.settings, ctx.u
    feasible: list = []

    def evaluate(deg: float) -> None:
        theta = math.radians(deg)
        ctx.evaluate(point, x, _rotate_about(x, z0, theta), cut_d, deg, 0.0, W_ROTATION * abs(theta) / (math.pi / 2),
                     feasible)

    for deg in s.rotations_deg:
        evaluate(deg)
    if feasible and s.refine_deg > 0:
        best_deg = min(feasible, key=lambda c: c[0])[1]
        for deg in (best_deg - s.refine_deg, best_deg + s.refine_deg):
            if abs(deg) <= 90.0 + 1e-9 and deg not in s.rotations_deg:
                evaluate(deg)
    yield from ctx.finish(feasible)


def _wide_cuts(ctx: _Search, stems, reach: float, nominal_distances: set):
    """The wide search (module docstring): candidates over cut distance, blade tilt and the
    whole approach circle, ordered by their prior cost (tilt, distance, rotation), checked
    cheapest test first within the budgets; the feasible ones are yielded best score first."""
    s, node, u, length = ctx.settings, ctx.node, ctx.u, ctx.length
    robot = ctx.solver.robot
    min_cut = robot.cutter.min_cut_from_node_mm / 1e3
    d0 = max(min(s.cut_distance_m, length), min_cut)
    far = length - s.wide_keep_from_p_m
    n_d = max(1, int(math.floor((far - d0) / s.wide_distance_step_m + 1e-9)) + 1) if far >= d0 else 1
    dists = d0 + s.wide_distance_step_m * np.arange(n_d)
    tilted = _tilted_normals(node, u, s.tilts_deg, s.tilt_directions)
    tilts = np.array([0.0] + [t for t, _ in tilted])
    normals = np.array([u] + [x for _, x in tilted])  # (T, 3)
    # every plane (distance x normal) at once: the cut point, whether a stem crosses it inside
    # the cutter (every rotation collides: dropped), the nominal approach in it
    points = node.N[None] + dists[:, None] * u[None]  # (D, 3)
    P = np.repeat(points, len(normals), axis=0)  # (D * T, 3)
    X = np.tile(normals, (len(dists), 1))
    T = np.tile(tilts, len(dists))
    Dd = np.repeat(dists, len(normals))
    free = ~_stems_cross(stems, X, P, reach)
    h = P - (np.einsum("ij,ij->i", P, X))[:, None] * X  # the robot (origin) -> cut point, across x
    hn = np.linalg.norm(h, axis=1)
    free &= hn > 1e-6
    if not free.any():
        ctx.tried.append(CutCandidate(0.0, "collision (a stem crosses the blade plane inside the cutter at every "
                                           "distance and tilt of the wide search)", Check.BLADE_PLANE, "CollisionError",
                                      wide=True))
        return
    P, X, T, Dd, Z0 = P[free], X[free], T[free], Dd[free], h[free] / hn[free, None]
    plane_prior = W_TILT * T / max(s.max_tilt_deg, 1e-9) + W_DISTANCE * (Dd - d0) / 0.03
    rots = np.asarray(s.wide_rotations_deg, float)
    prior = (plane_prior[:, None] + W_ROTATION * np.abs(rots)[None] / 90.0).ravel()
    plane_of = np.repeat(np.arange(len(P)), len(rots))
    deg_of = np.tile(rots, len(P))
    nominal = np.isin(np.round(Dd[plane_of], 9), np.round(sorted(nominal_distances), 9)) & (T[plane_of] == 0.0) \
        & np.isin(deg_of, np.asarray(s.rotations_deg, float))
    keep = ~nominal  # (the nominal search tried those)
    order = np.flatnonzero(keep)[np.argsort(prior[keep], kind="stable")]
    feasible: list = []
    checker = ctx.checker
    need = (checker.min_clearance + s.stroke_margin_m) if checker is not None else -np.inf
    screened: dict[str, int] = {}
    done = False
    for start in range(0, min(len(order), s.wide_max_screened), WIDE_CHUNK):
        idx = order[start:start + WIDE_CHUNK]
        pl, th = plane_of[idx], np.radians(deg_of[idx])
        x, z0 = X[pl], Z0[pl]
        z = z0 * np.cos(th)[:, None] + np.cross(x, z0) * np.sin(th)[:, None]  # (z0 is across x)
        Ms = np.zeros((len(idx), 4, 4))
        Ms[:, :3, 0], Ms[:, :3, 1], Ms[:, :3, 2], Ms[:, :3, 3], Ms[:, 3, 3] = x, np.cross(z, x), z, P[pl], 1.0
        if checker is not None:  # a vectorised sound rejection first (CollisionChecker.tool_clearance_upper_bounds)
            bounds, pairs = checker.tool_clearance_upper_bounds(Ms)
        else:
            bounds, pairs = np.full(len(idx), np.inf), [""] * len(idx)
        for i, k in enumerate(idx):
            if len(feasible) >= s.wide_feasible or ctx.tool_checks >= s.wide_max_tool_checks \
                    or ctx.ik_solves >= s.wide_max_ik or (feasible and prior[k] > feasible[0][0] + s.wide_score_window):
                done = True  # (a score is never below its prior: nothing further can beat the best by much)
                break
            if bounds[i] < need:
                screened[pairs[i]] = screened.get(pairs[i], 0) + 1
                continue
            j = pl[i]
            ctx.evaluate(P[j], X[j], Ms[i, :3, 2].copy(), float(Dd[j]), float(deg_of[k]), float(T[j]), float(prior[k]),
                         feasible)
            feasible.sort(key=lambda c: c[0])
        if done:
            break
    for pair, n in sorted(screened.items(), key=lambda kv: -kv[1]):
        ctx.tried.append(CutCandidate(0.0, f"collision ({pair}) x {n} candidates of the wide search", Check.SCREENED,
                                      "CollisionError", obstacle=pair_parts(pair)[1], count=n, wide=True))
    yield from ctx.finish(feasible)
