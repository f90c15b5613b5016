"""Plant presets: the existing scenes are unchanged, the paper preset has the paper's angles,
the same seed and preset give the same scene, and the benchmarks report per preset and band."""

from __future__ import annotations

import argparse
import hashlib

import numpy as np
import pytest

from harvest.sim.plant import angle_deg
from harvest.sim.presets import BAND_LABELS, alpha_up_band, band_order, harmonic_mean, load_preset
from harvest.sim.scene import Greenhouse
from harvest.sim.scene_config import SceneConfig, load_scene_config
from harvest_core.errors import ConfigError

# Hashes of the generated geometry, computed BEFORE the presets were added (issue 23), so
# that the default scenes (every earlier benchmark's) are known to be the same seed for seed.
BEFORE = {
    "small seed 7": "aebbcc8e1caf516a",
    "sparse seed 3": "c0e322ededf11379",
    "default harvest row, seed 0": "ccb074ff6082117e",
}
SMALL = SceneConfig(plants_in_row=3, background_plants_per_row=4)


def params_hash(gh: Greenhouse) -> str:
    """Every node's truth, stem, fruit and leaf node, rounded to 1e-9 m."""
    h = hashlib.sha256()
    for n in gh.nodes:
        for a in (n.N, n.P, n.U, n.D, n.stem.points, n.stem.radii, n.fruit_centers, n.fruit_radii):
            h.update(np.round(np.asarray(a, float), 9).tobytes())
        h.update(np.round([n.stem_radius_m, n.peduncle_radius_m, n.ripeness, n.n_fruits], 9).tobytes())
    for lf in gh.distractors:
        for a in (lf.N, lf.P):
            h.update(np.round(np.asarray(a, float), 9).tobytes())
    return h.hexdigest()[:16]


def _row_only(name: str) -> SceneConfig:
    return load_scene_config(name).model_copy(update={"background_rows_m": []})


def test_default_and_stress_scenes_are_the_ones_before_the_presets():
    assert params_hash(Greenhouse.generate(7, SMALL)) == BEFORE["small seed 7"]
    assert params_hash(Greenhouse.generate(3, load_scene_config("sparse"))) == BEFORE["sparse seed 3"]
    for name in ("default", "stress"):
        assert load_scene_config(name) == SceneConfig()
        assert params_hash(Greenhouse.generate(0, _row_only(name))) == BEFORE["default harvest row, seed 0"]


def test_same_seed_and_preset_give_the_same_scene():
    paper = _row_only("paper")
    a, b = Greenhouse.generate(5, paper), Greenhouse.generate(5, paper)
    assert params_hash(a) == params_hash(b)
    assert params_hash(Greenhouse.generate(6, paper)) != params_hash(a)
    assert params_hash(Greenhouse.generate(5, _row_only("default"))) != params_hash(a)


@pytest.fixture(scope="module")
def paper_nodes():
    cfg = _row_only("paper")
    return [n for seed in range(4) for n in Greenhouse.generate(seed, cfg).nodes]


def test_paper_preset_has_the_papers_angles(paper_nodes):
    up = np.array([n.alpha_up_deg for n in paper_nodes])
    down = np.array([n.alpha_down_deg for n in paper_nodes])
    assert len(up) >= 80
    # the paper's MAE / MRE pairs: harmonic means 68 (alpha_up) and 120 deg (alpha_down)
    assert harmonic_mean(up) == pytest.approx(68.0, abs=3.0)
    assert harmonic_mean(down) == pytest.approx(120.0, abs=3.0)
    assert up.min() > 39.0 and up.max() < 111.0  # the truncated normal's bounds (to the centrelines' rounding)
    # the stem bends at N by node_bend_deg (7.5-15.5, plus the stem's wobble), so the two angles
    # add up to 180 + bend
    bend = np.array([180.0 - angle_deg(n.U - n.N, n.D - n.N) for n in paper_nodes])
    assert np.all((bend > 6.0) & (bend < 17.0)) and np.mean(bend) == pytest.approx(11.5, abs=1.0)
    assert np.allclose(up + down, 180.0 + bend, atol=0.5)
    for n in paper_nodes:
        assert 7 <= n.n_fruits <= 9 and 0.006 <= 2 * n.peduncle_radius_m <= 0.008
        assert 0.055 - 1e-9 <= n.peduncle_length_m <= 0.090 + 1e-9


def test_default_preset_keeps_the_wide_uniform_range():
    nodes = [n for seed in range(3) for n in Greenhouse.generate(seed, _row_only("default")).nodes]
    up = np.array([n.alpha_up_deg for n in nodes])
    assert up.max() > 130.0 and up.min() < 55.0
    down = np.array([n.alpha_down_deg for n in nodes])
    # no bend at N: the stem's wobble curves it either way, 180 deg on average
    assert np.mean(up + down) == pytest.approx(180.0, abs=0.5)


def test_bands_and_presets():
    assert BAND_LABELS == ("40-60", "60-80", "80-100", "100-120", "120-150")
    assert alpha_up_band(40.0) == "40-60" and alpha_up_band(59.99) == "40-60" and alpha_up_band(60.0) == "60-80"
    assert alpha_up_band(150.0) == "120-150" and alpha_up_band(39.8) == "<40" and alpha_up_band(151) == ">150"
    assert band_order(["120-150", "<40", "60-80"]) == ["<40", "60-80", "120-150"]
    assert harmonic_mean([60.0, 120.0]) == pytest.approx(80.0)
    name, cfg = load_preset(None)
    assert name == "default" and cfg == SceneConfig()
    with pytest.raises(ConfigError, match="known names"):
        load_preset("no-such-preset")


@pytest.mark.parametrize("update, match", [
    ({"alpha_up_mean_deg": 30.0}, "outside alpha_up_deg"),
    ({"node_bend_deg": (0.0, 60.0)}, "node_bend_deg above 40"),
    ({"peduncle_length_mm": (80.0, 40.0)}, "peduncle_length_mm must be"),
    ({"truss_spacing_mm": (50.0, 90.0)}, "truss_spacing_mm below 100"),
])
def test_bad_plant_ranges_are_refused(update, match):
    from harvest_core.config import validate

    data = SceneConfig().model_dump() | update
    with pytest.raises(ConfigError, match=match):
        validate(SceneConfig, data, "test")


def test_bench_pose3d_names_the_preset_and_reports_per_band():
    from harvest.bench.pose3d import run

    args = argparse.Namespace(quick=False, seed=0, nodes=3, views_per_greenhouse=10, crop=240, noise=["ideal"],
                              no_plots=True, json=None, preset="paper")
    result = run(args)
    f = result.figures
    assert f["preset"] == "paper" and f["scene_config"]["alpha_up_mean_deg"] == 71.0
    bands = f["by_noise"]["ideal"]["paper"]["by_alpha_up_band"]
    assert sum(b["n"] + b["failed"] for b in bands.values()) == 3  # every node in exactly one band
    assert set(bands) <= set(BAND_LABELS) and sum(f["truth_angles"]["alpha_up_band_share"].values()) == 1.0
    assert any("per band of the true alpha_up (preset paper" in t.title for t in result.tables)


def test_bench_harvest_names_the_preset_and_reports_per_band(tmp_path):
    from harvest.bench.harvest import run

    args = argparse.Namespace(quick=True, seed=0, weights="no-such-weights", nodes=3, image_scale=0.5, config="sim",
                              json=None, log_dir=str(tmp_path), preset="paper")
    result = run(args)
    f = result.figures
    assert f["preset"] == "paper"
    rows = f["per_node"]["ground_truth"]
    assert all(r["alpha_up_band"] == alpha_up_band(r["alpha_up_deg"]) for r in rows)
    by_band = f["by_alpha_up_band"]["ground_truth"]
    assert sum(b["nodes"] for b in by_band.values()) == len(rows) == 3
    assert sum(b["reachable"] for b in by_band.values()) == f["sources"]["ground_truth"]["reachable"]
    ok = sum(round(b["cut_within_tolerance_of_nodes"] * b["nodes"]) for b in by_band.values())
    assert ok == round(f["sources"]["ground_truth"]["cut_within_tolerance_of_nodes"] * 3)
    assert any("preset paper" in t.title for t in result.tables)
    # the cell's greenhouse is the preset's: its first nodes' angles lie inside the paper's bounds
    assert all(39.0 < r["alpha_up_deg"] < 111.0 for r in rows)


def test_realism_noise_models_meet_the_published_figures():
    from harvest.bench.realism import D435_PUBLISHED_MM, _plane_stats

    rng = np.random.default_rng(0)
    assert _plane_stats("l515", 1.0, rng)["sigma_mm"] == pytest.approx(2.5, rel=0.1)
    for z, mm in D435_PUBLISHED_MM.items():
        assert _plane_stats("d435", z, rng)["sigma_mm"] == pytest.approx(mm, rel=0.15)
    bright = _plane_stats("l515", 0.65, rng)
    dark_oblique = _plane_stats("l515", 0.65, rng, albedo=0.05, cos_incidence=np.cos(np.radians(85)))
    assert dark_oblique["sigma_mm"] > 3 * bright["sigma_mm"] and dark_oblique["dropout"] > 10 * bright["dropout"]
