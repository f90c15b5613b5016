"""Synthetic greenhouse: determinism, exact truth, depth, occlusion, and the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.sim import geometry as geom
from harvest.sim.plant import angle_deg
from harvest.sim.scene import Greenhouse
from harvest.sim.scene_config import SceneConfig
from harvest.sim.viewpoints import camera_pose_for
from harvest_core.camera import CameraIntrinsics

SMALL = SceneConfig(plants_in_row=3, background_plants_per_row=4)
INTR = CameraIntrinsics.l515_color_1280x720().scaled(0.5)


@pytest.fixture(scope="module")
def gh() -> Greenhouse:
    return Greenhouse.generate(7, SMALL)


def _front_nodes(gh):
    return [n for n in gh.nodes if n.row == 0]


def _target_view(gh, node, viewpoint="V1", noise="ideal", seed=0, distance=0.6, **kw):
    rng = np.random.default_rng(seed)
    X = camera_pose_for(node, viewpoint, distance, rng)
    frame, anns, out = gh.render_full(X, INTR, noise, rng, viewpoint=viewpoint, target_node_id=node.node_id, **kw)
    target = [a for a in anns if a.extra["is_target"]]
    return X, frame, anns, out, (target[0] if target else None)


def test_generation_is_deterministic_and_seed_dependent():
    a, b, c = Greenhouse.generate(11, SMALL), Greenhouse.generate(11, SMALL), Greenhouse.generate(12, SMALL)
    assert len(a.nodes) == len(b.nodes) > 0
    for na, nb in zip(a.nodes, b.nodes):
        assert np.array_equal(na.N, nb.N) and np.array_equal(na.P, nb.P)
    assert not np.allclose(a.nodes[0].N, c.nodes[0].N)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)


def test_render_is_deterministic_for_an_rng_seed(gh):
    node = _front_nodes(gh)[1]
    X = camera_pose_for(node, "V2", 0.6, np.random.default_rng(1))
    f1, a1 = gh.render(X, INTR, "l515", np.random.default_rng(5))
    f2, a2 = gh.render(X, INTR, "l515", np.random.default_rng(5))
    f3, _ = gh.render(X, INTR, "l515", np.random.default_rng(6))
    assert np.array_equal(f1.color, f2.color) and np.array_equal(f1.depth_m, f2.depth_m)
    assert not np.array_equal(f1.color, f3.color) and not np.array_equal(f1.depth_m, f3.depth_m)
    assert [a.keypoints_px.tolist() for a in a1] == [a.keypoints_px.tolist() for a in a2]
    assert f1.depth_m.dtype == np.float32 and f1.color.dtype == np.uint8
    assert f1.X_W_C is X


def test_plant_ranges_follow_the_config(gh):
    for n in gh.nodes:
        assert 0.009 * 0.85 <= 2 * n.stem_radius_m <= 0.014 * 1.1
        assert 0.006 <= 2 * n.peduncle_radius_m <= 0.008
        assert 5 <= n.n_fruits <= 10
        assert np.all((n.fruit_radii >= 0.02 * 0.85 * 0.85) & (n.fruit_radii <= 0.035 * 1.1))
        # P lies on the peduncle, which leaves the stem at alpha_up from the stem tangent
        assert 39.0 <= angle_deg(n.branch_dir, n.stem_dir) <= 151.0
        assert np.isclose(np.linalg.norm(n.P - n.N - n.peduncle_length_m * n.branch_dir), 0.0, atol=1e-9)
    assert len(gh.distractors) > 0


@pytest.mark.parametrize("ud_mode", ["image80", "fixed3d"])
def test_truth_projects_onto_keypoints_and_angles_match(gh, ud_mode):
    checked = 0
    for i, node in enumerate(_front_nodes(gh)[:4]):
        for vp in ("V1", "V3", "random"):
            X, frame, anns, _, _ = _target_view(gh, node, vp, seed=i, ud_mode=ud_mode)
            X_C_W = X.inverse()
            for a in anns:
                n = gh.node(a.extra["node_id"])
                k3 = a.keypoints_3d_C
                # 2D keypoints are the projections of the 3D truth (sub-pixel: here to 1e-6 px)
                assert np.abs(INTR.project(k3) - a.keypoints_px).max() < 1e-6
                # N and P are the generator's points; U and D lie on the stem axis
                assert np.allclose(k3[1], X_C_W.apply(n.N), atol=1e-9)
                assert np.allclose(k3[3], X_C_W.apply(n.P), atol=1e-9)
                axis_C = X_C_W.apply(n.stem.point_at(np.linspace(0, n.stem.length, 20000)))
                for k in (0, 2):
                    assert np.linalg.norm(axis_C - k3[k], axis=1).min() < 2e-4
                assert k3[0] @ X_C_W.apply_vector(n.stem_dir) > k3[2] @ X_C_W.apply_vector(n.stem_dir)
                if ud_mode == "image80" and a.extra["ud_reached"]:
                    d = np.linalg.norm(a.keypoints_px[[0, 2]] - a.keypoints_px[1], axis=1)
                    assert np.allclose(d, 80.0, atol=1e-3)
                if ud_mode == "fixed3d":
                    assert np.allclose(k3[[0, 2]], X_C_W.apply(np.array(n.ud_fixed(0.03))), atol=1e-9)
                assert np.allclose(a.extra["stem_dir_C"], X_C_W.apply_vector(n.stem_dir))
                ped = np.asarray(a.extra["peduncle_dir_C"])
                assert np.allclose(ped, (k3[3] - k3[1]) / np.linalg.norm(k3[3] - k3[1]), atol=1e-9)
                up = angle_deg(k3[3] - k3[1], k3[0] - k3[1])
                down = angle_deg(k3[3] - k3[1], k3[2] - k3[1])
                assert a.extra["alpha_up_deg"] == pytest.approx(up, abs=1e-9)
                assert a.extra["alpha_down_deg"] == pytest.approx(down, abs=1e-9)
                # the box contains the keypoints
                x, y, w, h = a.bbox_xywh
                inside = a.visibility > 0
                kp = a.keypoints_px[inside]
                # (to half a pixel: a keypoint in the first pixel row can sit at y = -0.3 while boxes start at 0)
                assert np.all((kp[:, 0] >= x - 0.5) & (kp[:, 0] <= x + w + 0.5) & (kp[:, 1] >= y - 0.5)
                              & (kp[:, 1] <= y + h + 0.5))
                checked += 1
    assert checked >= 8


def test_ideal_depth_is_camera_z_of_the_first_surface(gh):
    found = False
    for i, node in enumerate(_front_nodes(gh)):
        X, frame, anns, out, t = _target_view(gh, node, "V1", seed=i)
        if t is None or t.visibility[1] != 2:
            continue
        u, v = np.rint(t.keypoints_px[1]).astype(int)
        if out.label[v, u] not in (geom.STEM, geom.PEDUNCLE):  # e.g. the support twine in front
            continue
        z = float(frame.depth_m[v, u])
        # an independent ray through that pixel centre, normalised: t_hit * ray_z == depth
        ray_C = INTR.ray_directions()[v, u]
        unit_C = ray_C / np.linalg.norm(ray_C)
        hit = gh.mesh.cast(X.translation[None].astype(np.float32), X.apply_vector(unit_C)[None].astype(np.float32))
        assert z == pytest.approx(float(hit["t_hit"][0]) * unit_C[2], abs=1e-5)
        # the visible surface at N is the stem (or its peduncle) within one stem radius of N's depth
        assert abs(z - t.keypoints_3d_C[1, 2]) <= node.stem_radius_m + 1e-3
        found = True
        break
    assert found, "no front-row node with N visible in V1"
    # every valid pixel deprojects onto a surface (Z, not range); plant parts only, as open3d's
    # closest-point query is imprecise (~1 mm) on the 14 m floor triangles
    plant = (out.label >= geom.STEM) & (out.label <= geom.LEAFLET)
    pts, uv = INTR.depth_to_points(frame.depth_m, plant)
    sel = np.random.default_rng(0).choice(len(pts), 200, replace=False)
    d = [gh.mesh.distance_to(X.apply(p)) for p in pts[sel]]
    assert np.max(d) < 2e-4


def test_sphere_in_front_occludes_keypoints():
    gh = Greenhouse.generate(7, SMALL)
    for i, node in enumerate(_front_nodes(gh)):
        X, _, _, _, t = _target_view(gh, node, "V1", seed=i)
        if t is not None and t.visibility[1] == 2:
            break
    else:
        pytest.fail("no node with N visible")
    cam = X.translation
    gh.add_sphere(cam + 0.3 * (node.N - cam), 0.02)
    rng = np.random.default_rng(0)
    _, anns = gh.render(X, INTR, "ideal", rng, target_node_id=node.node_id)
    t2 = [a for a in anns if a.extra["is_target"]][0]
    assert t2.visibility[1] == 1
    assert np.allclose(t2.keypoints_px, t.keypoints_px)


def test_cli_writes_a_readable_dataset_and_refuses_a_non_empty_folder(tmp_path, capsys):
    from harvest.cli import main
    from perception.dataset import Dataset

    out = tmp_path / "ds"
    assert main(["synth", "--out", str(out), "--frames", "2", "--seed", "3", "--no-progress",
                 "--viewpoints", "V1,V4", "--preview", "1"]) == 0
    ds = Dataset.open(out)
    assert (out / "preview" / "000000.png").is_file() and not (out / "preview" / "000001.png").exists()
    assert len(ds) == 2 and ds.num_nodes >= 1
    frame = ds[0].load_frame()
    assert frame.color.shape == (720, 1280, 3) and frame.X_W_C is not None
    assert ds[0].extra["viewpoint"] == "V1" and ds[1].extra["viewpoint"] == "V4"
    assert {"noise", "seed", "distractor_only"} <= set(ds[0].extra)
    node = next(n for s in ds for n in s.nodes)
    assert node.keypoints_3d_C is not None and "alpha_up_deg" in node.extra
    capsys.readouterr()
    assert main(["synth", "--out", str(out), "--frames", "1", "--no-progress"]) == 2
    assert "not empty" in capsys.readouterr().err
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("not a dataset")
    assert main(["synth", "--out", str(other), "--frames", "1", "--no-progress", "--overwrite"]) == 2
    assert "not a dataset folder" in capsys.readouterr().err and (other / "keep.txt").exists()
    assert main(["synth", "--out", str(out), "--frames", "1", "--no-progress", "--overwrite", "--seed", "4"]) == 0
    assert len(Dataset.open(out)) == 1


def test_scene_configs_load_and_match_the_defaults():
    from harvest.sim.scene_config import load_scene_config
    from harvest_core.errors import ConfigError

    assert load_scene_config("default") == SceneConfig()
    sparse = load_scene_config("sparse")
    gh = Greenhouse.generate(1, sparse)
    assert {p.row for p in gh.plants} == {0} and len(gh.plants) == 4
    with pytest.raises(ConfigError):
        load_scene_config("no-such-scene")


def test_dataset_is_deterministic_for_a_seed(tmp_path):
    from harvest.sim.synth_dataset import render_dataset

    small = CameraIntrinsics.l515_color_1280x720().scaled(0.25)
    kw = dict(frames=2, noise="l515", config=SMALL, intrinsics=small, progress=False, distractor_share=0.34)
    a, b, c = (render_dataset(tmp_path / name, seed=s, **kw) for name, s in (("a", 4), ("b", 4), ("c", 5)))
    assert a["frames"] == 2
    for sub in ("annotations.json", "color/000001.png", "depth/000001.png", "camera/000001.json"):
        assert (tmp_path / "a" / sub).read_bytes() == (tmp_path / "b" / sub).read_bytes()
    assert (tmp_path / "a" / "depth/000000.png").read_bytes() != (tmp_path / "c" / "depth/000000.png").read_bytes()


def test_unknown_config_key_is_an_error(tmp_path):
    from harvest.sim.scene_config import load_scene_config
    from harvest_core.errors import ConfigError

    bad = tmp_path / "bad.yaml"
    bad.write_text("plants_in_rwo: 3\n")
    with pytest.raises(ConfigError, match="plants_in_rwo"):
        load_scene_config(bad)


def test_leaf_aimed_frames_can_be_distractor_only(tmp_path):
    from harvest.sim.synth_dataset import render_dataset
    from perception.dataset import Dataset

    small = CameraIntrinsics.l515_color_1280x720().scaled(0.25)
    summary = render_dataset(tmp_path / "d", 3, 1, noise="ideal", config=SMALL, intrinsics=small,
                             distractor_share=1.0, progress=False)
    ds = Dataset.open(tmp_path / "d")
    assert all(s.extra["target_kind"] == "leaf" for s in ds)
    assert summary["distractor_only_frames"] >= 1
    for s in ds:
        assert s.extra["distractor_only"] == (len(s.nodes) == 0)


def test_non_target_nodes_get_a_classified_viewpoint(gh):
    node = _front_nodes(gh)[1]
    _, _, anns, _, t = _target_view(gh, node, "V4", seed=3)
    assert t is not None and t.viewpoint == "V4" and t.extra["viewpoint_source"] == "requested"
    others = [a for a in anns if not a.extra["is_target"]]
    assert all(a.viewpoint in ("V1", "V2", "V3", "V4", "V5") and a.extra["viewpoint_source"] == "classified"
               for a in others)


def test_leaf_nodes_in_view_are_listed_with_their_pixels(gh):
    leaf = next(lf for lf in gh.distractors if lf.row == 0 and lf.has_leaflets)
    X = camera_pose_for(leaf, "V1", 0.6, np.random.default_rng(0))
    found = gh.leaf_nodes_in_view(X, INTR)
    me = [f for f in found if f["node_id"] == leaf.node_id]
    assert len(me) == 1
    assert np.allclose(me[0]["N_px"], INTR.project(X.inverse().apply(leaf.N)))
    assert me[0]["visibility"] in (1, 2)


def test_datasets_label_what_can_be_seen_in_every_row(tmp_path):
    from harvest.sim.synth_dataset import labelled, render_dataset
    from perception.dataset import Dataset

    small = CameraIntrinsics.l515_color_1280x720().scaled(0.25)
    render_dataset(tmp_path / "d", 4, 2, noise="ideal", config=SMALL, intrinsics=small, distractor_share=0.0,
                   progress=False)
    ds = Dataset.open(tmp_path / "d")
    nodes = [n for s in ds for n in s.nodes]
    # a node is labelled when N or two keypoints are visible; hidden ones are left out
    assert nodes and all(n.visibility[1] == 2 or (np.asarray(n.visibility) == 2).sum() >= 2 for n in nodes)
    # every frame is aimed at a harvest-row node the camera can see
    for s in ds:
        targets = [n for n in s.nodes if n.extra["is_target"]]
        assert len(targets) == 1 and targets[0].extra["row"] == 0
    # background rows are labelled too (a node there looks like one of the harvest row)
    assert any(n.extra["row"] > 0 for n in nodes)
    hidden = type("A", (), {"visibility": np.array([1, 1, 2, 1])})()
    assert not labelled(hidden, 2) and labelled(hidden, 1) and labelled(hidden, 0)
    assert labelled(type("A", (), {"visibility": np.array([1, 2, 1, 1])})(), 4)  # N visible
