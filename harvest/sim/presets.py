"""Plant presets (``configs/sim/*.yaml``) and the alpha_up bands the benchmarks report by.

A preset is a scene config: ``default`` (the built-in ranges), ``stress`` (the same scenes,
named for what they are: alpha_up uniform over 40-150 deg) and ``paper`` (plants anchored in
the measurements of Ci et al.; the README's "Plant presets" table gives each value's source).
Benchmarks that render the synthetic greenhouse take ``--preset NAME`` and name it in their
tables and JSON, and report their figures per band of the true alpha_up, so that a figure
measured on one plant distribution can be re-weighted to another.
"""

from __future__ import annotations

import numpy as np

ALPHA_UP_BANDS_DEG: tuple[tuple[float, float], ...] = ((40.0, 60.0), (60.0, 80.0), (80.0, 100.0),
                                                       (100.0, 120.0), (120.0, 150.0))
"""Bands of the true alpha_up [deg]: [low, high), the last one closed."""


def band_label(band: tuple[float, float]) -> str:
    return f"{band[0]:.0f}-{band[1]:.0f}"


BAND_LABELS: tuple[str, ...] = tuple(band_label(b) for b in ALPHA_UP_BANDS_DEG)


def alpha_up_band(alpha_up_deg: float) -> str:
    """The band label of an alpha_up [deg]; ``<40`` or ``>150`` outside them (the truth of a
    node is measured on its centrelines, so a drawn 40 deg can read 39.8)."""
    a = float(alpha_up_deg)
    if not np.isfinite(a):
        return "-"
    for lo, hi in ALPHA_UP_BANDS_DEG:
        if lo <= a < hi or (hi == ALPHA_UP_BANDS_DEG[-1][1] and a == hi):
            return band_label((lo, hi))
    return f"<{ALPHA_UP_BANDS_DEG[0][0]:.0f}" if a < ALPHA_UP_BANDS_DEG[0][0] else f">{ALPHA_UP_BANDS_DEG[-1][1]:.0f}"


def band_order(labels) -> list[str]:
    """The labels present, in band order (out-of-band labels first and last)."""
    present = set(labels)
    lo = [b for b in present if b.startswith("<")]
    hi = [b for b in present if b.startswith(">")]
    return sorted(lo) + [b for b in BAND_LABELS if b in present] + sorted(hi)


def harmonic_mean(values) -> float:
    """1 / mean(1 / x): what a paper's MAE / MRE pair gives when errors do not depend on x."""
    v = np.asarray(values, float)
    return float(1.0 / np.mean(1.0 / v)) if len(v) else float("nan")


def load_preset(name: str | None):
    """``(name, SceneConfig)`` of a preset name or YAML path (None: ``default``)."""
    from harvest.sim.scene_config import load_scene_config

    name = name or "default"
    return name, load_scene_config(name)


def add_preset_argument(p, default: str | None = "default", what: str = "the synthetic greenhouse") -> None:
    p.add_argument("--preset", default=default, metavar="NAME",
                   help=f"plant preset of {what}: default, stress (= default's scenes) or paper, from "
                        "configs/sim/, or a YAML path" + (" (default: %(default)s)" if default else ""))
