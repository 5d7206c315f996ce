"""Worker processes that exit when their parent dies (SIGKILL of a parent leaves pool workers and
job processes blocked forever otherwise)."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

__all__ = ["watch_parent"]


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
