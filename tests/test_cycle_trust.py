"""The trust rules (harvest.cycle.trust) and the view's failure codes (harvest.cycle.perceive),
on rendered tubes (no simulated cell)."""

from __future__ import annotations

import numpy as np
import pytest
from pose3d_scenes import make_scene

from harvest.cell import PerceptionSection
from harvest.cycle.keypoints import Candidate
from harvest.cycle.outcomes import ViewFailure
from harvest.cycle.perceive import perceive
from harvest.cycle.records import View
from harvest.cycle.trust import Doubt, Finding, TrustVerdict, judge, plausibility, views_agree
from harvest_core.transforms import Transform

PC = PerceptionSection()
X_B_C = Transform(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), [0.0, 0.0, 0.0])  # image up = +z


class _Given:
    """A keypoint source that reports the given detections (the cycle's interface)."""

    name = "given"

    def __init__(self, *candidates, min_score=0.5):
        self.candidates, self.min_score = list(candidates), min_score

    def find(self, frame, camera):
        return self.candidates


def _node_C(out_of_plane_deg=0.0, length_m=0.04, tilt_deg=0.0):
    """U, N, D, P [m] in C: stem along the image's up (tilted toward the camera), peduncle to the right."""
    t, o = np.radians(tilt_deg), np.radians(out_of_plane_deg)
    N = np.array([0.0, 0.0, 0.6])
    up = np.array([0.0, -np.cos(t), -np.sin(t)])
    ped = np.array([np.cos(o), 0.0, -np.sin(o)]) * length_m
    return np.stack([N + 0.05 * up, N, N - 0.05 * up, N + ped])


def test_plausibility_names_each_doubt_with_its_code():
    assert plausibility(_node_C(), X_B_C, PC) == []
    codes = [f.doubt for f in plausibility(_node_C(out_of_plane_deg=70.0, length_m=0.12, tilt_deg=50.0), X_B_C, PC)]
    assert codes == [Doubt.LONG_PEDUNCLE, Doubt.OUT_OF_PLANE, Doubt.STEM_TILT]
    # slanted but depth-connected to N (improved method): trusted up to slanted_peduncle_deg
    assert plausibility(_node_C(out_of_plane_deg=50.0), X_B_C, PC, connected=0.9) == []
    weak = plausibility(_node_C(out_of_plane_deg=50.0), X_B_C, PC, connected=0.1)
    assert [f.doubt for f in weak] == [Doubt.OUT_OF_PLANE] and "depth-connected" in weak[0].text


def test_a_verdict_is_codes_for_code_and_sentences_for_people():
    assert TrustVerdict().ok and TrustVerdict().text == "ok" and TrustVerdict().doubts == ()
    v = TrustVerdict((Finding(Doubt.END_ON, "a"), Finding(Doubt.FEW_POINTS, "b")))
    assert not v.ok and v.doubts == (Doubt.END_ON, Doubt.FEW_POINTS) and v.text == "a; b"


def _view(frame):
    return View("V1", np.zeros(6), Transform.identity(), X_B_C, frame)


def test_judge_trusts_a_clean_view_and_doubts_a_weak_detection_and_a_far_aim():
    frame, kp, box, _ = make_scene(alpha_up_deg=80.0, out_of_plane_deg=20.0, tilt_deg=0.0)
    view = perceive(_view(frame), _Given(Candidate(kp, box, 0.9, "given")), None, PC)
    assert view.quality_ok and view.doubts == () and view.failure is None and view.quality_reason == "ok"
    verdict = judge(view, 0.95, PC, anchor_B=view.points_B["N"] + [0.0, 0.0, 0.35])
    assert verdict.doubts == (Doubt.LOW_CONFIDENCE, Doubt.FAR_FROM_AIM)
    assert verdict.text.startswith("confidence 0.90 < 0.95; N is 350 mm from where the camera was aimed")


def test_a_view_without_an_estimate_carries_the_failure_code():
    frame, kp, box, _ = make_scene(alpha_up_deg=80.0, out_of_plane_deg=20.0, tilt_deg=0.0)
    node = Candidate(kp, box, 0.9, "given")
    empty = perceive(_view(frame), _Given(), None, PC)
    assert empty.failure == ViewFailure.NO_NODE and empty.points_B is None
    N_B = perceive(_view(frame), _Given(node), None, PC).points_B["N"]
    aimed_aside = N_B + [1e-3 * (PC.max_pick_offset_mm + 30.0), 0.0, 0.0]  # across the image, beyond the pick gate
    away = perceive(_view(frame), _Given(node), None, PC, expect_B=aimed_aside)
    assert away.failure == ViewFailure.NO_NODE_NEAR_AIM and away.points_B is None
    blind = type(frame)(frame.color, np.zeros_like(frame.depth_m), frame.intrinsics)
    assert perceive(_view(blind), _Given(node), None, PC).failure == ViewFailure.NO_DEPTH
    outside = kp.copy()
    outside[0] = [-40.0, -40.0]  # U outside the image: the 3D stage refuses the keypoints
    lifted = perceive(_view(frame), _Given(Candidate(outside, box, 0.9, "given")), None, PC)
    assert lifted.failure == ViewFailure.LIFT_FAILED and lifted.error.startswith("3D stage failed")


@pytest.mark.parametrize("dn_mm, angle_deg, agree", [(5.0, 10.0, True), (20.0, 0.0, False), (0.0, 40.0, False)])
def test_two_views_agree_within_the_confirm_tolerances(dn_mm, angle_deg, agree):
    def est(shift_mm, angle):
        N = np.array([0.0, -0.6, 0.3]) + [shift_mm * 1e-3, 0.0, 0.0]
        a = np.radians(angle)
        return type("V", (), {"points_B": {"N": N, "P": N + 0.04 * np.array([np.cos(a), 0.0, np.sin(a)])}})()

    assert views_agree(est(0.0, 0.0), est(dn_mm, angle_deg), PC) is agree
