"""What the planner (:mod:`harvest.planning.plan`) tries, and how cheaply it rejects: where it
probes a joint move before the complete collision check (a few samples measured first, a cheap
rejection that leaves every decision as the complete check alone makes it), and when a cut is
worth trying again with the full stroke."""

from __future__ import annotations

import numpy as np

from harvest.planning.checks import segment_collisions
from harvest.planning.errors import CollisionError, JointLimitError, OutOfReachError
from harvest.planning.trajectory import Segment
from harvest.planning.verdicts import Check, CheckFailure, pair_blocker

PROBE_SPREAD = 6
"""a stopping approach is probed at every second sample within this many samples of the one
nearest to where the through-speed approach collided (the collisions there are often grazing:
a few samples long, and shifted a little by the other timing)"""


def probes_near(seg: Segment, q_hit: np.ndarray) -> tuple:
    """Every second sample index within PROBE_SPREAD of the sample of ``seg`` nearest (in joint
    space) to ``q_hit``."""
    near = int(np.argmin(np.abs(seg.q - q_hit).sum(axis=1)))
    return tuple(range(max(near - PROBE_SPREAD, 0), min(near + PROBE_SPREAD, len(seg.q) - 1) + 1, 2))


def probe_sample(seg: Segment, checker, k: int) -> CheckFailure | None:
    """The failure at sample ``k`` of the joint move ``seg`` when it is closer than the clearance, else
    None: a cheap rejection, since such a sample fails the complete check too. It names the probed
    sample's pair; its ``complete()`` runs the complete check up to ``k`` once, for the first
    collision's (what a plan that fails reports)."""
    d, pair = checker.min_distance(seg.q[k])
    if d >= checker.min_clearance:
        return None

    def first_collision() -> CheckFailure | None:
        return segment_collisions(seg, checker, upto=k + 1).failure(seg.name)

    return CheckFailure(Check.COLLISION, f"{seg.name} sample {k} (t={seg.t[k]:.3f} s into it): {pair} closer than "
                        f"{checker.min_clearance * 1e3:.1f} mm", pair_blocker(pair), (seg.name,), exact=first_collision)


LATE_PROBES = (0.7, 0.6, 0.8)
"""where (fractions of its samples) an approach is probed past half-way, most likely first:
approaches that collide mostly do so 50-80 % of the way in, as the cutter reaches the plant,
and the complete check takes ~180 queries to walk up to such a collision against ~50 for a
free approach (bench plan's nodes, session 13)"""


def last_before_half(n: int) -> int:
    """The last sample index k of ``n`` with k / (n - 1) < 0.5 (where a collision counts as before
    half-way)."""
    return max((n - 2) // 2, 0)


def late_probes(n: int) -> tuple:
    """The :data:`LATE_PROBES` sample indices of an ``n``-sample move (past half-way, distinct)."""
    if n < 3:
        return ()
    half = last_before_half(n)
    out = []
    for f in LATE_PROBES:
        k = int(round(f * (n - 1)))
        if half < k < n - 1 and k not in out:
            out.append(k)
    return tuple(out)


def longer_stroke_may_help(failure: CheckFailure | None) -> bool:
    """Whether the same cut with the full stroke (a via pose on the approach axis) may plan after
    ``failure``: where a joint move (approach, drop) failed a check on its samples, or at its seam
    with a stroke; or where IK along the stroke found no solution within reach, within the joint
    limits or free, or a joint jump (not a singular or unverified IK solution)."""
    if failure is None:
        return False
    if failure.check is Check.STROKE_JUMP:
        return True
    if failure.check is Check.STROKE_IK:
        return isinstance(failure.raised, (OutOfReachError, JointLimitError, CollisionError))
    return bool({"approach", "drop"} & set(failure.segments))
