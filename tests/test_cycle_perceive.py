"""What one view shows (harvest.cycle.perceive and the trust rules it applies), on rendered
tubes (no simulated cell): end-on and see-through estimates are not trusted, a slanted but
depth-connected peduncle is, the depth gate, the aim check and the pick gate."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.cell import load_cell_config
from harvest.cycle import Doubt, ViewFailure


@pytest.fixture(scope="module")
def sim_config():
    return load_cell_config("sim")  # (the YAML only: its perception section)


class _Keypoints:
    """A keypoint source that reports one given node (the cycle's interface, nothing mocked below it)."""

    name, min_score = "given", 0.5

    def __init__(self, kp, box):
        self.kp, self.box = kp, box

    def find(self, frame, camera):
        from harvest.cycle import Candidate

        return [Candidate(self.kp, self.box, 1.0, "given")]


def test_a_peduncle_seen_end_on_or_a_fit_the_camera_sees_through_is_not_trusted(sim_config):
    from pose3d_scenes import make_scene, plate_over_node

    from harvest.cycle import View, perceive
    from harvest_core.transforms import Transform

    pc = sim_config[0].perception
    X_B_C = Transform(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), [0.0, 0.0, 0.0])  # image up = B's +z
    looks = []
    for scene, change in ((make_scene(alpha_up_deg=80.0, out_of_plane_deg=20.0, tilt_deg=0.0), None),
                          (make_scene(alpha_up_deg=80.0, out_of_plane_deg=78.0, tilt_deg=0.0, z=0.4), None),
                          (make_scene(alpha_up_deg=70.0, noise_rel=0.004, seed=3), "plate")):
        frame, kp, box, points = scene
        if change == "plate":
            frame = plate_over_node(frame, kp, points, edge_px=3)
        view = View("V1", np.zeros(6), Transform.identity(), X_B_C, frame)
        looks.append(perceive(view, _Keypoints(kp, box), None, pc))
    assert looks[0].quality_ok, looks[0].quality_reason
    assert not looks[1].quality_ok and Doubt.END_ON in looks[1].doubts
    # the plate over the node fools the fit: a see-through segment or a peduncle pulled out of the
    # image plane, depending on which stem half the fit keeps; either way it is not trusted
    assert not looks[2].quality_ok and {Doubt.SEES_THROUGH, Doubt.OUT_OF_PLANE} & set(looks[2].doubts)
    if Doubt.SEES_THROUGH in looks[2].doubts:
        assert "sees through the fitted" in looks[2].quality_reason  # the sentence names the segment


def test_a_slanted_peduncle_is_trusted_when_its_depth_leaves_the_node_continuously(sim_config):
    """A peduncle 50 deg out of the image plane, seen with clean depth, is measured well: it is
    trusted up to ``slanted_peduncle_deg`` when its band is depth-connected to N, and not at all
    with that disabled; a slanted fit whose band is not connected to N (an occluder's) is not."""
    from pose3d_scenes import make_scene

    from harvest.cycle import View, peduncle_connected, perceive, plausibility
    from harvest_core.transforms import Transform

    pc = sim_config[0].perception
    X_B_C = Transform(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), [0.0, 0.0, 0.0])
    frame, kp, box, points = make_scene(alpha_up_deg=80.0, out_of_plane_deg=50.0, tilt_deg=0.0)
    looks = {}
    for name, section in (("default", pc), ("off", pc.model_copy(update={"slanted_peduncle_deg": None}))):
        view = View("V1", np.zeros(6), Transform.identity(), X_B_C, frame)
        looks[name] = perceive(view, _Keypoints(kp, box), None, section)
    assert looks["default"].quality_ok, looks["default"].quality_reason
    assert peduncle_connected(looks["default"].pose) >= pc.min_connected_share
    ped = looks["default"].pose.points_C[3] - looks["default"].pose.points_C[1]
    truth = points[3] - points[1]
    assert np.degrees(np.arccos(ped @ truth / np.linalg.norm(ped) / np.linalg.norm(truth))) < 5.0
    assert not looks["off"].quality_ok and looks["off"].doubts == (Doubt.OUT_OF_PLANE,)
    est = looks["default"].pose.points_C
    assert plausibility(est, X_B_C, pc, connected=0.9) == []
    occluder = plausibility(est, X_B_C, pc, connected=0.0)
    assert [f.doubt for f in occluder] == [Doubt.OUT_OF_PLANE] and "depth-connected to N" in occluder[0].text
    assert [f.doubt for f in plausibility(est, X_B_C, pc)] == [Doubt.OUT_OF_PLANE]  # paper: NaN
    steep = pc.model_copy(update={"slanted_peduncle_deg": 45.0})
    assert plausibility(est, X_B_C, steep, connected=1.0)  # beyond the slant limit


def test_depth_gate_drops_another_row_s_node_and_keeps_one_without_depth():
    from harvest.cycle import Candidate, choose, depth_gate
    from harvest_core.camera import CameraIntrinsics
    from harvest_core.frame import RGBDFrame

    intr = CameraIntrinsics.l515_color_1280x720().scaled(0.5)
    depth = np.full((intr.height, intr.width), 0.5, np.float32)
    depth[:, 320:] = 1.1  # the right part of the image sees a row 0.6 m behind
    depth[:, 600:] = 0.0  # and the far right has no depth
    frame = RGBDFrame(np.zeros((intr.height, intr.width, 3), np.uint8), depth, intr)

    def cand(u, score):
        kp = np.array([[u, 140.0], [u, 180.0], [u, 220.0], [u + 30, 180.0]])
        return Candidate(kp, np.array([u - 10, 130, 50, 100.0]), score, "detector")

    near, behind, blind = cand(300, 0.6), cand(330, 0.99), cand(620, 0.7)
    kept = depth_gate([near, behind, blind], frame, 0.3, 0.7)
    assert [id(c) for c in kept] == [id(near), id(blind)]
    # without the gate the confident node of the row behind, nearer the centre, would be chosen
    assert choose([near, behind], (320, 180), 0.5) is behind
    assert choose(kept[:1], (320, 180), 0.5) is near
    assert depth_gate([behind], frame, 0.8, 1.2)[0] is behind


def test_the_aim_check_measures_from_where_the_scan_aimed_not_from_the_last_estimate(sim_config):
    """A second view is aimed at the first view's estimate; if that estimate was a wrong
    node, the next one must still be judged against the scan's aim point (the row map), or
    the views could walk away from the node one estimate at a time."""
    from pose3d_scenes import make_scene

    from harvest.cycle import View, perceive
    from harvest_core.transforms import Transform

    pc = sim_config[0].perception.model_copy(update={"max_pick_offset_mm": None})  # the aim check alone
    X_B_C = Transform(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), [0.0, 0.0, 0.0])
    frame, kp, box, _points = make_scene(alpha_up_deg=80.0, out_of_plane_deg=20.0, tilt_deg=0.0)

    def look(**kw):
        return perceive(View("V1", np.zeros(6), Transform.identity(), X_B_C, frame), _Keypoints(kp, box), None, pc, **kw)

    first = look()
    assert first.quality_ok, first.quality_reason
    N_B = first.points_B["N"]
    assert look(expect_B=N_B).quality_ok  # aimed at its own estimate: nothing to say
    far = N_B + np.array([0.0, 0.0, 1e-3 * (pc.max_aim_offset_mm + 50.0)])
    drifted = look(expect_B=N_B, origin_B=far)
    assert not drifted.quality_ok and drifted.doubts == (Doubt.FAR_FROM_AIM,)
    assert look(expect_B=far, origin_B=N_B).quality_ok


def test_a_detection_away_from_where_the_camera_was_aimed_is_not_chosen(sim_config):
    """A view aimed at a node chooses a detection near it or none: a neighbour on the same
    plant (150-250 mm away) is never chosen in its place (perception.max_pick_offset_mm)."""
    from pose3d_scenes import make_scene

    from harvest.cycle import View, perceive
    from harvest_core.transforms import Transform

    pc = sim_config[0].perception
    assert pc.max_pick_offset_mm is not None
    X_B_C = Transform(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), [0.0, 0.0, 0.0])
    frame, kp, box, _points = make_scene(alpha_up_deg=80.0, out_of_plane_deg=20.0, tilt_deg=0.0)

    def look(expect_B):
        return perceive(View("V1", np.zeros(6), Transform.identity(), X_B_C, frame), _Keypoints(kp, box), None, pc,
                        expect_B=expect_B)

    N_B = look(None).points_B["N"]
    side = np.array([1.0, 0.0, 0.0])  # across the image (camera +X)
    near = look(N_B + side * 1e-3 * (pc.max_pick_offset_mm - 30.0))
    assert near.chosen is not None and near.points_B is not None
    away = look(N_B + side * 1e-3 * (pc.max_pick_offset_mm + 30.0))
    assert away.chosen is None and away.points_B is None and away.failure == ViewFailure.NO_NODE_NEAR_AIM
    assert f"no node within {pc.max_pick_offset_mm:.0f} mm of where the camera was aimed" in away.quality_reason
