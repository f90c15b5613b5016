"""In which order the planner (:mod:`harvest.planning.plan`) tries the cut poses of the search,
and which longer strokes: a cut whose straight joint-space line from the start configuration to
its pre-cut pose crosses the plant is tried after the others, since its approach most likely
sweeps through the plant too, and such a longer-stroke variant is not tried. Only the order and
the variants are decided here: every trajectory is still checked completely.

Where along the line: ``PlanSettings.screen_fractions`` (0.5, 0.6, 0.7). On bench plan's nodes
(seed 0, session 17) the line at these fractions marked 86 % of the first approaches that
collided and 3.5 % of those that planned (at 0.5 and 0.6 alone: 65 % and 1.3 %), and 89 % of
the longer-stroke approaches that collided and none of the 15 that planned; the attempts it
saves go to cuts that plan (990 nodes planned of 1000 instead of 979, p99 CPU time 20.6-23.7 ms
instead of 23.7-24.6 ms over repeated runs; seeds 1 and 2 were not used to choose it)."""

from __future__ import annotations

import time

import numpy as np

from harvest.planning.cutpose import with_stroke


def line_crosses(checker, q_start, q_end, fractions) -> bool:
    """Whether the straight joint-space line from ``q_start`` to ``q_end`` comes closer than the
    checker's clearance at any of ``fractions`` of the way."""
    q_start = np.asarray(q_start, float)
    return any(checker.min_distance(q_start + f * (q_end - q_start))[0] < checker.min_clearance for f in fractions)


class CutOrder:
    """Iterates (rank, cut) in the order the planner tries them: of the first ``max_cuts`` cuts of
    the search ``cuts`` (rank: the search's order), those for which ``crosses(cut)`` is False
    first, then the others. A cut is drawn only when the one before is done with (``timings``
    ``cut_pose_ms`` adds up the search's time); ``drawn``, ``screened`` (put back) and
    ``exhausted`` (the search had no more) say what it did."""

    def __init__(self, cuts, max_cuts: int, crosses, timings: dict) -> None:
        self.cuts, self.max_cuts, self.crosses, self.timings = cuts, max_cuts, crosses, timings
        self.drawn, self.screened, self.exhausted = 0, 0, False
        timings.setdefault("cut_pose_ms", 0.0)

    def __iter__(self):
        later = []
        while self.drawn < self.max_cuts:
            t_c = time.perf_counter()
            cut = next(self.cuts, None)
            self.timings["cut_pose_ms"] += (time.perf_counter() - t_c) * 1e3
            if cut is None:
                self.exhausted = True
                break
            rank, self.drawn = self.drawn, self.drawn + 1
            if self.crosses(cut):
                self.screened += 1
                later.append((rank, cut))
                continue
            yield rank, cut
        yield from later


def stroke_variants(cut, settings, solver, checker, crosses):
    """The cut as planned, then (when its stroke is one of the short ones) the same cut with the
    full ``approach_distance_m`` stroke of the :class:`~harvest.planning.cut_search.CutSettings`
    ``settings``: a via pose on the approach axis, for joint moves that sweep the cutter through
    the stem or truss near the plant; not where ``crosses(longer)``: the straight line to its
    pre-cut pose crosses the plant too, so the via pose does not take the approach round it."""
    yield cut
    full = settings.approach_distance_m
    stroke = float(np.linalg.norm(cut.pre_cut.translation - cut.cut.translation))
    if stroke < full - 1e-9 and settings.retreat_distance_m == full:
        longer = with_stroke(cut, full, solver, checker, settings.max_stroke_joint_change_rad)
        if longer is not None and not crosses(longer):
            yield longer
