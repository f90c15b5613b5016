"""The ``harvest`` command line.

Each subcommand lives in ``harvest/commands/<name>.py`` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a handler taking the
parsed arguments. Handlers import heavy libraries themselves, so ``--help`` stays fast.
Any :class:`harvest_core.errors.HarvestError` is printed as a message, wrapped to the terminal (never
cut), instead of a traceback; a traceback means a bug.

Exit codes (the same for every command; README "Exit codes"):

====  ==========================================================================
0     all went well
1     a bug (a traceback was printed; please report it)
2     bad input: an argument, config, calibration, weights or dataset file (the message
      names it and says what to do); nothing was written and nothing moved
3     the run went to the end, but some frames or nodes failed (they are listed at the end)
4     hardware or connection: the arm (fault, protective or emergency stop, lost
      connection, an emulator that did not start) or the camera
130   interrupted (Ctrl-C; the arm is stopped first; ``train`` saves a checkpoint first)
143   terminated (SIGTERM, as from ``kill``, systemd or docker: handled as Ctrl-C is)
====  ==========================================================================
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import shutil
import sys
import textwrap

from harvest import __version__
from harvest_core.errors import HarvestError
from harvest_core.signals import Terminated, sigterm_interrupts

EXIT_OK, EXIT_BUG, EXIT_INPUT, EXIT_PARTIAL, EXIT_HARDWARE, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130
EXIT_TERMINATED = 143  # 128 + SIGTERM, as a shell reports a process that SIGTERM ended

DESCRIPTION = """\
Tomato-truss harvesting toolkit: see a peduncle node with an RGB-D camera, estimate its
3D pose, turn it into a cut pose and drive a Universal Robots arm there and back.

Everything runs in a synthetic greenhouse with exact ground truth as well as on real
hardware. Start with `harvest synth --help` and `harvest bench --help`.
"""


def build_parser() -> argparse.ArgumentParser:
    import harvest.commands as commands

    parser = argparse.ArgumentParser(
        prog="harvest", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"harvest {__version__}")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks for errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"harvest.commands.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def exit_code(exc: BaseException) -> int:
    """The exit code for an error that ended a command (see the module docstring)."""
    from harvest.camera.interface import CameraError
    from harvest_core.errors import ArmError

    if isinstance(exc, KeyboardInterrupt):
        return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
    outcome = getattr(exc, "outcome", None)  # harvest.cycle.CycleAborted
    if outcome is not None:
        if str(getattr(outcome, "value", outcome)) != "interrupted":
            return EXIT_HARDWARE
        return EXIT_TERMINATED if getattr(exc, "stopped_by", "") == "SIGTERM" else EXIT_INTERRUPTED
    if isinstance(exc, (ArmError, CameraError)):
        return EXIT_HARDWARE
    return EXIT_INPUT


def wrap(text: str, width: int | None = None, indent: str = "") -> str:
    """``text`` wrapped to ``width`` columns (default: the terminal's, at most 100), each line on
    its own, continuation lines indented two more than the line (under a "- " bullet's text).
    Nothing is cut."""
    if width is None:
        width = max(60, min(shutil.get_terminal_size((100, 24)).columns, 100))
    out = []
    for line in str(text).splitlines() or [""]:
        lead = indent + line[: len(line) - len(line.lstrip())]
        out.append(textwrap.fill(line.strip(), width, initial_indent=lead, subsequent_indent=lead + "  ",
                                 break_long_words=False, break_on_hyphens=False) or lead)
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_INPUT
    debug = args.debug or os.environ.get("HARVEST_DEBUG")
    try:
        with sigterm_interrupts():
            result = args.func(args)
    except HarvestError as exc:
        if debug:
            raise
        print(wrap(f"error: {exc}"), file=sys.stderr)
        return exit_code(exc)
    except OSError as exc:  # a file we were told to read or write (permissions, disk full, ...)
        if debug or not exc.filename:
            raise
        print(wrap(f"error: {exc.filename}: {exc.strerror or exc} (check the path and its permissions)"),
              file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt as exc:
        print("terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted", file=sys.stderr)
        return exit_code(exc)
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
