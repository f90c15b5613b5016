"""``python -m harvest.ur_emulator --host 127.0.0.2``: run one emulated UR controller (see ``harvest ur-emulator``)."""

from __future__ import annotations

import argparse
import gc
import signal
import sys
import threading


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.2",
                   help="address to listen on (default 127.0.0.2; loopback 127.0.0.0/8 only unless "
                        "--allow-non-loopback)")
    p.add_argument("--allow-non-loopback", action="store_true",
                   help="allow a non-loopback address (the emulator then appears on that network as a UR robot)")
    p.add_argument("--robot", default="ur5e", help="robot model (configs/robots/<name>.yaml), default ur5e")
    p.add_argument("--q0", type=float, nargs=6, metavar="DEG",
                   help="initial joint positions [deg] (a list that looks like radians is refused unless --force)")
    p.add_argument("--force", action="store_true", help="accept a --q0 that looks like radians")
    p.add_argument("--unlock-delay", type=float, default=5.0,
                   help="seconds after a protective stop before it can be unlocked (real robot: 5)")
    p.add_argument("--frequency", type=float, default=500.0, help="controller rate [Hz] (e-Series: 500)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="run the 500 Hz loop under SCHED_FIFO priority N (needs CAP_SYS_NICE; default: normal)")
    p.add_argument("--exit-with-stdin", action="store_true",
                   help="stop when standard input closes (used when a parent process owns the emulator)")


def serve(args) -> int:
    from harvest.commands.common import joints_deg
    from harvest.ur_emulator.controller import DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORT, URControllerEmulator

    q0 = joints_deg(args.q0, "--q0", getattr(args, "force", False))
    emu = URControllerEmulator(host=args.host, model=args.robot, q0=q0, frequency=args.frequency,
                               unlock_delay_s=args.unlock_delay, allow_non_loopback=args.allow_non_loopback,
                               rt_priority=args.rt_priority)
    emu.start()
    # a controller's 500 Hz loop never pauses: a full garbage collection of what this process has loaded
    # (18 ms measured on an idle machine, more under load) stalled its state stream past a client's 20 ms
    # stall timeout. Frozen, those objects are never scanned again (harvest.arm.realtime explains).
    gc.freeze()
    print(f"ur-emulator listening on {args.host} (RTDE {RTDE_PORT}, script {SCRIPT_PORT}, dashboard "
          f"{DASHBOARD_PORT}); faults: dashboard 'emulator protective_stop|emergency_stop|"
          "release_emergency_stop|drop_connections [s]|stall_stream [s]|resume|state|shutdown'; Ctrl-C stops",
          flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    if getattr(args, "exit_with_stdin", False):
        def _watch_stdin() -> None:
            while sys.stdin.buffer.read(1):
                pass
            done.set()

        threading.Thread(target=_watch_stdin, daemon=True).start()
    try:
        while emu._running and not done.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    from harvest_core.errors import HarvestError

    p = argparse.ArgumentParser(prog="python -m harvest.ur_emulator", description=__doc__)
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return serve(args)
    except HarvestError as exc:
        from harvest.cli import exit_code, wrap

        print(wrap(f"error: {exc}"), file=sys.stderr, flush=True)
        return exit_code(exc)


if __name__ == "__main__":
    sys.exit(main())
