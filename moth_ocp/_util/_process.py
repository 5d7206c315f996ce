"""Worker processes that exit when their parent dies (SIGKILL of a parent leaves pool workers and
job processes blocked forever otherwise)."""

from __future__ import annotations

import os
import threading
import time

__all__ = ["watch_parent"]


def watch_parent(parent_pid: int | None = None, *, exit_code: int,
                 interval: float = 0.25) -> threading.Thread:
    """Start a daemon thread that calls ``os._exit(exit_code)`` as soon as this process's parent is
    no longer ``parent_pid`` (default: the current parent)."""
    ppid = os.getppid() if parent_pid is None else parent_pid

    def watch() -> None:
        while os.getppid() == ppid:
            time.sleep(interval)
        os._exit(exit_code)

    t = threading.Thread(target=watch, name="watch-parent", daemon=True)
    t.start()
    return t
