"""The figures of ``bench pose3d``: the error summary of a set of posed nodes (MAE, median, p90,
MRE, failed share), the MAE pair a table cell shows, and the plots of error against w and against
the viewpoint.
"""

from __future__ import annotations

import numpy as np

from harvest.bench.pose3d.cases import VIEW_ORDER, W_SWEEP


def error_summary(err_up, err_down, truth_up, truth_down, failed):
    e_up, e_dn = np.asarray(err_up, float), np.asarray(err_down, float)
    n = len(e_up)
    out = {"n": n, "failed": int(failed), "failed_share": failed / max(n + failed, 1)}
    if n:
        out.update(
            mae_up_deg=float(e_up.mean()), mae_down_deg=float(e_dn.mean()),
            mre_up_pct=float(np.mean(e_up / np.asarray(truth_up)) * 100),
            mre_down_pct=float(np.mean(e_dn / np.asarray(truth_down)) * 100),
            median_up_deg=float(np.median(e_up)), median_down_deg=float(np.median(e_dn)),
            p90_up_deg=float(np.percentile(e_up, 90)), p90_down_deg=float(np.percentile(e_dn, 90)),
        )
    return out


def mae_pair(s: dict) -> str:
    if not s.get("n"):
        return "-"
    return f"{s['mae_up_deg']:.1f}/{s['mae_down_deg']:.1f}"


def write_plots(figures: dict, noises, json_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    stem = json_path.with_suffix("")
    fig, axes = plt.subplots(1, len(noises), figsize=(4.2 * len(noises), 3.6), squeeze=False, sharey=True)
    for ax, noise in zip(axes[0], noises):
        for method, color in (("paper", "tab:red"), ("improved", "tab:blue")):
            sweep = figures["by_noise"][noise][method]["w_sweep"]
            for key, style in (("mae_up_deg", "-o"), ("mae_down_deg", "--s")):
                ys = [sweep[str(w)].get(key, np.nan) for w in W_SWEEP]
                ax.plot(W_SWEEP, ys, style, color=color, label=f"{method} {key.split('_')[1]}")
        ax.set_title(noise)
        ax.set_xlabel("w (disc radius / box diagonal)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("MAE [deg]")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path = stem.parent / f"{stem.name}_error_vs_w.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    out.append(path)

    fig, axes = plt.subplots(1, len(noises), figsize=(4.2 * len(noises), 3.6), squeeze=False, sharey=True)
    x = np.arange(len(VIEW_ORDER))
    for ax, noise in zip(axes[0], noises):
        for k, (method, color) in enumerate((("paper", "tab:red"), ("improved", "tab:blue"))):
            per_view = figures["by_noise"][noise][method]["by_viewpoint"]
            up = [per_view[v].get("mae_up_deg", np.nan) for v in VIEW_ORDER]
            dn = [per_view[v].get("mae_down_deg", np.nan) for v in VIEW_ORDER]
            ax.bar(x + (k - 0.5) * 0.4 - 0.1, up, 0.2, color=color, label=f"{method} up")
            ax.bar(x + (k - 0.5) * 0.4 + 0.1, dn, 0.2, color=color, alpha=0.5, label=f"{method} down")
        ax.set_xticks(x, VIEW_ORDER)
        ax.set_title(noise)
        ax.grid(alpha=0.3, axis="y")
    axes[0][0].set_ylabel("MAE [deg] (w = 0.03)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path = stem.parent / f"{stem.name}_error_vs_viewpoint.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    out.append(path)
    return out
