"""One error hierarchy for the whole toolkit.

Every error raised on purpose derives from :class:`HarvestError`, so a command-line entry
point can catch it and print its message (which always says what was wrong and what to
do) instead of a traceback. Packages subclass these; callers catch what they can handle.
"""

from __future__ import annotations


class HarvestError(Exception):
    """Base of every deliberate error in the toolkit.

    ``blocker`` (keyword): what blocks the task, where the code that raises the error knows it,
    as a short code for code to branch on (``harvest.planning.verdicts.Blocker`` values:
    ``"stem"``, ``"truss"``, ``"reach"``, ``"joint_limit"``, ...); None when the error names
    nothing. The message is for people: its wording never decides anything."""

    def __init__(self, *args, blocker: str | None = None):
        super().__init__(*args)
        self.blocker = blocker


class InputError(HarvestError, ValueError):
    """An argument has the wrong shape, dtype, range or value."""


class ConfigError(HarvestError):
    """A configuration file is missing, does not parse, or fails validation."""


class DatasetError(HarvestError):
    """A dataset folder or annotation file is missing, malformed or inconsistent."""


class PerceptionError(HarvestError):
    """Perception could not produce a trustworthy result (it never invents one)."""


class NoDepthError(PerceptionError):
    """No valid depth where it is needed (e.g. around a keypoint)."""


class CalibrationError(HarvestError):
    """Calibration samples or a calibration result are unusable."""


class PlanningError(HarvestError):
    """No safe plan: out of reach, joint limits, collision, singularity, ...

    ``cause`` (keyword): the kind of check that failed, a short code (``harvest.planning.verdicts.Check``
    values: ``"collision"``, ``"limit"``, ``"timing"``, ``"no_cut_collision"``, ...), or None."""

    def __init__(self, *args, blocker: str | None = None, cause: str | None = None):
        super().__init__(*args, blocker=blocker)
        self.cause = cause


class ArmError(HarvestError):
    """The arm refused, faulted or could not be reached."""


class DependencyError(HarvestError, ImportError):
    """An optional dependency is missing; the message names the package to install."""
