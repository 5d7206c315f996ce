"""Compile generated C source to a shared library, cached on disk by a hash of everything that
determines the binary (source, compiler, flags, machine).  glibc's libmvec is linked when it links
(SIMD sin/cos/tanh), otherwise the scalar libm.  The library appears under its final name by an
atomic ``os.replace``, so concurrent processes never load a half-written file.

The cache is bounded: after each build the least recently used libraries (by mtime, refreshed on
every use) are removed beyond ``$MOTH_OCP_CACHE_MAX_FILES`` files (default 200) or
``$MOTH_OCP_CACHE_MAX_MB`` megabytes (default 500).  ``moth-ocp cache --info / --clear``.
A one-line note goes to stderr before each compile (``$MOTH_OCP_QUIET=1`` silences it).
:func:`library_by_recipe` finds a generated library without generating its source again."""

from __future__ import annotations

import hashlib
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from ._files import check_owned

__all__ = ["cache_dir", "build_shared_library", "library_by_recipe", "build_extension", "cache_limits",
           "cache_info", "clear_cache", "prune_cache"]

DEFAULT_MAX_FILES = 200
DEFAULT_MAX_MB = 500.0


def cache_dir() -> Path:
    """``$MOTH_OCP_CACHE`` or ``~/.cache/moth_ocp`` (created, mode 0700).  OSError when it is owned
    by another user or writable by others: its libraries would be loaded into this process."""
    d = Path(os.environ.get("MOTH_OCP_CACHE", Path.home() / ".cache" / "moth_ocp"))
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    check_owned(str(d), "compiled-kernel cache directory")
    return d


def cache_limits() -> tuple[int, int]:
    """(max files, max bytes) of the compiled-library cache, from the environment."""
    try:
        files = int(os.environ.get("MOTH_OCP_CACHE_MAX_FILES", DEFAULT_MAX_FILES))
        mb = float(os.environ.get("MOTH_OCP_CACHE_MAX_MB", DEFAULT_MAX_MB))
    except ValueError as e:
        raise ValueError(f"MOTH_OCP_CACHE_MAX_FILES / MOTH_OCP_CACHE_MAX_MB: not a number ({e})") from None
    return max(1, files), max(1, int(mb * 1e6))


def _libraries(d: Path) -> list[tuple[float, int, Path]]:
    out = []
    for p in d.glob("*.so"):
        try:
            st = p.stat()
        except OSError:
            continue
        out.append((st.st_mtime, st.st_size, p))
    return sorted(out)  # oldest first


def prune_cache(max_files: int | None = None, max_bytes: int | None = None, *, keep: Path | None = None,
                directory: Path | None = None) -> list[Path]:
    """Remove the least recently used libraries beyond the limits (never ``keep``); returns them."""
    d = cache_dir() if directory is None else Path(directory)
    lim_files, lim_bytes = cache_limits()
    max_files = lim_files if max_files is None else max_files
    max_bytes = lim_bytes if max_bytes is None else max_bytes
    libs = _libraries(d)
    total = sum(s for _, s, _ in libs)
    removed: list[Path] = []
    for _, size, p in libs:
        if len(libs) - len(removed) <= max_files and total <= max_bytes:
            break
        if keep is not None and p == keep:
            continue
        try:
            p.unlink()  # a process that already loaded it keeps its mapping
        except OSError:
            continue
        removed.append(p)
        total -= size
    return removed


def cache_info(directory: Path | None = None) -> dict:
    """Directory, number of libraries, bytes, the limits, and the oldest/newest use."""
    d = cache_dir() if directory is None else Path(directory)
    libs = _libraries(d)
    max_files, max_bytes = cache_limits()
    return {"directory": str(d), "files": len(libs), "bytes": sum(s for _, s, _ in libs),
            "max_files": max_files, "max_bytes": max_bytes,
            "oldest_use": libs[0][0] if libs else None, "newest_use": libs[-1][0] if libs else None}


def clear_cache(directory: Path | None = None) -> int:
    """Remove every cached library (and leftovers of interrupted builds); returns the count removed."""
    d = cache_dir() if directory is None else Path(directory)
    n = 0
    for p in d.glob("*.so"):
        try:
            p.unlink()
            n += 1
        except OSError:
            pass
    for p in d.glob("*.ref"):  # the references of library_by_recipe, useless without their libraries
        try:
            p.unlink()
        except OSError:
            pass
    for p in d.iterdir():
        if p.is_dir() and p.name.startswith("tmp"):
            shutil.rmtree(p, ignore_errors=True)
    return n


def _reuse(lib: Path) -> Path:
    """A cached library about to be loaded: refused unless it is this user's own (OSError), and
    marked as used (least-recently-used order for prune_cache)."""
    check_owned(str(lib), "cached compiled library", directory=False)  # before anyone loads it
    try:
        os.utime(lib)
    except OSError:
        pass
    return lib


def build_shared_library(src: str, stem: str, flags: list[str], *, link_flags: tuple[str, ...] = (),
                         no_compiler: str = "this needs a C compiler (gcc or cc on PATH, or $CC)",
                         what: str | None = None, note: str | None = None) -> Path:
    """Path of the cached shared library built from ``src`` (``STEM_HASH.so`` in :func:`cache_dir`).

    flags: compiler flags (part of the cache key); link_flags: further flags, not in the key.
    no_compiler: the RuntimeError message when no compiler is found; what: names the build in the
    error raised when compiling fails (default: the stem); note: the line printed on stderr before
    compiling (default "compiling WHAT (once; cached) ...").
    """
    cc = _compiler()
    if cc is None:
        raise RuntimeError(no_compiler)
    key = hashlib.sha256("\0".join([src, cc, *flags, platform.machine(), platform.node()]).encode())
    lib = cache_dir() / f"{stem}_{key.hexdigest()[:20]}.so"
    if os.path.lexists(lib):
        return _reuse(lib)
    if os.environ.get("MOTH_OCP_QUIET", "") in ("", "0"):
        print(f"moth-ocp: {note or f'compiling {what or stem} (once; cached) ...'}", file=sys.stderr,
              flush=True)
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
    prune_cache(keep=lib)
    return lib


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


_REF_NAME = re.compile(r"[A-Za-z0-9_]+_[0-9a-f]{20}\.so")


def library_by_recipe(stem: str, recipe: str, build: Callable[[], Path]) -> Path:
    """The library ``build()`` returns, remembered under a cheap key so that a later process need
    not generate its source again (like ccache's direct mode).

    recipe: a string that changes whenever the generated source could (the generator's own files,
    the versions of the libraries it uses, its parameters and flags); the compiler, machine and
    host are added here.  A small ``STEM_KEY.ref`` file in :func:`cache_dir` names the library; a
    missing or stale reference (its library pruned) just means ``build()`` runs, and the reference
    is written again; a reference or library of another user is refused (OSError), as in
    :func:`build_shared_library`.  ``build`` must return a library of :func:`cache_dir` (as
    :func:`build_shared_library` does), so that :func:`prune_cache` and :func:`clear_cache` keep
    both in step."""
    key = hashlib.sha256("\0".join([recipe, _compiler() or "", platform.machine(), platform.node()])
                         .encode()).hexdigest()[:20]
    d = cache_dir()
    ref = d / f"{stem}_{key}.ref"
    try:
        check_owned(str(ref), "cached library reference", directory=False)
        name = ref.read_text().strip()
        lib = d / name
        if _REF_NAME.fullmatch(name) and lib.is_file():
            return _reuse(lib)
    except FileNotFoundError:
        pass
    lib = Path(build())
    if lib.parent != d or not _REF_NAME.fullmatch(lib.name):
        return lib  # not a library of the cache: nothing to remember
    fd, tmp = tempfile.mkstemp(prefix=f".{ref.name}.", dir=d)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(lib.name + "\n")
        os.replace(tmp, ref)  # atomic: a concurrent reader sees the old reference or the new one
    except OSError:
        try:
            os.remove(tmp)
        except OSError:
            pass
    return lib


def build_extension(src: str, name: str, *, what: str):
    """Compile the CPython extension module ``name`` from C source ``src`` (cached like any library,
    against this interpreter's headers) and import it; returns the module.

    Raises OSError / RuntimeError / ImportError / KeyError when the headers or a compiler are
    missing or the build fails (callers fall back to their pure-Python path)."""
    import importlib.machinery
    import importlib.util
    import sysconfig

    inc = sysconfig.get_paths()["include"]
    path = build_shared_library(src, name, ["-O2", f"-I{inc}"], link_flags=("-fPIC", "-shared"), what=what)
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, str(path), loader=loader)
    if spec is None:
        raise ImportError(f"{what}: cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module
