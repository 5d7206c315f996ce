"""Atomic files (temp file, fsync, ``os.replace``, fsync of the directory) and exclusive file locks
(``flock``: released by the OS when the holder dies, even by SIGKILL)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

__all__ = ["fsync_dir", "atomic_write", "write_text_atomic", "commit_file", "FileLock"]


def fsync_dir(path: str) -> None:
    """fsync a directory (makes a rename in it durable); errors are ignored."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str, write: Callable, *, tmp: str | None = None) -> None:
    """Write ``path`` atomically: ``write(fh)`` into ``tmp`` (default ``path + '.tmp'``, binary
    mode), flush, fsync, ``os.replace`` onto ``path``, fsync the directory."""
    tmp = path + ".tmp" if tmp is None else tmp
    with open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fsync_dir(os.path.dirname(path) or ".")


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """:func:`atomic_write` of a UTF-8 text (``path`` may be a str or a Path)."""
    atomic_write(os.fspath(path), lambda fh: fh.write(text.encode("utf-8")))


def commit_file(tmp: str, path: str) -> None:
    """Make a finished temp file ``tmp`` (written by another library, e.g. h5py) durable and move
    it onto ``path``: fsync, ``os.replace``, fsync the directory."""
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fsync_dir(os.path.dirname(path) or ".")


class FileLock:
    """An exclusive ``flock`` on ``path``.

    create: open (and create) the file read-write; else open it read-only (a directory works).
    wait_s: retry for that long before giving up (0: fail at once).  busy: the OSError message when
    another process holds the lock.  Without ``fcntl`` (not POSIX) nothing is locked.
    ``fd`` is the open descriptor; ``release()`` (or leaving the ``with`` block) closes it.
    """

    def __init__(self, path: str, busy: str, *, create: bool = True, wait_s: float = 0.0):
        self.path = path
        self.fd: int | None = (os.open(path, os.O_RDWR | os.O_CREAT, 0o644) if create
                               else os.open(path, os.O_RDONLY))
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except OSError:
                if time.monotonic() >= deadline:
                    os.close(self.fd)
                    self.fd = None
                    raise OSError(busy) from None
                time.sleep(0.1)

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> FileLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()
