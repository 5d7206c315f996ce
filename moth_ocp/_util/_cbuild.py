"""Compile generated C source to a shared library, cached on disk by a hash of everything that
determines the binary (source, compiler, flags, machine).  glibc's libmvec is linked when it links
(SIMD sin/cos/tanh), otherwise the scalar libm.  The library appears under its final name by an
atomic ``os.replace``, so concurrent processes never load a half-written file."""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

from ._files import check_owned

__all__ = ["cache_dir", "build_shared_library"]


def cache_dir() -> Path:
    """``$MOTH_OCP_CACHE`` or ``~/.cache/moth_ocp`` (created, mode 0700).  OSError when it is owned
    by another user or writable by others: its libraries would be loaded into this process."""
    d = Path(os.environ.get("MOTH_OCP_CACHE", Path.home() / ".cache" / "moth_ocp"))
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    check_owned(str(d), "compiled-kernel cache directory")
    return d


def build_shared_library(src: str, stem: str, flags: list[str], *, link_flags: tuple[str, ...] = (),
                         no_compiler: str = "this needs a C compiler (gcc or cc on PATH, or $CC)",
                         what: str | None = None) -> Path:
    """Path of the cached shared library built from ``src`` (``STEM_HASH.so`` in :func:`cache_dir`).

    flags: compiler flags (part of the cache key); link_flags: further flags, not in the key.
    no_compiler: the RuntimeError message when no compiler is found; what: names the build in the
    error raised when compiling fails (default: the stem).
    """
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise RuntimeError(no_compiler)
    key = hashlib.sha256("\0".join([src, cc, *flags, platform.machine(), platform.node()]).encode())
    lib = cache_dir() / f"{stem}_{key.hexdigest()[:20]}.so"
    if os.path.lexists(lib):
        check_owned(str(lib), "cached compiled library", directory=False)  # before anyone loads it
        return lib
    with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
        c_file = Path(tmp) / "k.c"
        c_file.write_text(src)
        out = Path(tmp) / "k.so"
        cmd = [cc, *flags, *link_flags, str(c_file), "-o", str(out)]
        r = subprocess.run([*cmd, "-DMOTH_USE_MVEC", "-lmvec", "-lm"], capture_output=True, text=True)
        if r.returncode != 0:
            r = subprocess.run([*cmd, "-lm"], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"compiling {what or stem} failed ({cc}):\n{r.stderr[-2000:]}")
        os.chmod(out, 0o755)
        os.replace(out, lib)  # atomic: concurrent processes never load a half-written library
    return lib
