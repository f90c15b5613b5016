"""Planning retries: on which estimate, and from which pose, the cut cycle is planned, and
when to try another.

Decides:

* the start poses of a plan (:func:`plan_starts`): where the arm stands, then the poses it
  looked from before (the scan pose first); the first start from which a cut cycle works is
  used (:func:`first_plan`), and the arm goes back there before the approach: the cut is the
  same, only the way into it differs;
* the outcome of a failed plan, by the planning error's type (:func:`plan_outcome`), and what
  the error says for code (its blocker and check: a :class:`~harvest.planning.verdicts.PlanFailure`);
* whether another view's estimate is planned on (:class:`Retries`): the collision model of
  the stem and truss is the estimate, so after a COLLISION or PLANNING_FAILED (never with
  ``perception.confirm_view``) the other trusted views' estimates are tried, one by one; only
  one that another trusted view agrees with (:func:`harvest.cycle.trust.views_agree`): where a
  trusted estimate plans as blocked, a different estimate that plans cleanly is more often
  wrong than right (session 9's rows: the one such cut that no other view agreed with was
  20 mm and 40 deg off; the three that another view confirmed were within tolerance).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvest.cycle.outcomes import Outcome
from harvest.cycle.trust import views_agree
from harvest_core.errors import PlanningError

RETRY_ON = (Outcome.COLLISION, Outcome.PLANNING_FAILED)
"""plan outcomes after which another view's estimate is planned on"""


@dataclass(frozen=True)
class PlanAttempt:
    """A plan on one estimate: ``outcome`` None and the plan, or the outcome and its reason."""

    outcome: Outcome | None
    reason: str = ""
    failure: Any = None
    """the planning error's :class:`~harvest.planning.verdicts.PlanFailure` (None with a plan)"""
    plan: Any = None
    q_start: np.ndarray | None = None
    from_view: str = ""
    """the viewpoint whose pose the plan starts from ('' where the arm stands)"""


def plan_starts(q_now, views: list) -> list[tuple[np.ndarray, str]]:
    """[(q_start, view name), ...]: where the arm stands (``q_now``, name ''), then each view's
    pose that differs from those before it by more than 1e-3 rad."""
    starts = [(q_now, "")]
    for v in views:
        if all(np.abs(v.q - q).max() > 1e-3 for q, _ in starts):
            starts.append((v.q, v.viewpoint))
    return starts


def first_plan(planner, node, starts: list, q_drop, q_next=None) -> tuple:
    """(plan, q_start, view name) for the first of ``starts`` = [(q_start, view name), ...]
    that a cut cycle can start from (``q_next``: where the arm goes after the drop, see
    :meth:`harvest.planning.Planner.plan`); raises the first start's :class:`PlanningError`
    when none can."""
    first = None
    for q_start, name in starts:
        try:
            return planner.plan(node, q_start, q_drop, q_next), q_start, name
        except PlanningError as exc:
            first = first or exc
    raise first


def plan_outcome(exc: PlanningError) -> Outcome:
    """The outcome of a planning error, by its type (:mod:`harvest.planning.errors`)."""
    from harvest.planning.errors import CollisionError, JointLimitError, OutOfReachError

    if isinstance(exc, (OutOfReachError, JointLimitError)):
        return Outcome.OUT_OF_REACH
    if isinstance(exc, CollisionError):
        return Outcome.COLLISION
    return Outcome.PLANNING_FAILED


def plan_on(planner, view, starts: list, q_drop, q_next=None) -> PlanAttempt:
    """Plan the cut cycle on ``view``'s estimate from the first workable start."""
    from harvest.planning.cut_geometry import NodeKeypoints
    from harvest.planning.verdicts import failure_of

    try:
        node = NodeKeypoints.from_points(*(view.points_B[k] for k in ("N", "P", "U", "D")))
        plan, q_start, from_view = first_plan(planner, node, starts, q_drop, q_next)
    except PlanningError as exc:
        return PlanAttempt(plan_outcome(exc), str(exc), failure_of(exc))
    return PlanAttempt(None, plan=plan, q_start=q_start, from_view=from_view)


@dataclass
class Retries:
    """The estimates planned on so far in one cycle (the first: the best view's)."""

    planned: list = field(default_factory=list)

    def allowed(self, outcome: Outcome, pc) -> bool:
        """Whether a plan that ended in ``outcome`` may be tried on another estimate."""
        return outcome in RETRY_ON and not pc.confirm_view

    def unplanned(self, trusted: list, pc):
        """The first trusted view not planned on yet that another trusted view agrees with
        (``pc``: the perception section, its ``confirm_*`` tolerances), or None."""
        return next((v for v in trusted if v not in self.planned
                     and any(views_agree(v, w, pc) for w in trusted if w is not v)), None)

    def failure(self, reason: str) -> str:
        """The message of the cycle's planning failure (how many estimates were tried)."""
        return reason if len(self.planned) == 1 else f"{reason} (planned on {len(self.planned)} views' estimates)"
