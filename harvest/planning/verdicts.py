"""What the planner's checks found, as values: code branches on these, people read the sentences.

Decides nothing itself; the typed facts that the cut-pose search and the planner produce where
a check fails, and that :mod:`harvest.planning.diagnosis` reads:

* :class:`Blocker`: what blocks a node (stem, truss, neighbour, reach, joint limit, perception,
  other), and :func:`obstacle_blocker`, the category of an obstacle by its name;
* :class:`Check`: the kind of check (or step) that failed;
* :class:`CutCandidate`: one cut candidate the search looked at (``CutPose.tried``): its
  rotation, the sentence, the check and the facts the blocker follows from (the obstacle hit,
  the planning error it stands for, how many candidates it sums up);
* :class:`CheckFailure`: one failed check of a cut cycle (a segment's limits, its collisions,
  its timing), which the planner raises as an exception;
* :class:`PlanFailure`: what a planning error says for code (its blocker, the check it came
  from, its class), the part of it a cycle result keeps (:func:`failure_of`).

Exceptions carry the same facts as attributes (``HarvestError.blocker``,
``PlanningError.cause``: the :class:`Blocker` and :class:`Check` values), set where they are
raised; a message's wording never decides anything.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field


class Blocker(enum.StrEnum):
    NONE = "none"
    STEM = "stem"
    TRUSS = "truss"
    NEIGHBOUR = "neighbour"
    REACH = "reach"
    JOINT_LIMIT = "joint_limit"
    PERCEPTION = "perception"
    OTHER = "other"
    """an arm or camera fault, an interruption: nothing about the node"""


_ARM_PARTS = ("base", "shoulder", "upper_arm", "elbow", "forearm", "wrist_1", "wrist_2", "wrist_3", "cutter")


def obstacle_blocker(name: str) -> Blocker:
    """The category of an obstacle (or robot part, for self-collision) by its name (the names
    the planner and the benches give their obstacles: ``stem``, ``stem_below``, ``truss``,
    ``floor``, ``neighbour_*``, ``true_*``)."""
    if name.startswith("neighbour"):
        return Blocker.NEIGHBOUR
    if "stem" in name:
        return Blocker.STEM
    if "truss" in name or "fruit" in name:
        return Blocker.TRUSS
    if "floor" in name:
        return Blocker.REACH
    if any(name.startswith(p) for p in _ARM_PARTS):
        return Blocker.JOINT_LIMIT  # the arm in its own way (self-collision)
    return Blocker.REACH


def pair_blocker(pair: str) -> Blocker | None:
    """The blocker of a colliding pair as the checker names it (the robot part first): the
    category of the obstacle, or for self-collision the arm's; None without a pair."""
    from harvest.robot.collision import pair_parts

    other = pair_parts(pair)[1]
    return obstacle_blocker(other) if other else None


def swept_blocker(name: str) -> Blocker | None:
    """The blocker a cut stroke's swept-volume failure names: the stem or the truss it came
    near; None against anything else (the floor: the candidates decide, as for a failure that
    names nothing)."""
    b = obstacle_blocker(name)
    return b if b in (Blocker.STEM, Blocker.TRUSS) else None


class Check(enum.StrEnum):
    """The kind of check (or step) that failed, or passed (:attr:`FEASIBLE`)."""

    # one cut candidate (the cut-pose search, CutPose.tried)
    FEASIBLE = "feasible"
    """the cutter, IK and the arm at the cut pass (the score is in the record)"""
    BLADE_PLANE = "blade_plane"
    """a stem crosses the blade plane inside the cutter (every rotation of that plane collides)"""
    CUTTER_COLLISION = "cutter_collision"
    """the cutter alone at the cut pose is closer to an obstacle than the clearance"""
    SCREENED = "screened"
    """wide-search candidates the vectorised bound rejected (a collision of the cutter; counted)"""
    NO_IK = "no_ik"
    """no IK solution for the cut pose (the planning error it stands for says why)"""
    ARM_COLLISION = "arm_collision"
    """the arm at the cut's IK solution is closer to an obstacle (or itself) than the clearance"""
    STROKE_IK = "stroke_ik"
    """no IK solution for the pre-cut or retreat pose on the cut's branch (or along the stroke)"""
    STROKE_JUMP = "stroke_jump"
    """the straight stroke changes a joint too much: it passes near a singularity"""
    STROKE_COLLISION = "stroke_collision"
    """the arm at the pre-cut or retreat pose collides"""
    NO_STROKE = "no_stroke"
    """no stroke length left to try"""
    # the cut cycle (the planner)
    OUT_OF_REACH = "out_of_reach"
    """the node is farther from the shoulder than the arm reaches with the cutter"""
    START_COLLISION = "start_collision"
    """the start configuration is in collision"""
    LIMIT = "limit"
    """a segment's samples break a joint position, velocity or acceleration limit (also at a seam,
    or a through speed or stroke speed the joint limits do not allow)"""
    COLLISION = "collision"
    """a segment's sample (or the cutter's swept volume) is closer than the clearance"""
    TIMING = "timing"
    """Ruckig could not time a segment"""
    # no cut pose at all (the cut-pose generator's error, summarising the candidates)
    NO_CUT_COLLISION = "no_cut_collision"
    """no collision-free cut (the candidates' counts decide the blocker)"""
    NO_CUT_REACH = "no_cut_reach"
    """every candidate out of reach (the candidates' counts decide the blocker)"""
    NO_CUT_JOINT_LIMIT = "no_cut_joint_limit"
    NO_CUT_SINGULARITY = "no_cut_singularity"
    NO_CUT = "no_cut"
    """no cut, for another reason (IK that did not converge, no stroke)"""


CANDIDATES_DECIDE = (Check.NO_CUT_COLLISION, Check.NO_CUT_REACH)
"""causes of a planning error whose blocker the candidates' counts decide (it sums them up)"""


@dataclass(frozen=True)
class CutCandidate:
    """One cut candidate the search looked at (``CutPose.tried``): ``text`` is the sentence for
    people, the rest the facts code reads."""

    rotation_deg: float
    text: str
    check: Check
    error: str = ""
    """the class of the planning error the failed check stands for (``OutOfReachError``,
    ``JointLimitError``, ``SingularityError``, ``IKConvergenceError``, ``CollisionError``; ''
    for a feasible candidate or one that stands for none)"""
    obstacle: str = ""
    """the obstacle (or, for self-collision, the other robot part) a collision check hit"""
    count: int = 1
    """candidates this record sums up (the wide search's screened ones)"""
    tilt_deg: float = 0.0
    score: float | None = None
    """the feasible candidate's score"""
    wide: bool = False
    """a record that sums up the wide search (its screened candidates; its planes all crossed)"""

    @property
    def feasible(self) -> bool:
        return self.check is Check.FEASIBLE

    @property
    def blocker(self) -> Blocker | None:
        """What blocks this candidate (None: feasible, or nothing named)."""
        if self.check is Check.BLADE_PLANE:
            return Blocker.STEM  # (only the stems are tested against the blade plane)
        if self.obstacle:
            return obstacle_blocker(self.obstacle)
        if self.error in ("OutOfReachError", "SingularityError", "IKConvergenceError"):
            return Blocker.REACH
        if self.error == "JointLimitError":
            return Blocker.JOINT_LIMIT
        return None

    def to_list(self) -> list:
        """[rotation_deg, text, blocker] as the cycle log writes it (blocker: its value or None)."""
        b = self.blocker
        return [float(self.rotation_deg), self.text, b.value if b is not None else None]


@dataclass(frozen=True)
class CheckFailure:
    """One failed check of a cut cycle: the kind, the sentence, what blocks it, and the segments
    whose samples failed it (both at a seam; none for a segment that could not be timed or a
    through speed over the limits). ``raised``: an error raised along the way (IK along a stroke),
    re-raised as it is."""

    check: Check
    text: str
    blocker: Blocker | None = None
    segments: tuple[str, ...] = ()
    raised: Exception | None = None
    exact: Callable[[], CheckFailure | None] | None = field(default=None, compare=False, repr=False)
    """a probe's failure: the complete check up to the probed sample, run on demand (a probe names
    the probed sample's pair; the complete check names the first collision)"""

    def complete(self) -> CheckFailure:
        """This failure as the complete check names it (the first collision, its pair and
        blocker): runs ``exact`` for a probe's failure, the same failure for any other."""
        got = self.exact() if self.exact is not None else None
        return got if got is not None else self

    def error(self) -> Exception:
        """The planning error this failure is raised as: by its kind (the sentence around its
        text, its blocker and check as attributes), or the error raised along the way."""
        from harvest.planning.errors import CollisionError, LimitViolationError, TrajectoryError

        if self.raised is not None:
            return self.raised
        kw = {"blocker": self.blocker, "cause": self.check}
        if self.check is Check.TIMING:
            return TrajectoryError(f"the cut cycle cannot be timed: {self.text}", **kw)
        if self.check is Check.LIMIT:
            return LimitViolationError(f"the cut cycle breaks a limit: {self.text}; nothing was sent", **kw)
        return CollisionError(f"the cut cycle collides: {self.text}; nothing was sent", **kw)

    @classmethod
    def of_error(cls, exc, default: Check = Check.STROKE_IK) -> CheckFailure:
        """A planning error raised while a cycle was built (IK along a stroke, the whole cycle's
        check), as its failure: re-raised as it is; its check is its cause (else ``default``)."""
        return cls(Check(exc.cause) if exc.cause else default, str(exc), Blocker(exc.blocker) if exc.blocker else None,
                   raised=exc)


@dataclass(frozen=True)
class PlanFailure:
    """What a planning error says for code: the blocker it names (None: nothing, the candidates
    decide), the check it came from (None: not from a check) and its class name."""

    blocker: Blocker | None = None
    cause: Check | None = None
    error: str = ""

    @property
    def candidates_decide(self) -> bool:
        """Whether the candidates' counts, not the error, name the blocker."""
        return self.blocker is None or self.cause in CANDIDATES_DECIDE

    def to_dict(self) -> dict:
        return {"blocker": self.blocker.value if self.blocker is not None else None,
                "cause": self.cause.value if self.cause is not None else None, "error": self.error}

    @classmethod
    def from_dict(cls, d: dict | None) -> PlanFailure | None:
        """From :meth:`to_dict` (None for a record without one: a log written before these
        were logged says nothing typed, and its diagnosis falls back to the candidates)."""
        if not d:
            return None
        return cls(Blocker(d["blocker"]) if d.get("blocker") else None,
                   Check(d["cause"]) if d.get("cause") else None, d.get("error", ""))


def failure_of(exc: BaseException | None) -> PlanFailure | None:
    """The :class:`PlanFailure` of an error (its ``blocker`` and ``cause`` attributes)."""
    if exc is None:
        return None
    blocker = getattr(exc, "blocker", None)
    cause = getattr(exc, "cause", None)
    return PlanFailure(Blocker(blocker) if blocker else None, Check(cause) if cause else None, type(exc).__name__)
