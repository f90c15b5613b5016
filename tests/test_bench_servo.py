"""bench servo streams the same samples through URRTDEArm, IsolatedURArm (the cells' path) and
the SimulatedArm baseline to a loopback emulator in its own process."""

from __future__ import annotations

import json

from harvest.cli import main


def test_bench_servo_streams_through_both_client_paths(tmp_path, capsys):
    out = tmp_path / "servo.json"
    assert main(["bench", "servo", "--duration", "1", "--no-rt", "--host", "127.0.0.61", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())["figures"]
    for path in ("urrtde", "urrtde_isolated", "baseline_simulated"):
        f = figures[path]
        assert f["cycles"] == 500  # 1 s at 500 Hz, every sample sent
        assert f["final_error_mrad"] < 5.0  # the arm arrived at the last sample
    assert figures["urrtde_isolated"]["emulator_overruns"] >= 0
    criteria = json.loads(out.read_text())["criteria"]
    assert {"<= 0.5 % missed 2 ms deadlines through URRTDEArm",
            "<= 0.5 % missed 2 ms deadlines through IsolatedURArm"} <= set(criteria)
    assert "IsolatedURArm -> emulator" in capsys.readouterr().out
