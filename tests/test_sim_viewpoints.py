"""Camera poses V1..V5 and random: they look at N from the stated directions."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.sim.plant import angle_deg
from harvest.sim.scene import Greenhouse
from harvest.sim.scene_config import SceneConfig
from harvest.sim.viewpoints import camera_pose_for, canonical_direction
from harvest_core.errors import InputError
from harvest_core.transforms import look_at


@pytest.fixture(scope="module")
def nodes():
    gh = Greenhouse.generate(3, SceneConfig(plants_in_row=3, background_rows_m=[]))
    return [n for n in gh.nodes if n.row == 0][:6]


def _dir(X, node):
    v = X.translation - node.N
    return v / np.linalg.norm(v)


def test_every_view_looks_at_n_from_its_distance(nodes):
    rng = np.random.default_rng(0)
    for node in nodes:
        for vp in ("V1", "V2", "V3", "V4", "V5", "random"):
            X = camera_pose_for(node, vp, None, rng)
            d = np.linalg.norm(X.translation - node.N)
            assert 0.5 <= d <= 0.8
            z_axis = X.rotation[:, 2]
            assert angle_deg(z_axis, node.N - X.translation) < 1e-6  # optical axis through N
            # roll jitter is small: the camera's x axis stays near horizontal
            x_axis = X.rotation[:, 0]
            horiz = np.array([x_axis[0], x_axis[1], 0.0])
            assert angle_deg(x_axis, horiz) <= 8.0 + 1e-6


def test_v1_is_perpendicular_to_stem_and_peduncle_on_the_aisle_side(nodes):
    for node in nodes:
        X = camera_pose_for(node, "V1", 0.65, np.random.default_rng(1))
        v = _dir(X, node)
        assert abs(angle_deg(v, node.stem_dir) - 90.0) < 1e-6
        assert abs(angle_deg(v, node.branch_dir) - 90.0) < 1e-6
        assert v @ node.aisle_dir > 0
        assert np.allclose(v, canonical_direction(node))


def test_offset_views_rotate_up_down_left_right(nodes):
    rng = np.random.default_rng(2)
    for node in nodes:
        v1 = canonical_direction(node)
        X1 = camera_pose_for(node, "V1", 0.65, rng, roll_deg=0.0)
        for vp in ("V2", "V3", "V4", "V5"):
            X = camera_pose_for(node, vp, 0.65, rng)
            v = _dir(X, node)
            assert 45.0 - 1e-6 <= angle_deg(v, v1) <= 75.0 + 1e-6
            # where the camera moved, seen in the V1 camera frame (x right, y down)
            p = X1.inverse().apply(X.translation)
            if vp == "V2":
                assert p[1] < -0.3 and X.translation[2] > node.N[2] + 0.3
            elif vp == "V3":
                assert p[1] > 0.3 and X.translation[2] < node.N[2] - 0.3
            elif vp == "V4":
                assert p[0] < -0.3 and abs(p[1]) < 0.05
            else:
                assert p[0] > 0.3 and abs(p[1]) < 0.05
        X = camera_pose_for(node, "V4", 0.65, rng, offset_deg=60.0)
        assert angle_deg(_dir(X, node), v1) == pytest.approx(60.0, abs=1e-6)


def test_random_views_stay_within_the_cap(nodes):
    rng = np.random.default_rng(3)
    angles = [angle_deg(_dir(camera_pose_for(n, "random", None, rng), n), canonical_direction(n))
              for n in nodes for _ in range(20)]
    assert max(angles) <= 75.0 + 1e-6 and min(angles) < 30.0 and max(angles) > 50.0


def test_bad_viewpoint_and_distance(nodes):
    with pytest.raises(InputError, match="unknown viewpoint"):
        camera_pose_for(nodes[0], "V9", 0.6, np.random.default_rng(0))
    with pytest.raises(InputError, match="positive"):
        camera_pose_for(nodes[0], "V1", -1.0, np.random.default_rng(0))


def test_look_at_optical_convention():
    X = look_at([0.0, -1.0, 0.0], [0.0, 0.0, 0.0])
    assert np.allclose(X.rotation[:, 2], [0, 1, 0])  # +Z forward
    assert np.allclose(X.rotation[:, 0], [1, 0, 0])  # +X right
    assert np.allclose(X.rotation[:, 1], [0, 0, -1])  # +Y down
