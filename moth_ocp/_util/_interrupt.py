"""Ctrl-C through solver calls that swallow it.

CasADi polls for an interrupt inside its own routines; inside Ipopt the resulting exception is
caught and the solve returns normally with the status ``NonIpopt_Exception_Thrown``.  A Ctrl-C
during an MPC run or an Ipopt fallback of the inverse was therefore lost: the job went on, and
its output held one decision that had been cut short; inside CVODES the integration fails, and the
reference integrator marked that row FAILED and went on.  :func:`interruptible` wraps such calls: a
SIGINT that arrives during them is raised as ``KeyboardInterrupt`` as soon as they return.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["Interrupt", "interruptible"]


class Interrupt:
    """What :func:`interruptible` yields: ``requested`` is True once a SIGINT arrived in the body
    (a loop inside can stop early; a library error it caused is not a result)."""

    requested: bool = False


@contextmanager
def interruptible() -> Iterator[Interrupt]:
    """Run the body so that a Ctrl-C (SIGINT) during it ends in ``KeyboardInterrupt``, even when a
    C library inside it swallows the one Python raises (CasADi's Ipopt interface returns a failed
    solve, its CVODES interface a failed integration).

    The current SIGINT handler still runs (Python's default raises ``KeyboardInterrupt``, a
    notebook's interrupts the cell) and is restored afterwards.  Any exception the body raises
    after the signal (the library's error about the interruption) becomes ``KeyboardInterrupt``.
    Outside the main thread (no handler can be installed there) and where SIGINT is ignored or left
    to the OS (worker processes), the body runs unchanged.  Costs about 10 us per use (two
    ``signal.signal``).
    """
    state = Interrupt()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return
    previous = signal.getsignal(signal.SIGINT)
    if not callable(previous):  # SIG_IGN, SIG_DFL or not set from Python: nothing is swallowed
        yield state
        return

    def handler(signum, frame):
        state.requested = True
        previous(signum, frame)

    signal.signal(signal.SIGINT, handler)
    try:
        yield state
    except BaseException:
        if state.requested:
            raise KeyboardInterrupt from None
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
    if state.requested:
        raise KeyboardInterrupt
