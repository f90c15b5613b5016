"""bench servo streams the same samples through URRTDEArm, IsolatedURArm (the cells' path) and
the SimulatedArm baseline to a loopback emulator in its own process, per scheduling class.

The bench runs as users run it, in a process of its own: its URRTDEArm row is the client "in this
process", and the test process is not a clean one (hundreds of tests' threads and objects before it;
a Python thread of an earlier test holding the GIL stalled the SCHED_FIFO stream past its 20 ms
watchdog, on CI and in a soak). What it asserts of timing is what the stream guarantees on any
machine; how late the stream runs is the bench's figure."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from harvest.arm.realtime import realtime_permitted

REPO = Path(__file__).resolve().parents[1]


def test_bench_servo_streams_through_both_client_paths_in_each_scheduling_class(tmp_path):
    out = tmp_path / "servo.json"
    proc = subprocess.run([sys.executable, "-m", "harvest", "bench", "servo", "--duration", "1", "--host",
                           "127.0.0.61", "--json", str(out)], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(out.read_text())
    by_sched = report["figures"]["by_scheduling"]
    expected = {"normal"} | ({"SCHED_FIFO 20"} if realtime_permitted(20) else set())
    assert set(by_sched) == expected
    for label, r in by_sched.items():
        for path in ("urrtde", "urrtde_isolated", "baseline_simulated"):
            f = r[path]
            assert f["cycles"] == 500  # 1 s at 500 Hz, every sample sent
            assert f["final_error_mrad"] < 5.0  # the arm arrived at the last sample
        for path in ("urrtde", "urrtde_isolated"):
            # the stream raises when a cycle finds the state older than the stall timeout, so a longer
            # wait for new state can only span a late cycle of its own (its thread not running: a loaded
            # or stalled machine, which the missed-deadline figures measure, not this test): every gap is
            # within the stall timeout plus the longest time from one cycle's start to the next (soak,
            # session 16: a 29 ms gap under SCHED_FIFO beside three busy processes, where the 20 ms stall
            # itself had been asserted)
            f = r[path]
            assert 0 < f["longest_state_gap_ms"] <= r["stall_timeout_s"] * 1e3 + f["longest_cycle_interval_ms"] + 1e-6, \
                (label, path, f)
        assert r["urrtde_isolated"]["emulator_overruns"] >= 0
        assert (r["rt_priority"] is None) == (label == "normal")
        assert f"<= 0.5 % missed 2 ms deadlines through IsolatedURArm ({label})" in report["criteria"]
    text = proc.stdout
    assert "IsolatedURArm -> emulator" in text and "state gap ms" in text
