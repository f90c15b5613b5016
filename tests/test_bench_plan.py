"""``harvest bench plan`` end to end on a few synthetic nodes: the figures it writes, every sample
re-checked, and the drop moved within the crate window on the way back to the scan pose."""

from __future__ import annotations

import json

from harvest.cli import main


def test_bench_plan_writes_figures_with_no_violation_and_a_shorter_drop_with_the_window(tmp_path):
    runs = {}
    for name, window in (("window", ["100", "100", "50"]), ("fixed", ["0", "0", "0"])):
        out = tmp_path / f"{name}.json"
        assert main(["bench", "plan", "-n", "6", "--baseline-n", "1", "--drop-window-mm", *window,
                     "--json", str(out)]) == 0
        runs[name] = json.loads(out.read_text())["figures"]
    for f in runs.values():
        assert f["planned"] >= 4 and f["nodes"] == 6
        assert f["limit_violations"] == {"position": 0, "velocity": 0, "acceleration": 0}
        assert f["baseline_dense"]["collisions_found_by_dense_only"] == 0
        assert f["plan_cpu_time_ms"]["p99"] > 0
    # the same nodes (same seed): back to the scan pose, a drop in the window is nearer the way
    assert runs["window"]["segment_median_s"]["drop"] < runs["fixed"]["segment_median_s"]["drop"]
