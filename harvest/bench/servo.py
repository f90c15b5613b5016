"""Stream a joint trajectory at 500 Hz with servoJ through URRTDEArm to the loopback emulator.

Two client paths: ``URRTDEArm`` in this process, and ``IsolatedURArm`` (the same client in
a child process of its own, as ``harvest run`` and ``harvest demo`` use it); both stream
the same samples to the same emulator.

The trajectory is a chain of ruckig rest-to-rest segments through random waypoints
(half the model's velocity and acceleration limits), sampled every 2 ms: 60 s of it
(``--quick``: 10 s). It is streamed with the real ``ur_rtde`` client (``initPeriod`` /
``waitPeriod`` timing) to ``harvest ur-emulator`` running in its own process, as a real
controller would be.

Figures: share of missed 2 ms deadlines (a cycle that ends more than
``--tolerance-ms`` after its deadline), worst and 99th-percentile lateness, drift (the
sum of all lateness: ``waitPeriod`` deadlines are relative, so late cycles shift the
rest of the stream), and tracking error (actual vs commanded joint
positions: raw, and after removing the servo's constant lag).

Both scheduling classes are measured in the same run, one after the other: SCHED_FIFO for the
streaming thread, the clients' receive threads and the emulator (as on a real-time control PC and
a real controller), and normal scheduling. Each uses the stall timeout and stream watchdog of its
class from :func:`harvest.arm.realtime.stream_budgets`, and reports the longest wait for a new
state package: the jitter those budgets are derived from.

Baseline, same run, same scheduling: the same samples streamed through ``SimulatedArm(realtime=True)``,
a bare Python loop that sleeps to each 2 ms deadline (no network, no client library).
Criterion: at most 0.5 % missed deadlines through URRTDEArm, in this process and isolated, in each
scheduling class measured.
"""

from __future__ import annotations

import numpy as np

from harvest.bench.common import BenchResult, Table

HELP = "servoJ streaming at 500 Hz through URRTDEArm to the emulator: missed deadlines, lateness, tracking"


def add_arguments(p) -> None:
    p.add_argument("--host", default="127.0.0.42", help="loopback address for the emulator (default 127.0.0.42)")
    p.add_argument("--duration", type=float, default=None, help="stream length [s] (default 60, quick 10)")
    p.add_argument("--rt-priority", type=int, default=20, metavar="N",
                   help="SCHED_FIFO priority for the streaming thread, the clients' receive threads and the "
                        "emulator (as on a real-time control PC and a real controller; needs root or "
                        "CAP_SYS_NICE, else normal scheduling); the baseline runs at the same priority; default 20")
    p.add_argument("--sched", choices=("both", "rt", "normal"), default="both",
                   help="scheduling classes to measure, one after the other in the same run: SCHED_FIFO and "
                        "normal (default both), or one of them")
    p.add_argument("--no-rt", action="store_true", help="normal scheduling only (the same as --sched normal)")
    p.add_argument("--tolerance-ms", type=float, default=0.2,
                   help="a cycle ending later than this past its 2 ms deadline is a miss (default 0.2)")


def make_trajectory(limits, duration_s: float, dt: float, rng: np.random.Generator, q0) -> np.ndarray:
    """Ruckig segments through random waypoints around ``q0`` until ``duration_s`` is filled."""
    from harvest.arm.trajectory import ruckig_samples

    q0 = np.asarray(q0, dtype=float)
    waypoints = [q0]
    while True:
        waypoints.append(q0 + rng.uniform(-0.6, 0.6, 6))
        samples = ruckig_samples(waypoints, limits, dt=dt, velocity_scale=0.5, acceleration_scale=0.5)
        if len(samples) * dt >= duration_s:
            return samples[: int(round(duration_s / dt))]


def _figures(report, dt: float) -> dict:
    lag = report.best_lag_cycles()
    err = report.tracking_error_rad()
    err_lag = report.tracking_error_rad(lag)
    late = report.lateness_s
    return {
        "cycles": report.n_cycles,
        "missed": report.missed_deadlines,
        "missed_share": report.missed_share,
        "missed_over_1ms": int(np.count_nonzero(late > 1e-3)),
        "missed_over_2ms": int(np.count_nonzero(late > 2e-3)),
        "worst_lateness_ms": float(late.max()) * 1e3,
        "p99_lateness_ms": float(np.percentile(late, 99)) * 1e3,
        "drift_ms": float(late.sum()) * 1e3,  # how far the schedule slipped: waitPeriod is relative
        "tracking_max_mrad": float(err.max()) * 1e3,
        "tracking_rms_mrad": float(np.sqrt(np.mean(err**2))) * 1e3,
        "lag_ms": lag * dt * 1e3,
        "tracking_max_after_lag_mrad": float(err_lag.max()) * 1e3,
        "final_error_mrad": report.final_error_rad * 1e3,
        **({f"{k[:-2]}_ms": report.extra[k] * 1e3 for k in ("longest_state_gap_s", "longest_cycle_interval_s")
            if k in report.extra}),
    }


def _stream(arm, samples, dt: float, emu) -> dict:
    """Connect ``arm``, move to the first sample, stream them all; the stream's figures."""
    from harvest_core.errors import ArmError
    arm.connect()
    try:
        arm.move_j(samples[0])
        before = emu.state()["overruns"]
        fig = _figures(arm.stream_joint_trajectory(samples, dt), dt)
        fig["emulator_overruns"] = emu.state()["overruns"] - before
        return fig
    except ArmError as exc:  # say what the controller saw (its last events), as its log would
        events = "; ".join(e for _, e in emu.state()["events"][-4:])
        raise type(exc)(f"{exc} [emulator: {events}]") from exc
    finally:
        arm.disconnect()


def _measure(label: str, rt, samples, dt: float, tol: float, host: str) -> dict:
    """Baseline, URRTDEArm and IsolatedURArm for one scheduling class (rt: SCHED_FIFO priority or None)."""
    from harvest.arm.isolated import IsolatedURArm
    from harvest.arm.realtime import enter_realtime, leave_realtime, stream_budgets
    from harvest.arm.simulated import SimulatedArm
    from harvest.arm.ur_rtde_arm import URRTDEArm
    from harvest.ur_emulator.process import EmulatorProcess

    q0 = samples[0]
    budgets = stream_budgets(rt is not None)
    print(f"[{label}] baseline: SimulatedArm(realtime=True), sleep-to-deadline loop ...", flush=True)
    baseline_arm = SimulatedArm(q0=q0, realtime=True, deadline_tolerance_s=tol)
    baseline_arm.connect()
    restore = enter_realtime(rt)
    try:
        base_fig = _figures(baseline_arm.stream_joint_trajectory(samples, dt), dt)
    finally:
        leave_realtime(restore)
    baseline_arm.disconnect()
    print(f"[{label}] URRTDEArm -> emulator on {host} (its own process) ...", flush=True)
    with EmulatorProcess(host, q0=q0, rt_priority=rt) as emu:
        kwargs = dict(deadline_tolerance_s=tol, stall_timeout_s=budgets.stall_timeout_s,
                      stream_watchdog_hz=budgets.stream_watchdog_hz, rt_priority=rt)
        rtde_fig = _stream(URRTDEArm(host, **kwargs), samples, dt, emu)
        print(f"[{label}] IsolatedURArm (the client in its own process, as the cells run it) -> emulator ...",
              flush=True)
        iso_fig = _stream(IsolatedURArm(host, **kwargs), samples, dt, emu)
    ratio = rtde_fig["missed_share"] / base_fig["missed_share"] if base_fig["missed_share"] > 0 else float("nan")
    return {"urrtde": rtde_fig, "urrtde_isolated": iso_fig, "baseline_simulated": base_fig,
            "missed_share_ratio": ratio, "rt_priority": rt, "stall_timeout_s": budgets.stall_timeout_s,
            "stream_watchdog_hz": budgets.stream_watchdog_hz}


def run(args) -> BenchResult:
    from harvest.arm.realtime import realtime_permitted
    from harvest.arm.simulated import SimulatedArm

    dt = 0.002
    duration = args.duration or (10.0 if args.quick else 60.0)
    tol = args.tolerance_ms * 1e-3
    rng = np.random.default_rng(args.seed)
    q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    sched = "normal" if args.no_rt else args.sched
    notes = []
    classes: list[tuple[str, int | None]] = []
    if sched in ("both", "rt"):
        if realtime_permitted(args.rt_priority):
            classes.append((f"SCHED_FIFO {args.rt_priority}", args.rt_priority))
        else:
            notes.append(f"SCHED_FIFO priority {args.rt_priority} not permitted (needs root or CAP_SYS_NICE): "
                         "not measured")
    if sched in ("both", "normal"):
        classes.append(("normal", None))
    if not classes:
        from harvest_core.errors import InputError

        raise InputError("--sched rt: SCHED_FIFO is not permitted here (run as root or grant CAP_SYS_NICE), "
                         "or use --sched normal")
    for n in notes:
        print(n, flush=True)
    samples = make_trajectory(SimulatedArm(q0=q0).limits, duration, dt, rng, q0)
    print(f"trajectory: {len(samples)} samples ({duration:g} s at {1 / dt:g} Hz)", flush=True)
    results = {label: _measure(label, rt, samples, dt, tol, args.host) for label, rt in classes}

    table = Table(f"servoJ stream, {duration:g} s at 500 Hz (deadline tolerance {args.tolerance_ms:g} ms)",
                  ["scheduling", "path", "cycles", "missed", "missed %", ">1 ms", ">2 ms", "worst ms", "p99 ms",
                   "drift ms", "state gap ms", "longest cycle ms", "track max mrad", "track rms mrad", "lag ms", "max after lag",
                   "final mrad"])
    passed = {}
    for label, r in results.items():
        for name, key in (("URRTDEArm -> emulator", "urrtde"), ("IsolatedURArm -> emulator", "urrtde_isolated"),
                          ("SimulatedArm (baseline)", "baseline_simulated")):
            f = r[key]
            table.add(label, name, f["cycles"], f["missed"], 100 * f["missed_share"], f["missed_over_1ms"],
                      f["missed_over_2ms"], f["worst_lateness_ms"], f["p99_lateness_ms"], f["drift_ms"],
                      f.get("longest_state_gap_ms", float("nan")), f.get("longest_cycle_interval_ms", float("nan")),
                      f["tracking_max_mrad"], f["tracking_rms_mrad"],
                      f["lag_ms"], f["tracking_max_after_lag_mrad"], f["final_error_mrad"])
        passed[f"<= 0.5 % missed 2 ms deadlines through URRTDEArm ({label})"] = r["urrtde"]["missed_share"] <= 0.005
        passed[f"<= 0.5 % missed 2 ms deadlines through IsolatedURArm ({label})"] = \
            r["urrtde_isolated"]["missed_share"] <= 0.005
    budgets = "; ".join(f"{label}: stall timeout {r['stall_timeout_s'] * 1e3:g} ms, stream watchdog "
                        f"{r['stream_watchdog_hz']:g} Hz" for label, r in results.items())
    return BenchResult(
        name="servo",
        figures={"by_scheduling": results, "duration_s": duration, "tolerance_ms": args.tolerance_ms},
        tables=[table],
        baseline="the same samples through SimulatedArm(realtime=True): a bare sleep-to-deadline Python loop, "
                 "same run, same machine, same scheduling class",
        notes=notes + [
            f"URRTDEArm and IsolatedURArm with the budgets of each class (harvest.arm.realtime): {budgets}",
            "state gap: the longest wait for a new state package the stream saw (the jitter the budgets come from); "
            "longest cycle: the longest time from one cycle's start to the next (the stream's own lateness: a "
            "state gap over the stall timeout can only span such a late cycle)",
            "tracking error: largest joint error of actual vs commanded position per cycle; 'after lag' "
            "removes the constant servo lag (lookahead 0.1 s, gain 300)",
            "the emulator runs in its own process, as a controller would; its 500 Hz loop shares the CPUs"],
        passed=passed,
    )
