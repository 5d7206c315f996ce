"""Atomic files (temp file, fsync, ``os.replace``, fsync of the directory), exclusive file locks
(``flock``: released by the OS when the holder dies, even by SIGKILL), and the safety checks of
every writer: temp files are created with ``mkstemp`` (``O_CREAT | O_EXCL``, a random name, mode
0600) in the target's own directory and removed on every failure, so a symlink planted at a
predictable name is never followed, and they get 0644 less the umask when renamed into place;
directories and cached files owned by another user (or writable by others) are refused; free disk
space is checked before big writes, and ENOSPC becomes an OSError that says what to do."""

from __future__ import annotations

import errno
import os
import stat
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["fsync_dir", "atomic_write", "write_text_atomic", "commit_file", "committed_temp", "FileLock",
           "make_temp", "remove_quietly", "check_owned", "check_free_space", "check_output_path",
           "disk_full_message"]


def make_temp(path: str, suffix: str = ".tmp") -> str:
    """Create a fresh empty temp file for ``path`` in its directory (``.NAME.XXXXXXXX.tmp``, created
    with O_EXCL by mkstemp: never an existing file or symlink) and return its name."""
    d, base = os.path.split(os.path.abspath(os.fspath(path)))
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=suffix, dir=d)
    os.close(fd)
    return tmp


def remove_quietly(path: str | None) -> None:
    """Remove a file if it exists (errors ignored): cleanup of a temp file after a failure."""
    if path:
        try:
            os.unlink(path)
        except OSError:
            pass


def check_owned(path: str, what: str, *, directory: bool = True) -> None:
    """Refuse ``path`` (OSError naming it) unless it is a real directory (or a regular file),
    not a symlink, owned by the current user and not writable by others (world-writable).  Applies
    to root too: root must not trust another user's journal or cache."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    kind_ok = stat.S_ISDIR(st.st_mode) if directory else stat.S_ISREG(st.st_mode)
    if stat.S_ISLNK(st.st_mode) or not kind_ok:
        kind = "a symlink" if stat.S_ISLNK(st.st_mode) else \
            "not a directory" if directory else "not a regular file"
        raise OSError(errno.EPERM, f"refusing {what} {path}: it is {kind}")
    uid = os.getuid()
    if st.st_uid != uid:
        raise OSError(errno.EPERM, f"refusing {what} {path}: it is owned by uid {st.st_uid}, not by this "
                      f"user (uid {uid}); remove it or use another location")
    if st.st_mode & 0o002:
        raise OSError(errno.EPERM, f"refusing {what} {path}: it is writable by others (mode "
                      f"{stat.S_IMODE(st.st_mode):o}); chmod o-w it or remove it")


def disk_full_message(path: str, what: str = "writing") -> str:
    return (f"no space left on the device of {path} while {what}; free some space and run the same "
            "command again (finished work is kept in the journal and resumes)")


def check_free_space(path: str, need_bytes: int, what: str) -> None:
    """OSError(ENOSPC) when the filesystem of ``path`` (a directory) has less than ``need_bytes``
    free: checked before a big write starts instead of failing in the middle of it."""
    try:
        st = os.statvfs(path)
    except OSError:
        return
    free = st.f_bavail * st.f_frsize
    if free < need_bytes:
        raise OSError(errno.ENOSPC, f"not enough free disk space in {path} for {what}: about "
                      f"{need_bytes / 2**20:.1f} MiB needed, {free / 2**20:.1f} MiB free; free some space "
                      "(finished chunks are kept and resume)")


def check_output_path(path, what: str = "output") -> str:
    """Check at the start, before any work, that ``path`` can be written: its directory exists
    and accepts a new file (a temp file is created and removed: catches read-only mounts for
    root too) and ``path`` is not a directory.  Returns the absolute path; OSError otherwise."""
    path = os.path.abspath(os.fspath(path))
    d = os.path.dirname(path)
    if not os.path.isdir(d):
        raise FileNotFoundError(errno.ENOENT, f"{what} directory {d} does not exist ({what} {path})")
    if os.path.isdir(path):
        raise IsADirectoryError(errno.EISDIR, f"{what} {path} is a directory")
    try:
        tmp = make_temp(path, ".probe")
    except OSError as e:
        raise OSError(e.errno, f"cannot write the {what} {path}: {e.strerror or e} (checked before "
                      "starting)") from None
    remove_quietly(tmp)
    return path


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


def atomic_write(path: str, write: Callable) -> None:
    """Write ``path`` atomically: ``write(fh)`` into a fresh temp file of :func:`make_temp` (binary
    mode), flush, fsync, ``os.replace`` onto ``path``, fsync the directory.  The temp file is
    removed on any failure (ENOSPC included)."""
    path = os.fspath(path)
    d, base = os.path.split(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        _publish_mode(tmp)
        os.replace(tmp, path)
    except BaseException:
        remove_quietly(tmp)
        raise
    fsync_dir(d)


def _umask() -> int:
    """The process's umask, read from /proc where it can be (setting and restoring it would change
    it for every thread for a moment)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    m = os.umask(0o022)
    os.umask(m)
    return m


def _publish_mode(tmp: str) -> None:
    """Give a finished temp file (mkstemp makes it 0600) the mode of an ordinary new file:
    0644 less the umask, so a dataset is as readable as the files around it."""
    os.chmod(tmp, 0o644 & ~_umask())


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """:func:`atomic_write` of a UTF-8 text (``path`` may be a str or a Path)."""
    atomic_write(os.fspath(path), lambda fh: fh.write(text.encode("utf-8")))


def commit_file(tmp: str, path: str) -> None:
    """Make a finished temp file ``tmp`` (written by another library, e.g. h5py) durable and move
    it onto ``path``: fsync, the mode of an ordinary new file (0644 less the umask; mkstemp made it
    0600), ``os.replace``, fsync the directory."""
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    _publish_mode(tmp)
    os.replace(tmp, path)
    fsync_dir(os.path.dirname(path) or ".")


@contextmanager
def committed_temp(path: str) -> Iterator[str]:
    """A fresh temp file for ``path`` (:func:`make_temp`) for another library (h5py) to write in the
    block: moved onto ``path`` by :func:`commit_file` when the block ends, removed if it raises
    (the commit's own failure included)."""
    tmp = make_temp(path)
    try:
        yield tmp
        commit_file(tmp, path)
    except BaseException:
        remove_quietly(tmp)
        raise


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
