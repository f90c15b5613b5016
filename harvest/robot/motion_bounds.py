"""How far any point of each link group can move during a joint-space step: the constant bound
from the DH lengths (``group_reach``) and the tighter configuration-dependent one measured at
anchor samples. These bounds are what makes :meth:`CollisionChecker.check_path` complete."""

from __future__ import annotations

import numpy as np

from harvest.robot.model import RobotModel

ANCHOR_STRIDE = 48
"""samples between the anchors where :meth:`CollisionChecker.motion_steps` measures the
distances from the joint axes"""


def group_reach(robot: RobotModel, tool_length: float) -> tuple[np.ndarray, np.ndarray]:
    """(reach_bound (6,), R (6, 8)) [m]: ``reach_bound[j]`` bounds the distance of any point
    after joint j + 1 from that joint's axis; ``R[j, g]`` bounds the distance of any point of
    group g (0 base .. 7 cutter) from the axis of joint j + 1 (0 when that joint does not move
    g). ``tool_length``: the cutter's reach from the flange [m] (0 without a cutter)."""
    d, a, _ = robot.dh
    cc = robot.config.collision
    radii = cc.radii_m
    s2 = cc.shoulder_offset_m
    # R_j: bound on the distance of any point after joint j from joint j's axis
    lengths = np.array([abs(a[i]) + abs(d[i]) for i in range(6)])
    reach_bound = np.array([lengths[j:].sum() + s2 + tool_length + max(radii) for j in range(6)])
    # per group g (0 base .. 7 cutter): R[j, g] bounds the distance of any point of group g
    # from the axis of joint j + 1 (0-based j; 0 when that joint does not move g). Joint
    # frame J is DH_{J-1} Tz(d_{J-1}) Rz(q_J) (0-based DH arrays), so the chain from joint
    # j + 1 to the far end of group g (which reaches the next joint's origin) is at most
    # sum_{j <= i < g} |a_i| + sum_{j < i <= g} |d_i|, plus the part's radius; the cutter
    # adds the tool length. The shoulder offset lies along the parallel axes 2-4: it counts
    # only for the base joint.
    R = np.zeros((6, 8))
    for g in range(1, 8):
        gg = min(g, 6)
        for j in range(gg):
            chain = sum(abs(a[i]) for i in range(j, gg)) + sum(abs(d[i]) for i in range(j + 1, min(gg + 1, 6)))
            if g == 6:
                size = 0.03 + radii[6]
            elif g == 7:
                size = tool_length + max(radii[6], robot.cutter.body_radius_m if robot.cutter else 0.0) + 0.02
            else:
                size = radii[g]
            R[j, g] = chain + (s2 if j == 0 else 0.0) + size
    return reach_bound, R


class MotionBounds:
    """The motion bounds of :class:`~harvest.robot.collision.CollisionChecker` (mixed into it):
    :meth:`_init_motion_bounds` runs at the end of its construction, after ``group_reach`` is
    set; the queries use its ``robot``."""

    def _init_motion_bounds(self, gm, parts: list, n_robot: int, placements: list) -> None:
        """The configuration-dependent bound (module docstring of :mod:`harvest.robot.collision`):
        key points that span every robot part (a capsule's two end centres with its radius, a
        box's 8 corners with 0), in the frame of the part's joint, sorted by group; the joint
        origins of the URDF. ``gm``: the checker's geometry model, whose first ``n_robot``
        objects are the robot's ``parts``; ``placements``: the joint placements at zero."""
        from harvest.robot.urdf import joint_origins

        R = self.group_reach
        keys = []  # (group, parent joint 1..6, point in the joint frame, radius)
        for k, part in enumerate(parts[:n_robot]):
            if part.group < 1:
                continue  # the base does not move
            obj = gm.geometryObjects[k]
            M = obj.placement.homogeneous
            g = obj.geometry
            if hasattr(g, "halfLength"):
                local = [(0.0, 0.0, -g.halfLength), (0.0, 0.0, g.halfLength)]
                rad = float(g.radius)
            else:
                h = np.asarray(g.halfSide)
                local = [tuple((2 * np.array(c) - 1) * h) for c in np.ndindex(2, 2, 2)]
                rad = 0.0
            for pt in local:
                keys.append((part.group, part.joint, (M[:3, :3] @ np.asarray(pt) + M[:3, 3]), rad))
        # the corners of a group's boxes only matter where they span its convex hull (the
        # largest distance from a line over a convex set is at one of its vertices)
        from scipy.spatial import ConvexHull

        corners = [key for key in keys if key[3] == 0.0]
        keys = [key for key in keys if key[3] > 0.0]
        for g in sorted({key[0] for key in corners}):
            pts = np.array([key[2] for key in corners if key[0] == g])
            joint = next(key[1] for key in corners if key[0] == g)
            try:
                hull = ConvexHull(pts).vertices if len(pts) > 4 else range(len(pts))
            except Exception:  # flat or degenerate boxes: keep every corner (the same bound)
                hull = range(len(pts))
            keys += [(g, joint, pts[v], 0.0) for v in hull]
        keys.sort(key=lambda key: key[0])
        self._key_group = np.array([key[0] for key in keys])
        self._key_joint = np.array([key[1] for key in keys]) - 1  # 0-based index into joints 1..6
        self._key_local = np.array([np.append(key[2], 1.0) for key in keys])  # (m, 4)
        self._key_radius = np.array([key[3] for key in keys])
        # the groups that have parts (no cutter: no group 7), and where each one's points start
        self._key_groups = np.unique(self._key_group)
        self._key_starts = np.searchsorted(self._key_group, self._key_groups)
        width = max(np.bincount(self._key_joint, minlength=6))
        self._key_padded = np.zeros((6, 4, width))  # each joint's key points (columns), padded
        self._key_pick = np.empty(len(keys), dtype=int)  # where each sorted key point lands
        filled = [0] * 6
        for p, (jk, pt) in enumerate(zip(self._key_joint, self._key_local)):
            self._key_padded[jk, :, filled[jk]] = pt
            self._key_pick[p] = jk * width + filled[jk]
            filled[jk] += 1
        origins = np.array(joint_origins(self.robot.config)[:6])
        turn = np.zeros((4, 4))
        turn[1, 0], turn[0, 1] = 1.0, -1.0
        self._origin_terms = np.stack([origins @ np.diag([0.0, 0.0, 1.0, 1.0]), origins @ np.diag([1.0, 1.0, 0.0, 0.0]),
                                       origins @ turn])[..., None]  # (3, 6, 4, 4, 1): the sample axis last
        # U[k, j, g] = R[k, g] for k > j: the joints after j, whose motion changes the distance
        # of group g's points from joint j's axis
        # Three more columns for the self pairs: groups 5-7 without joint 1. Joint 1 turns the
        # shoulder and upper arm with the distal part (their relative motion has no joint-1
        # term, harvest.robot.collision's docstring), and the base capsule lies on joint 1's axis, so its distance
        # to any point does not change when joint 1 turns the point about that axis (the rate
        # of change of a distance to the base is the point's velocity less its joint-1 part);
        # so a self pair's distance changes at most by the distal part's motion from joints 2-6.
        base = gm.geometryObjects[0].placement.homogeneous[:3, 2]
        coaxial = parts[0].name == "base" and np.allclose(base, [0.0, 0.0, 1.0]) and np.allclose(
            gm.geometryObjects[0].placement.translation[:2], 0.0) and np.allclose(placements[1][:3, 2], [0, 0, 1]) \
            and np.allclose(placements[1][:2, 3], 0.0)
        R_ext = np.concatenate([R, R[:, 5:]], axis=1)
        if coaxial:
            R_ext[0, 8:] = 0.0
        self._reach_ext = R_ext
        U = np.zeros((6, 6, 11))
        for k in range(6):
            for j in range(k):
                U[k, j] = R_ext[k]
        self._after = U.reshape(6, 66)
        # the tool (wrist 3 and the cutter: every part of groups >= 6 hangs on joint 6) as one
        # rigid body for :meth:`rigid_tool_steps`: a centre c in joint 6's frame, the radius r
        # of every tool point around it, and D[j] >= |c - o_j| in every configuration (the
        # chain of constant joint-origin offsets from joint j + 1 to joint 6, then to c)
        tool = self._key_group >= 6
        self._rigid_tool = None
        if tool.any() and np.all(self._key_joint[tool] == 5):
            pts = self._key_local[tool, :3]
            c = (pts.min(axis=0) + pts.max(axis=0)) / 2
            r = float(np.max(np.linalg.norm(pts - c, axis=1) + self._key_radius[tool]))
            links = np.linalg.norm(origins[:, :3, 3], axis=1)  # |o_k - o_(k-1)|
            D = np.array([links[j + 1:].sum() for j in range(6)]) + float(np.linalg.norm(c))
            self._rigid_tool = (np.append(c, 1.0), r, D)
        self.rigid_tool_bound = True
        """bound the tool's motion in joint moves as a rigid body's too (:meth:`rigid_tool_steps`;
        False: the per-joint bounds alone, for tests)"""
        self.configuration_bound = True
        """use the configuration-dependent motion bound (False: the constant ``group_reach`` one
        alone; both are complete, the test compares them)"""

    def joint_frames(self, qs) -> np.ndarray:
        """(m, 6, 4, 4): the frames of joints 1..6 in the base frame at each row of ``qs``
        (m, 6) [rad], vectorised (the same placements as Pinocchio's ``data.oMi[1:7]``):
        joint k's frame is the previous one times its URDF origin O_k times Rz(q_k), and
        O_k Rz(q) = O_k D + cos(q) O_k C + sin(q) O_k S (D = diag(0, 0, 1, 1), C = diag(1, 1,
        0, 0), S the 90 deg turn in the xy block)."""
        return np.ascontiguousarray(self._frames_by_sample(qs).transpose(3, 0, 1, 2))

    def _frames_by_sample(self, qs) -> np.ndarray:
        """(6, 4, 4, m): :meth:`joint_frames` with the sample axis last, where the chain is a few
        small products over all samples at once (several times quicker than numpy's stacked 4 x 4
        matmul)."""
        qs = np.asarray(qs, dtype=float)
        P0, P1, P2 = self._origin_terms
        A = P0 + P1 * np.cos(qs).T[:, None, None] + P2 * np.sin(qs).T[:, None, None]  # (6, 4, 4, m)
        F = np.empty_like(A)
        F[0] = A[0]
        for k in range(1, 6):
            np.einsum("imn,mjn->ijn", F[k - 1], A[k], out=F[k])
        return F

    def axis_distances(self, qs) -> np.ndarray:
        """(m, 6, 8) [m]: at each row of ``qs``, the largest distance of any point of group g
        (0 base .. 7 cutter) from the axis of joint j + 1 (0 for the base group). Distance
        from a line is convex, so over a capsule (the hull of its end spheres) it is largest
        at an end centre plus the radius, over a box at a corner."""
        F = self.joint_frames(qs)  # (m, 6, 4, 4)
        m = len(F)
        # every key point in the base frame (each joint's points padded to the same count,
        # then the real ones picked out), then in every joint's own frame, where its
        # distance from that joint's axis (z) is sqrt(x^2 + y^2)
        pts = (F @ self._key_padded).transpose(0, 2, 1, 3).reshape(m, 4, -1)[:, :, self._key_pick]  # (m, 4, P)
        inv = np.zeros_like(F)
        inv[:, :, :3, :3] = F[:, :, :3, :3].transpose(0, 1, 3, 2)
        inv[:, :, :3, 3] = -(inv[:, :, :3, :3] @ F[:, :, :3, 3, None])[..., 0]
        local = inv[:, :, :2, :] @ pts[:, None]  # (m, 6, 2, P): x, y in each joint frame
        rho = np.sqrt(local[:, :, 0] ** 2 + local[:, :, 1] ** 2) + self._key_radius + 1e-9
        out = np.zeros((m, 6, 8))
        out[:, :, self._key_groups] = np.maximum.reduceat(rho, self._key_starts, axis=2)
        return out

    def motion_steps(self, qs, configuration: bool = True) -> np.ndarray:
        """(n - 1, 8) [m]: per step and group, the motion bound of :meth:`step_bounds`."""
        return self.step_bounds(qs, configuration)[:, :8]

    def step_bounds(self, qs, configuration: bool = True) -> np.ndarray:
        """(n - 1, 11) [m]: for each straight joint-space step between rows of ``qs`` (n, 6),
        a bound on how far any point of each group (0 base .. 7 cutter) moves during it, then
        (columns 8-10) the same for groups 5-7 without joint 1's part, which bounds how much a
        self pair's distance changes (see ``_reach_ext`` in :meth:`_init_motion_bounds`).

        Constant bound: ``sum_j R[j, g] |dq_j|`` (``group_reach``). Configuration-dependent
        bound (``configuration_bound``, the default), the smaller of the two per joint:

        *Claim.* Let rho_j(x, q) be the distance of a point x of group g from joint j's axis
        at q, r_j(q_a) its largest value over the group at an anchor sample a, and T_k the
        joint travel ``sum |dq_k|`` from a. Then everywhere on the path from a up to the end
        of step s, rho_j <= r_j(q_a) + sum_{k > j} R[k, g] T_k(s + 1), and the point moves
        at most ``sum_j |dq_j(s)| min(R[j, g], r_j(q_a) + sum_{k > j} R[k, g] T_k(s + 1))``
        during step s.

        *Proof.* The point's velocity is ``sum_j qdot_j z_j x (x - o_j)``, of norm at most
        ``sum_j |qdot_j| rho_j``. Joints 1..j move the point and joint j's axis together
        (joints before j rigidly; joint j turns the point about that very axis), so rho_j
        does not change with them; it changes only through the point's motion relative to
        joint j's frame, whose velocity is ``sum_{k > j} qdot_k z_k x (x - o_k)``, of norm at
        most ``sum_{k > j} R[k, g] |qdot_k|`` (R[k, g] bounds rho_k for every configuration,
        tested on sampled part surfaces). Integrating from a gives the bound on rho_j along
        the way (joint travel is monotone in the path, so the value at the step's end bounds
        the whole step), and integrating the speed over step s gives the motion bound; each
        rho_j also stays below R[j, g], hence the minimum. A bound on every point's motion in
        every step is all the conservative advancement of :meth:`check_path` needs (for the
        self pairs the motion seen from the proximal part is part of the same sum, module
        docstring of :mod:`harvest.robot.collision`), so the check stays complete. r_j is measured at anchors every
        ``ANCHOR_STRIDE`` samples (vectorised forward kinematics, :meth:`axis_distances`),
        and T_k is taken at the end of the anchor's chunk, which bounds it for every step of
        the chunk (one 6 x 8 matrix per chunk; per step cost more than the tighter bound
        saved).

        ``configuration=False`` (as for straight strokes, whose few arm queries do not repay
        the anchors): the constant bound alone.
        """
        qs = np.asarray(qs, dtype=float)
        dq = np.abs(np.diff(qs, axis=0))
        steps = dq @ self._reach_ext
        if not (configuration and self.configuration_bound) or len(dq) == 0:
            return steps
        n = len(dq)
        S = ANCHOR_STRIDE
        nc = -(-n // S)  # chunks of S steps, each anchored at its first sample
        r = self.axis_distances(qs[::S][:nc])  # (nc, 6, 8)
        travel = np.concatenate([np.zeros((1, 6)), np.cumsum(dq, axis=0)])
        starts = np.arange(nc) * S
        since = travel[np.minimum(starts + S, n)] - travel[starts]  # joint travel over each chunk
        r = np.concatenate([r, r[:, :, 5:]], axis=2)
        rho = np.minimum(self._reach_ext, r + (since @ self._after).reshape(nc, 6, 11))
        pad = np.zeros((nc * S, 6))
        pad[:n] = dq
        config = (pad.reshape(nc, S, 6) @ rho).reshape(nc * S, 11)[:n]
        return np.minimum(steps, config)

    def rigid_tool_steps(self, qs) -> np.ndarray:
        """(n - 1,) [m]: for each straight joint-space step between rows of ``qs`` (n, 6), a
        bound on how far any point of the tool (wrist 3 and the cutter, rigid on joint 6) moves
        during it, from the tool's actual twist at the step's two ends. Where joints turn
        against each other (the shoulder, elbow and wrist 1 axes are parallel) the tool moves
        much less than the per-joint bound ``sum_j r_j |dq_j|`` says: ~4-8x less on the
        approaches that pass close to the stem, where the path check needs most queries.

        *Claim.* Along step s (q(t) = q_s + t dq, t in [0, 1]), with z_j, o_j joint j's axis
        and origin, c the tool's centre and r its radius (``_rigid_tool``), the tool's twist
        is w(t) = sum_j dq_j z_j and v(t) = sum_j dq_j z_j x (c - o_j), and no tool point
        moves more than (f(0) + f(1) + G) / 2 with f = |v| + r |w| and
        G = B + r A, A = sum_j |dq_j| S_j, B = sum_j |dq_j| (2 D_j S_j + sum_(k >= j) |dq_k| D_k),
        S_j = sum_(k < j) |dq_k|.

        *Proof.* A point x of the rigid tool moves with speed |v + w x (x - c)| <= f(t). The
        joints before j turn z_j: |dz_j/dt| <= S_j, so |dw/dt| <= A. d/dt of z_j x (c - o_j)
        is dz_j/dt x (c - o_j) + z_j x (dc/dt - do_j/dt), and c's velocity relative to o_j is
        sum_(k < j) dq_k z_k x (c - o_j) + sum_(k >= j) dq_k z_k x (c - o_k), so with
        |c - o_k| <= D_k, |dv/dt| <= B. So f is G-Lipschitz on [0, 1], its maximum is at most
        (f(0) + f(1) + G) / 2, and that is a bound on the speed everywhere in the step: any
        part of the step of length tau moves a point at most tau times it, which is what the
        advancement within a step in :meth:`check_path` needs too.
        """
        c_h, r, D = self._rigid_tool
        qs = np.asarray(qs, dtype=float)
        F = self._frames_by_sample(qs)  # (6, 4, 4, n)
        z, o = F[:, :3, 2], F[:, :3, 3]  # (6, 3, n)
        c = np.einsum("ijn,j->in", F[5, :3], c_h)  # (3, n)
        lever = c - o
        zc = np.empty_like(z)  # z_j x (c - o_j)
        for i, (j, k) in enumerate(((1, 2), (2, 0), (0, 1))):
            zc[:, i] = z[:, j] * lever[:, k] - z[:, k] * lever[:, j]
        dq = np.diff(qs, axis=0).T  # (6, n - 1)
        f = 0.0
        for ends in (slice(0, -1), slice(1, None)):
            w = np.einsum("jn,jin->in", dq, z[:, :, ends])
            v = np.einsum("jn,jin->in", dq, zc[:, :, ends])
            f = f + np.sqrt(np.einsum("in,in->n", v, v)) + r * np.sqrt(np.einsum("in,in->n", w, w))
        a = np.abs(dq)
        before = np.cumsum(a, axis=0) - a  # S_j
        after = np.cumsum((a * D[:, None])[::-1], axis=0)[::-1]  # sum_(k >= j) |dq_k| D_k
        growth = np.einsum("jn,jn->n", a, (2 * D[:, None] + r) * before + after)
        return (f + growth) / 2
