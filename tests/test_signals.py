"""SIGTERM as an interruption (harvest_core.signals): raised in the main thread as Terminated, a
KeyboardInterrupt, inside the block only; the command line's exit code for it is 143."""

from __future__ import annotations

import os
import signal
import time

import pytest

from harvest.cli import EXIT_INTERRUPTED, EXIT_TERMINATED, exit_code
from harvest.cycle import CycleAborted, Outcome
from harvest_core.signals import Terminated, sigterm_interrupts, stop_name


def test_sigterm_raises_terminated_inside_the_block_and_the_old_handler_comes_back():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated) as caught:
        with sigterm_interrupts():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # (the handler runs at the next bytecode; this is never reached)
    assert isinstance(caught.value, KeyboardInterrupt) and stop_name(caught.value) == "SIGTERM"
    assert signal.getsignal(signal.SIGTERM) is before
    assert stop_name(KeyboardInterrupt()) == "Ctrl-C"


def test_exit_codes_tell_sigterm_from_ctrl_c():
    assert exit_code(Terminated()) == EXIT_TERMINATED == 143
    assert exit_code(KeyboardInterrupt()) == EXIT_INTERRUPTED == 130
    assert exit_code(CycleAborted("stopped by SIGTERM", Outcome.INTERRUPTED, "SIGTERM")) == 143
    assert exit_code(CycleAborted("stopped by Ctrl-C", Outcome.INTERRUPTED, "Ctrl-C")) == 130
    assert exit_code(CycleAborted("protective stop", Outcome.PROTECTIVE_STOP)) == 4
