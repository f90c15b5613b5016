"""The 3D stage's values: its parameters (:class:`Pose3DParams`), the node pose it returns
(:class:`NodePose`, with the per-keypoint and per-line quality figures and the trust flags built
from them), its errors, and the node frame and angles both methods build the pose from.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from harvest_core.errors import InputError, NoDepthError, PerceptionError
from harvest_core.transforms import Transform, rotation_from_axes
from perception import KEYPOINT_NAMES
from perception import estimators as est

U, N, D, P = range(4)
"""indices of the keypoints in ``NodePose.points_C`` (the order of ``KEYPOINT_NAMES``)"""


# errors -------------------------------------------------------------------------------
class Pose3DInputError(InputError):
    """Keypoints, box or frame given to the 3D stage are malformed (names the keypoint)."""

    def __init__(self, message: str, keypoint: str | None = None):
        super().__init__(message)
        self.keypoint = keypoint


class KeypointDepthError(NoDepthError):
    """No usable depth at a keypoint (or along one of its segments)."""

    def __init__(self, message: str, keypoint: str):
        super().__init__(message)
        self.keypoint = keypoint


class DegeneratePoseError(PerceptionError):
    """The 3D keypoints coincide or are collinear, so angles or the node frame are undefined."""


# values -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Pose3DParams:
    """Parameters of both methods (the paper's values by default).

    w:       disc radius as a fraction of the box diagonal [-] (paper: 0.03); the improved
             method only uses its discs for the per-keypoint quality figures.
    n_min:   neighbours (others) needed within ``r_f_m`` to keep a point, as open3d counts them [-] (paper: 10).
    r_f_m:   outlier-removal radius [m] (paper: 0.005).
    Improved method only:
    gate_m:  depth gate around each keypoint's own depth, for its disc [m].
    segment_gate_m: band pixels further than this from N's depth are ignored [m].
    stem_radius_m, peduncle_radius_m: expected tube radii [m] (band width and surface
             correction); 0 disables the correction.
    band_fraction: band half-width as a fraction of the expected radius in pixels [-].
    segment_start: part of each segment next to N that is skipped (the junction) [-].
    ransac_threshold_m: inlier distance to a line [m]; ransac_iterations [-].
    max_stem_bend_deg: the stem halves N..U and N..D may bend this much from straight and
             must meet within ``node_miss_m`` at N; otherwise the worse half (or one without
             depth) is replaced by the other half continued through N [deg].
    peduncle_through_n: how the peduncle line is found. ``better`` (default): a free RANSAC
             line and one constrained through the stem's N are both fitted; the constrained
             one is kept when it covers more of N..P, or as much with at least
             ``through_n_share`` x the free line's inliers (an occluder or a neighbouring
             surface in the band rarely lines up with N). ``never``: the free line only;
             ``always``: the constrained line only; ``fallback``: the constrained line when
             the free one covers < 80 % of N..P, has < 60 % inliers or misses N by more than
             ``node_miss_m``. On the synthetic benchmark ``better`` did best with L515 noise;
             ``never`` is slightly better on ideal depth (N from the stem lines carries the
             stem-radius error of the surface correction).
    stem_choice_node / peduncle_choice_p: when the two stem halves disagree (or the free and
             the constrained peduncle lines), prefer the one whose depth at N's (P's) ray
             matches N's (P's) own depth (within 1 cm, the other off by > 2 cm): a keypoint
             that sees its tube tells which line passes through it.
    stem_choice_visible / visible_margin: then (deciding over both) keep the half whose
             continuation through N the other half's band does not see through: the share of
             that band's pixels seeing > ``see_through_m`` behind the continued tube, plus 1
             when the other half's keypoint's own pixel does, for each choice; the one lower by
             at least ``visible_margin`` is kept. A half fitted
             to an occluder in front of the stem continues in front of the stem the other
             band sees (seen through); the visible half continues behind an occluder, which a
             pixel may see in front (allowed).
    peduncle_continuity: fit the peduncle only to the part of its band that is depth-connected
             to N: walking out from N in twentieths of the band, a step of the median depth
             larger than ``continuity_jump_m`` ends it, and its first part must lie within
             ``continuity_start_m`` (plus the skipped length) of N's depth; used when that part
             spans >= 25 % of the band (beyond the step: an occluder or another surface) [m].
    see_through_m: (quality figure only) a segment pixel whose depth lies this far behind
             the fitted tube's front surface sees through the place where the fit put the
             tube [m]; ``LineQuality.see_through`` is the share of such pixels.
    seed:    RANSAC seed (results are deterministic).
    """

    w: float = 0.03
    n_min: int = 10
    r_f_m: float = 0.005
    gate_m: float = 0.02
    segment_gate_m: float = 0.25
    max_stem_bend_deg: float = 25.0
    peduncle_through_n: str = "better"
    node_miss_m: float = 0.01
    through_n_share: float = 1.0
    stem_choice_node: bool = True
    stem_choice_visible: bool = True
    visible_margin: float = 0.2
    max_see_through_flag: float = 0.2
    peduncle_choice_p: bool = True
    stem_radius_m: float = 0.0058
    peduncle_radius_m: float = 0.0035
    band_fraction: float = 0.7
    segment_start: float = 0.2
    ransac_threshold_m: float = 0.0025
    ransac_iterations: int = 48
    min_line_points: int = 12
    see_through_m: float = 0.015
    peduncle_continuity: bool = True
    continuity_start_m: float = 0.012
    continuity_jump_m: float = 0.008
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("w", "r_f_m", "gate_m", "stem_radius_m", "peduncle_radius_m", "ransac_threshold_m", "see_through_m",
                     "continuity_start_m", "continuity_jump_m"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise InputError(f"Pose3DParams.{name} must be a finite number >= 0, got {value}")
        if self.n_min < 1 or self.ransac_iterations < 1 or self.min_line_points < 2:
            raise InputError("Pose3DParams: n_min >= 1, ransac_iterations >= 1 and min_line_points >= 2 are required")
        if self.peduncle_through_n not in ("never", "fallback", "always", "better"):
            raise InputError("Pose3DParams.peduncle_through_n must be 'better', 'never', 'fallback' or 'always', "
                             f"got {self.peduncle_through_n!r}")
        if not np.isfinite(self.through_n_share) or self.through_n_share <= 0:
            raise InputError(f"Pose3DParams.through_n_share must be > 0, got {self.through_n_share}")
        if not 0 < self.band_fraction <= 1.5 or not 0 <= self.segment_start < 0.9:
            raise InputError("Pose3DParams: band_fraction must be in (0, 1.5] and segment_start in [0, 0.9)")


@dataclass(frozen=True)
class KeypointQuality:
    """How well one keypoint was supported by depth.

    disc_pixels: pixels in its disc; with_depth: of those, with valid depth;
    kept: points used (after outlier removal or the depth gate); spread_m: RMS distance of
    the kept points from their centroid [m]; depth_m: the keypoint's own depth (improved) [m];
    occlusion_m: (improved) how far in front of the fitted tube's surface the keypoint's own
    depth lies [m]; more than a couple of centimetres means the keypoint pixel sees
    something else (an occluder), so its position comes from the line, not from its pixel.
    """

    name: str
    disc_pixels: int
    with_depth: int
    kept: int
    spread_m: float
    depth_m: float = float("nan")
    occlusion_m: float = float("nan")
    behind_m: float = float("nan")
    """(improved) how far the nearest depth within the tube's image radius around the keypoint
    lies *behind* the fitted tube's front surface at its ray [m] (<= 0 when the keypoint sees
    the tube or something in front of it); a keypoint must see its tube or an occluder, so more
    than a centimetre means the fitted line passes in front of what the camera sees there"""


@dataclass(frozen=True)
class LineQuality:
    """One fitted segment of the improved method (``up`` N->U, ``down`` N->D, ``peduncle`` N->P).

    points: band points with depth inside the gate; inliers: RANSAC inliers;
    rms_m: inlier RMS distance to the line [m]; fitted: False when it fell back to the
    gated centroids (too few points).
    """

    name: str
    points: int
    inliers: int
    rms_m: float
    fitted: bool
    mode: str = "fit"
    see_through: float = float("nan")
    """share of the segment's axis pixels whose depth lies more than ``see_through_m`` behind
    the line's tube (see :func:`perception.estimators.see_through`): well above 0 means the
    line is not where the camera sees the tube (it lies on an occluder, or a continued stem
    half does not match the stem seen there)"""
    trimmed: bool = False
    """(peduncle) its band had a depth step and only the part depth-connected to N was fitted"""
    connected: float = float("nan")
    """(peduncle) the share of its band (along N..P) depth-connected to N: small means most of
    what the band sees is something else (an occluder over the peduncle, a surface beside it)"""


@dataclass(frozen=True)
class NodePose:
    """A peduncle node in the camera frame C.

    points_C: (4, 3) 3D U, N, D, P [m].
    alpha_up_rad / alpha_down_rad: angle between the peduncle and the stem above / below [rad].
    X_C_N: node frame, origin N; +Z along the stem upwards (D -> U); +X along the
        peduncle (N -> P) orthogonalised against Z; +Y = Z x X (right-handed).
    keypoints: per-keypoint depth support; lines: the improved method's line fits (empty
        for ``paper``); residual_m: the largest keypoint spread (paper) or line RMS
        (improved) [m] -- large values mean the result is not to be trusted.
    """

    method: str
    points_C: np.ndarray
    alpha_up_rad: float
    alpha_down_rad: float
    X_C_N: Transform
    keypoints: tuple[KeypointQuality, ...]
    lines: tuple[LineQuality, ...] = ()
    params: Pose3DParams = field(default_factory=Pose3DParams)
    stem_ambiguous: bool = False
    """(improved) the stem halves disagreed and the other band sees through the continuation of
    either one: neither half can be trusted to be the stem"""

    @property
    def alpha_up_deg(self) -> float:
        return float(np.degrees(self.alpha_up_rad))

    @property
    def alpha_down_deg(self) -> float:
        return float(np.degrees(self.alpha_down_rad))

    def point(self, name: str) -> np.ndarray:
        return self.points_C[KEYPOINT_NAMES.index(name)]

    @property
    def residual_m(self) -> float:
        if self.lines:
            return float(max(line.rms_m for line in self.lines))
        return float(max(k.spread_m for k in self.keypoints))

    def see_through_segments(self, max_share: float = 0.2) -> tuple[str, ...]:
        """Segments (``up``, ``down``, ``peduncle``) where more than ``max_share`` of the axis
        pixels see through the fitted tube: the line is not on the tube the camera sees there
        (improved method only; empty for ``paper``)."""
        return tuple(line.name for line in self.lines if np.isfinite(line.see_through) and line.see_through > max_share)

    def seen_behind(self, threshold_m: float = 0.01, names: str = "UNDP") -> tuple[str, ...]:
        """Keypoints (of ``names``) whose nearest depth lies more than ``threshold_m`` behind
        the fitted tube: the line passes in front of what the camera sees there (improved only)."""
        return tuple(k.name for k in self.keypoints
                     if k.name in names and np.isfinite(k.behind_m) and k.behind_m > threshold_m)

    def suspected_occlusions(self, threshold_m: float = 0.02) -> tuple[str, ...]:
        """Keypoints whose own depth lies more than ``threshold_m`` in front of the fitted
        tube (improved method only; empty for ``paper``)."""
        return tuple(k.name for k in self.keypoints if np.isfinite(k.occlusion_m) and k.occlusion_m > threshold_m)

    def quality_flags(self, max_see_through: float = 0.2, max_behind_m: float = 0.01, max_occlusion_m: float = 0.02,
                      min_connected: float = 0.3, min_points: int = 12) -> tuple[str, ...]:
        """Reasons to take a second look at this estimate (improved method; the paper's method
        measures none of these, so it has none): an empty tuple means the depth image agrees
        with it everywhere it was checked.

        * ``see_through <seg>``: the camera sees through a fitted segment (it lies on an occluder);
        * ``behind <kp>``: a keypoint's nearest depth, or its own pixel's depth by more than
          ``see_through_m``, lies behind the fitted tube (the line passes in front of what the
          camera sees there);
        * ``occluded <kp>`` (N, P): its own pixel sees something in front of the tube, so its
          position is the line's, with nothing at the keypoint to confirm it;
        * ``stem ambiguous``: the stem halves disagreed and neither continues consistently;
        * ``peduncle disconnected``: most of the peduncle's band is not depth-connected to N;
        * ``few points``: a fitted line rests on fewer than ``min_points`` inliers.
        """
        if self.method != "improved":
            return ()
        flags = [f"see_through {name}" for name in self.see_through_segments(max_see_through)]
        flags += [f"behind {name}" for name in self.seen_behind(max_behind_m)]
        # a keypoint's own pixel (its median depth) far behind the fitted tube: the line is not there
        flags += [f"behind {k.name}" for k in self.keypoints
                  if np.isfinite(k.occlusion_m) and k.occlusion_m < -self.params.see_through_m
                  and f"behind {k.name}" not in flags]
        flags += [f"occluded {name}" for name in self.suspected_occlusions(max_occlusion_m) if name in "NP"]
        if self.stem_ambiguous:
            flags.append("stem ambiguous")
        ped = next((line for line in self.lines if line.name == "peduncle"), None)
        if ped is not None and np.isfinite(ped.connected) and ped.connected < min_connected:
            flags.append("peduncle disconnected")
        if any(line.fitted and line.inliers < min_points for line in self.lines):
            flags.append("few points")
        return tuple(flags)

    @property
    def min_points(self) -> int:
        """Fewest points behind any keypoint (or fitted line): a quick trust figure."""
        counts = [k.kept for k in self.keypoints] + [line.inliers for line in self.lines if line.fitted]
        return int(min(counts))

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "keypoints_3d_C": {n: [float(c) for c in p] for n, p in zip(KEYPOINT_NAMES, self.points_C)},
            "alpha_up_deg": self.alpha_up_deg,
            "alpha_down_deg": self.alpha_down_deg,
            "alpha_up_rad": float(self.alpha_up_rad),
            "alpha_down_rad": float(self.alpha_down_rad),
            "X_C_N": self.X_C_N.to_dict(),
            "quality": {
                "keypoints": [asdict(k) for k in self.keypoints],
                "lines": [asdict(line) for line in self.lines],
                "residual_m": self.residual_m,
                "min_points": self.min_points,
                "suspected_occlusions": list(self.suspected_occlusions()),
                "see_through_segments": list(self.see_through_segments()),
                "stem_ambiguous": self.stem_ambiguous,
                "flags": list(self.quality_flags()),
            },
        }


# the node frame and angles -----------------------------------------------------------------
def node_frame(n: np.ndarray, stem_up: np.ndarray, peduncle: np.ndarray) -> Transform:
    """The node frame X_C_N: origin ``n``, +Z along ``stem_up``, +X along ``peduncle`` orthogonalised
    against Z (raises :class:`DegeneratePoseError` when the two directions coincide)."""
    try:
        z = stem_up / np.linalg.norm(stem_up)
        rot = rotation_from_axes(z=z, x=peduncle - (peduncle @ z) * z)  # Z exact, X orthogonalised
    except InputError as exc:
        raise DegeneratePoseError(
            f"cannot build the node frame: {exc} (stem and peduncle directions coincide); "
            "check the keypoints"
        ) from exc
    return Transform(rot, n)


def node_angles(n: np.ndarray, to_u: np.ndarray, to_d: np.ndarray, to_p: np.ndarray) -> tuple[float, float]:
    """alpha_up = angle(NP, NU), alpha_down = angle(NP, ND) [rad] (the paper's Eq. 9), from the vectors
    N->U, N->D, N->P (raises :class:`DegeneratePoseError` when one is shorter than 1 um)."""
    for name, v in (("U", to_u), ("D", to_d), ("P", to_p)):
        if np.linalg.norm(v) < 1e-6:
            raise DegeneratePoseError(
                f"3D keypoints N and {name} coincide (closer than 1 um), so the angles are undefined; "
                "check that the keypoints are distinct and lie on the plant"
            )
    return est.angle_between(to_p, to_u), est.angle_between(to_p, to_d)
