"""Which view next (harvest.cycle.view_policy): the order of the views, the square-on view on
the OUT_OF_PLANE code (not on the words), the best estimate; no simulated cell."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.cell import PerceptionSection
from harvest.cycle.records import View
from harvest.cycle.trust import Doubt
from harvest.cycle.view_policy import NextView, ViewSearch, camera_poses, rank, view_options
from harvest_core.transforms import Transform

PC = PerceptionSection()
X_B_C = Transform(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), [0.0, -0.5, 0.3])  # looks along +y
N = np.array([0.0, 0.0, 0.3])


class _Pose:
    """What rank reads of a 3D estimate: no fitted lines, one keypoint spread of 2 mm."""

    lines, keypoints = (), (type("K", (), {"spread_m": 0.002})(),)


def _view(ped_dir=(1.0, 0.0, 0.0), ok=False, doubts=(), reason="", N_B=N):
    v = View("V2", np.zeros(6), Transform.identity(), X_B_C, None)
    v.points_B = {"N": N_B, "P": N_B + 0.04 * np.asarray(ped_dir, float), "U": N_B + [0, 0, 0.06],
                  "D": N_B - [0, 0, 0.06]}
    v.quality_ok, v.doubts, v.quality_reason = ok, tuple(doubts), reason or ("ok" if ok else "doubted")
    v.pose = _Pose()
    return v


def test_the_other_preferred_viewpoints_come_first_then_the_swings():
    assert view_options(["V2", "V1", "V3"], "V2") == [("V1", 0.0), ("V3", 0.0), ("swing", 20.0), ("swing", -20.0),
                                                      ("swing", 35.0), ("swing", -35.0)]


def test_the_square_on_view_follows_the_out_of_plane_code_once_whatever_the_sentence_says():
    a = np.radians(50.0)
    out = (np.cos(a), -np.sin(a), 0.0)  # 50 deg toward the camera
    first = _view(out, doubts=[Doubt.OUT_OF_PLANE], reason="reworded: the stalk points at you")
    search = ViewSearch(first, None, confirmed=True, options=view_options(PC.viewpoints, "V2"))
    nxt = search.next_view([first], PC)
    assert nxt.option == "square-on" and abs(nxt.yaw_deg) == 45.0 and nxt.swung and search.squared
    assert nxt.label == f"square-on {nxt.yaw_deg:+.0f} deg" and nxt.because == first.quality_reason
    assert search.options[0] == ("V1", 0.0)  # the queue goes on after it
    assert search.next_view([first], PC).option == "V1"  # once per node
    # the words alone do nothing: a view doubted for another reason gets no square-on view
    worded = _view(out, doubts=[Doubt.FIT_RESIDUAL], reason="peduncle 50 deg out of the image plane > 40 deg")
    search = ViewSearch(worded, None, confirmed=True, options=view_options(PC.viewpoints, "V2"))
    assert search.next_view([worded], PC).option == "V1" and not search.squared


def test_a_swing_turns_the_camera_about_the_vertical_through_the_node():
    nxt = NextView("swing", 20.0, N, {}, X_B_C, "")
    (pose,) = camera_poses(nxt, PC)
    assert np.isclose(np.linalg.norm(pose.translation[:2] - N[:2]), np.linalg.norm(X_B_C.translation[:2] - N[:2]))
    assert np.isclose(pose.translation[2], X_B_C.translation[2])
    assert np.isclose(np.degrees(np.arctan2(*(pose.translation[:2] - N[:2])[::-1]))
                      - np.degrees(np.arctan2(*(X_B_C.translation[:2] - N[:2])[::-1])), 20.0)
    assert np.allclose(pose.inverse().apply(N)[:2], 0.0, atol=1e-9)  # still looks at the node
    named = camera_poses(NextView("V1", 0.0, N, _view().points_B, X_B_C, ""), PC)
    assert named and all(np.isclose(np.linalg.norm(p.translation - N), d) for p, d in
                         zip(named, (PC.view_distance_m, PC.view_distance_m + 0.1, PC.view_distance_m)))


def test_trusted_views_that_agree_confirm_and_an_untrusted_best_gives_way():
    first = _view(ok=False)
    search = ViewSearch(first, None, confirmed=False)
    assert search.trusted == []
    worse = _view(ok=False)
    worse.pose = None
    search.record(worse, PC)
    assert search.best is first  # no 3D estimate does not beat one
    fewer = _view(ok=False, doubts=[Doubt.END_ON])
    first.doubts = (Doubt.END_ON, Doubt.STEM_TILT)
    search.record(fewer, PC)
    assert search.best is fewer  # fewer doubts
    first = fewer
    a = _view(ok=True)
    search.record(a, PC)
    assert search.best is a and not search.confirmed and search.trusted == [a]
    far = _view(ok=True, N_B=N + [0.05, 0.0, 0.0])
    search.record(far, PC)
    assert search.best is a and not search.confirmed  # 50 mm apart: no confirmation
    b = _view(ok=True, N_B=N + [0.004, 0.0, 0.0])
    search.record(b, PC)
    assert search.confirmed and search.best is a and search.trusted == [a, far, b]


def test_rank_puts_trusted_first_then_fewer_doubts():
    def ranked(ok, doubts):
        return rank(_view(ok=ok, doubts=doubts))

    none = _view()
    none.pose = None
    assert ranked(True, ()) < ranked(False, [Doubt.END_ON]) < ranked(False, [Doubt.END_ON, Doubt.STEM_TILT]) < rank(none)


def test_nominal_node_stands_across_the_view_on_the_detection_s_side():
    from harvest.cycle import Candidate, View, nominal_node
    from harvest_core.transforms import Transform, look_at

    X_B_C = look_at(np.array([0.0, -0.5, 0.2]), np.array([0.0, 0.0, 0.3]))
    view = View("V2", np.zeros(6), Transform(), X_B_C)
    centre = np.array([0.0, 0.0, 0.3])
    right = nominal_node(centre, view)  # no detection: toward the image's +x
    assert np.allclose(right["N"], centre) and np.allclose(right["U"] - right["D"], [0, 0, 0.06])
    d = right["P"] - right["N"]
    assert abs(d[2]) < 1e-12 and np.isclose(np.linalg.norm(d), 0.05)
    assert d @ X_B_C.rotation[:, 0] > 0
    kp = np.array([[300.0, 100], [300, 180], [300, 260], [220, 180]])  # P left of N in the image
    view.chosen = Candidate(kp, np.array([200.0, 90, 120, 180]), 0.9, "detector")
    left = nominal_node(centre, view)
    assert np.allclose(left["P"] - left["N"], -d)


def test_square_on_yaw_turns_the_camera_until_the_peduncle_lies_across_the_image():
    from harvest.cycle import View, square_on_yaw
    from harvest_core.transforms import Transform

    # camera looking along B's +y (image right = +x, image down = -z)
    X_B_C = Transform(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), [0.0, -0.5, 0.3])

    def view(ped_dir):
        N = np.array([0.0, 0.0, 0.3])
        v = View("V1", np.zeros(6), Transform.identity(), X_B_C, None)
        v.points_B = {"N": N, "P": N + 0.04 * np.asarray(ped_dir, float), "U": N + [0, 0, 0.06], "D": N - [0, 0, 0.06]}
        return v

    a = np.radians(50.0)  # horizontal peduncle, 50 deg out of the image plane (towards the camera)
    yaw = square_on_yaw(view([np.cos(a), -np.sin(a), 0.0]), 40.0)
    assert yaw is not None and abs(abs(yaw) - 45.0) < 1e-9  # the largest turn allowed; 5 deg out of plane after it
    c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
    z = np.array([-s, c, 0.0])  # the turned optical axis
    assert np.degrees(np.arcsin(abs(z @ [np.cos(a), -np.sin(a), 0.0]))) == pytest.approx(5.0, abs=1e-6)
    a = np.radians(30.0)
    assert square_on_yaw(view([np.cos(a), -np.sin(a), 0.0]), 40.0) == pytest.approx(-30.0) or \
        square_on_yaw(view([np.cos(a), -np.sin(a), 0.0]), 40.0) == pytest.approx(30.0)
    assert square_on_yaw(view([1.0, -0.05, 0.0]), 40.0) is None  # already across the image: no turn
    assert square_on_yaw(view([0.0, -1.0, 0.0]), 40.0) is None  # end-on: 45 deg does not bring it within 40


def test_another_view_is_placed_around_a_trusted_estimate_or_an_untrusted_one_moved_to_the_anchor():
    from harvest.cycle import View, placed_node
    from harvest_core.transforms import Transform

    X_B_C = Transform(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), [0.0, -0.5, 0.3])
    v = View("V2", np.zeros(6), Transform.identity(), X_B_C, None)
    N = np.array([0.0, -0.55, 0.4])  # an occluder's fit, 12 cm in front of the node
    v.points_B = {"N": N, "P": N + [0.04, 0.0, 0.0], "U": N + [0, 0, 0.05], "D": N - [0, 0, 0.05]}
    centre = np.array([0.0, -0.67, 0.3])
    moved = placed_node(v, centre)
    assert np.allclose(moved["N"], centre) and np.allclose(moved["P"] - moved["N"], [0.04, 0.0, 0.0])
    assert np.allclose(v.points_B["N"], N)  # the view's own estimate is left as it was
    v.quality_ok = True
    assert placed_node(v, centre) is v.points_B
    v.points_B = None
    assert np.allclose(placed_node(v, centre)["N"], centre)  # no estimate: a nominal node there


def _scored(score, N_B=N, ok=True):
    from harvest.cycle.keypoints import Candidate

    v = _view(ok=ok, N_B=N_B)
    v.chosen = Candidate(np.zeros((4, 2)), np.zeros(4), score, "detector")
    return v


def test_a_doubtful_trusted_estimate_is_cut_on_only_when_confirmed_or_replaced_by_a_confident_one():
    """keypoints.confirm_below_score: a trusted view scored below it leaves the search
    unconfirmed; a second doubtful view that disagrees does not confirm it, one that agrees
    does; a confident view that agrees is cut on instead, and one that disagrees replaces it.
    Without the threshold a trusted view stands, and perception.confirm_view still asks for
    agreement whatever the score."""
    low = _scored(0.6)
    search = ViewSearch(low, None, confirmed=True, confirm_below=0.85)
    assert search.best is low and not search.confirmed
    search.record(_scored(0.7, N + [0.05, 0.0, 0.0]), PC)  # doubtful too, 50 mm away
    assert search.best is low and not search.confirmed
    sure = _scored(0.95, N + [0.004, 0.0, 0.0])
    search.record(sure, PC)
    assert search.confirmed and search.best is sure

    search = ViewSearch(_scored(0.6), None, confirmed=True, confirm_below=0.85)
    elsewhere = _scored(0.95, N + [0.05, 0.0, 0.0])
    search.record(elsewhere, PC)
    assert search.confirmed and search.best is elsewhere

    untrusted = _view(ok=False)
    search = ViewSearch(untrusted, None, confirmed=True, confirm_below=0.85)
    first = _scored(0.6)
    search.record(first, PC)
    assert search.best is first and not search.confirmed
    search.record(_scored(0.7, N + [0.004, 0.0, 0.0]), PC)  # two doubtful views that agree
    assert search.confirmed and search.best is first

    assert ViewSearch(_scored(0.6), None, confirmed=True).confirmed  # no threshold: one trusted view stands
    strict = ViewSearch(_scored(0.6), None, confirmed=False, confirm_below=0.85)
    strict.record(_scored(0.95, N + [0.05, 0.0, 0.0]), PerceptionSection(confirm_view=True))
    assert not strict.confirmed  # confirm_view: agreement, whatever the score
