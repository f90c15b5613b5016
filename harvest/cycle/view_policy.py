"""The view policy: which view to take next while a node's estimate is not trusted (or not
confirmed), where to place it, and which estimate is the best so far.

Decides, view by view (:class:`ViewSearch`):

* the order of the views (:func:`view_options`): the other preferred viewpoints
  (``perception.viewpoints``, the paper's best first) placed around the estimated node, then
  the first view swung 20 and 35 deg either way about it;
* the square-on view first, once per node, after a view whose estimate was doubted with
  :attr:`~harvest.cycle.trust.Doubt.OUT_OF_PLANE` (the paper's section 4.2, next best view):
  the camera turned about the node until the estimated peduncle lies across the image
  (:func:`square_on_yaw`);
* where another view looks (:func:`node_anchor`, :func:`placed_node`, :func:`camera_poses`):
  around a trusted estimate, or only the 2D N of an untrusted one (an occluder's 3D fit can
  lie centimetres off), or the scan's aim point;
* after each look (:meth:`ViewSearch.record`): the trusted views, whether two agree (the
  estimate is confirmed) and which estimate is the best (:func:`rank`).

The arm's moves and the looks themselves are the state machine's (:mod:`harvest.cycle.machine`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest.cycle.trust import Doubt, fit_residual_m, views_agree
from harvest_core.errors import HarvestError
from harvest_core.transforms import Transform, rotation_from_rotvec

SWINGS_DEG = (20.0, -20.0, 35.0, -35.0)
"""turns of the first view about the vertical through the node, in the order they are tried"""


def view_options(viewpoints, scan_viewpoint: str) -> list[tuple[str, float]]:
    """The views still to try for a node scanned from ``scan_viewpoint``: (viewpoint, 0) for the
    other preferred ``viewpoints``, then ("swing", yaw_deg) for each of :data:`SWINGS_DEG`."""
    return [(vp, 0.0) for vp in viewpoints if vp != scan_viewpoint] + [("swing", yaw) for yaw in SWINGS_DEG]


@dataclass(frozen=True)
class NextView:
    """The view chosen next: ``option`` is a viewpoint name, ``swing`` or ``square-on``."""

    option: str
    yaw_deg: float
    centre_B: np.ndarray
    """where the node is believed to be [m, B]: the view is aimed there"""
    node_B: dict
    """the node the view is placed around (named viewpoints)"""
    X_B_C_about: Transform
    """the camera that a swing or the square-on view turns about the node"""
    because: str
    """why another view is taken, for people"""

    @property
    def swung(self) -> bool:
        return self.option in ("swing", "square-on")

    @property
    def label(self) -> str:
        return f"{self.option} {self.yaw_deg:+.0f} deg" if self.swung else self.option


@dataclass
class ViewSearch:
    """The views of one cycle so far: the best estimate, the trusted views, the viewpoints
    still to try (None: not made yet) and the ones skipped (unreachable)."""

    best: object
    origin_B: object
    """where the scan aimed [m, B] (the row map), or None"""
    confirmed: bool
    trusted: list = field(default_factory=list)
    options: list | None = None
    skipped: list = field(default_factory=list)
    squared: bool = False
    """a square-on view (:func:`square_on_yaw`) was chosen"""
    confirm_below: float | None = None
    """a trusted estimate whose detection scored below this is confirmed only by another trusted
    view that agrees with it, or replaced by a trusted one at or above it
    (``keypoints.confirm_below_score``; None: every trusted estimate stands)"""

    def __post_init__(self):
        if self.best.quality_ok:
            self.trusted.append(self.best)
            if self._doubtful(self.best):
                self.confirmed = False

    def _doubtful(self, view) -> bool:
        """A trusted view's detection scored below ``confirm_below``."""
        return self.confirm_below is not None and view.chosen is not None and view.chosen.score < self.confirm_below

    def next_view(self, views: list, pc) -> NextView:
        """Take the next option (``options`` must not be empty): the square-on view first when
        the last view's peduncle was out of the image plane and none was taken yet."""
        best, last, first = self.best, views[-1], views[0]
        if not self.squared and last.points_B is not None and not last.quality_ok \
                and Doubt.OUT_OF_PLANE in last.doubts:
            # next best view (the paper's section 4.2): the last view's peduncle points out
            # of the image plane, so turn its camera about the node until the estimated
            # peduncle lies across the image (once per node; the estimate may be what was wrong)
            yaw = square_on_yaw(last, pc.max_out_of_plane_deg)
            if yaw is not None:
                self.squared = True
                self.options.insert(0, ("square-on", yaw))
        option, yaw = self.options.pop(0)
        centre = node_anchor(best, first, pc.view_distance_m)
        return NextView(option, yaw, centre, placed_node(best, centre),
                        (last if option == "square-on" else first).X_B_C,
                        best.quality_reason if not best.quality_ok else "another estimate")

    def record(self, view, pc) -> None:
        """Take in a new ``view``: a trusted one joins the trusted views (confirming the
        estimate when it agrees with one of them, and becoming the best when the best was not
        trusted, or was an unconfirmed doubtful one and this one is not doubtful); an untrusted
        one becomes the best when it ranks above an untrusted best."""
        best = self.best
        if view.quality_ok:
            pair = next((t for t in self.trusted if views_agree(t, view, pc)), None)
            self.trusted.append(view)
            if pair is not None:
                # (a doubtful estimate confirmed by a confident one: the confident one is cut on)
                self.best = view if self._doubtful(pair) and not self._doubtful(view) else pair
                self.confirmed = True
            elif not best.quality_ok:
                self.best = view
                if self._doubtful(view):
                    self.confirmed = False
            elif not self.confirmed and self._doubtful(best) and not self._doubtful(view) and not pc.confirm_view:
                self.best, self.confirmed = view, True  # a confident trusted view needs no confirmation
        elif view.points_B is not None and not best.quality_ok and rank(view) < rank(best):
            self.best = view


def camera_poses(nxt: NextView, pc) -> list[Transform]:
    """Camera poses [B] for ``nxt``, the preferred first: a swing or the square-on view turns
    ``X_B_C_about`` by ``yaw_deg`` about the vertical through ``centre_B``; a named viewpoint
    looks at ``node_B`` from the configured distance and offset, else a little farther
    (+0.1 m) or with a larger offset (+15 deg)."""
    from harvest.sim.viewpoints import camera_pose_for
    from perception.node_axes import node_axes

    if nxt.swung:
        N = np.asarray(nxt.centre_B, float)
        R = rotation_from_rotvec([0.0, 0.0, np.radians(nxt.yaw_deg)])
        return [Transform(R, N - R @ N) @ nxt.X_B_C_about]
    node = node_axes(nxt.node_B)
    poses = []
    for dist, offset in ((pc.view_distance_m, pc.view_offset_deg), (pc.view_distance_m + 0.1, pc.view_offset_deg),
                         (pc.view_distance_m, min(80.0, pc.view_offset_deg + 15.0))):
        try:
            poses.append(camera_pose_for(node, nxt.option, dist, np.random.default_rng(0), offset_deg=offset,
                                         roll_deg=0.0))
        except HarvestError:
            pass
    return poses


def square_on_yaw(view, max_out_of_plane_deg: float, max_yaw_deg: float = 45.0) -> float | None:
    """The turn [deg] of ``view``'s camera about the vertical through the node that brings its
    estimated peduncle (N -> P, in B) nearest the image plane, within +-``max_yaw_deg`` (5 deg
    steps, the smallest turn among equals); None when no turn of at least 10 deg brings it
    within ``max_out_of_plane_deg``."""
    ped = np.asarray(view.points_B["P"], float) - np.asarray(view.points_B["N"], float)
    length = float(np.linalg.norm(ped))
    if length < 1e-6:
        return None
    ped /= length
    z = view.X_B_C.rotation[:, 2]
    best = None
    for deg in sorted(np.arange(-max_yaw_deg, max_yaw_deg + 1e-9, 5.0), key=abs):
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        zr = np.array([c * z[0] - s * z[1], s * z[0] + c * z[1], z[2]])  # R_z(deg) @ z
        out = float(np.degrees(np.arcsin(min(1.0, abs(float(ped @ zr))))))
        if best is None or out < best[1] - 1e-9:
            best = (float(deg), out)
    if best is None or abs(best[0]) < 10.0 or best[1] > max_out_of_plane_deg:
        return None
    return best[0]


def scan_aim(first, distance_m: float) -> np.ndarray:
    """The point [m, B] the first (scan) view aims at: ``distance_m`` along its optical axis."""
    return first.X_B_C.apply([0.0, 0.0, distance_m])


def node_anchor(best, first, distance_m: float) -> np.ndarray:
    """Where the node is believed to be [m, B], for aiming and choosing in another view: the
    trusted estimate's N; for an untrusted one only its 2D N is believed (an occluder in front
    of the node can put the 3D estimate centimetres off, and a neighbouring node would then be
    chosen in the next image), at the scan distance along N's ray; without a detection, the
    point the first view aims at."""
    if best.quality_ok and best.points_B is not None:
        return np.asarray(best.points_B["N"], float)
    if best.chosen is not None and best.frame is not None:
        ray = best.frame.intrinsics.deproject(np.asarray(best.chosen.keypoints_px[1], float)[None, :], 1.0)[0]
        return best.X_B_C.apply(ray / np.linalg.norm(ray) * distance_m)
    return scan_aim(first, distance_m)


def placed_node(best, centre_B) -> dict:
    """The node [m, B] another view is placed around (a named viewpoint looks at it along its
    stem-peduncle plane's normal, V1): a trusted estimate as it is; an untrusted one moved so
    that its N lies at ``centre_B`` (only its 2D N is believed, see :func:`node_anchor`: a
    view placed around an occluder's 3D fit looks past the node), keeping its directions;
    without an estimate, :func:`nominal_node`."""
    if best.points_B is None:
        return nominal_node(centre_B, best)
    if best.quality_ok:
        return best.points_B
    shift = np.asarray(centre_B, float) - np.asarray(best.points_B["N"], float)
    return {k: np.asarray(v, float) + shift for k, v in best.points_B.items()}


def nominal_node(centre_B, view) -> dict:
    """A stand-in node [m, B] to aim a named viewpoint at when a view gave no 3D estimate: N
    at ``centre_B``, a vertical stem, and a horizontal peduncle 50 mm long across that view
    (toward the side where the detection put P, if there was one)."""
    N = np.asarray(centre_B, float)
    across = view.X_B_C.rotation[:, 0].copy()
    across[2] = 0.0
    if np.linalg.norm(across) < 1e-6:  # the camera looked straight down: any horizontal will do
        across = np.array([1.0, 0.0, 0.0])
    across /= np.linalg.norm(across)
    if view.chosen is not None and view.chosen.keypoints_px[3][0] < view.chosen.keypoints_px[1][0]:
        across = -across
    up = np.array([0.0, 0.0, 0.03])
    return {"N": N, "U": N + up, "D": N - up, "P": N + 0.05 * across}


def rank(view) -> tuple:
    """Lower is better: trusted first, then fewer doubts, then the smaller fit residual."""
    if view.pose is None:
        return (2, 99, np.inf)
    r = fit_residual_m(view.pose)
    return (0 if view.quality_ok else 1, max(1, len(view.doubts)), r if np.isfinite(r) else 1.0)
