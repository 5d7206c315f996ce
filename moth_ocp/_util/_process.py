"""Worker processes that exit when their parent dies (SIGKILL of a parent leaves pool workers and
job processes blocked forever otherwise), and the spawn start method made safe for a ``__main__``
read from standard input."""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time

__all__ = ["watch_parent", "spawn_context"]


def spawn_context() -> mp.context.SpawnContext:
    """``multiprocessing.get_context("spawn")``, usable from a script read from standard input.

    A spawned child re-runs the parent's ``__main__`` from its ``__file__``; for a script given on
    standard input (``python - < script.py``, a heredoc, a pipe) that is the pseudo-path
    ``'<stdin>'``, which the child cannot open: it exits with status 1 before running anything.
    Such a ``__file__`` is removed here (the children of moth_ocp need nothing from ``__main__``);
    a real script file, a module run with ``-m``, ``-c`` and notebooks are left as they are."""
    main = sys.modules.get("__main__")
    if (main is not None and getattr(main, "__spec__", None) is None
            and getattr(main, "__file__", None) == "<stdin>"):
        del main.__file__
    return mp.get_context("spawn")


def watch_parent(parent_pid: int | None = None, *, exit_code: int, interval: float = 0.25,
                 kill_with_parent: bool = False) -> threading.Thread:
    """Start a daemon thread that calls ``os._exit(exit_code)`` as soon as this process's parent is
    no longer ``parent_pid`` (default: the current parent).

    kill_with_parent: on Linux also ask the kernel for SIGKILL when the parent dies
    (``prctl(PR_SET_PDEATHSIG)``): immediate, where the polling thread needs the GIL and a share of
    a busy CPU (a niced process on a saturated machine took more than 10 s to notice).  The kernel
    sends it when the parent *thread* that started this process ends, so only for processes started
    by threads that live as long as their process (the service's job runner and its pools' executor
    threads)."""
    ppid = os.getppid() if parent_pid is None else parent_pid
    if kill_with_parent and sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass  # the polling thread below still works
        if os.getppid() != ppid:  # the parent died before the request took effect
            os._exit(exit_code)

    def watch() -> None:
        while os.getppid() == ppid:
            time.sleep(interval)
        os._exit(exit_code)

    t = threading.Thread(target=watch, name="watch-parent", daemon=True)
    t.start()
    return t
