"""Issue 15, files and error paths: temp names that cannot be hijacked, journals and caches of
another user refused, disk full (a small tmpfs, as root) is a clean error that resumes, and the
CLI / library errors raised before any work (n 1e30, --scale 1e300, read-only outputs, 0 rows,
ragged lists, workers=0)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from moth_ocp.data import DatasetSpec, generate_dataset

ROOT = Path(__file__).resolve().parents[2]
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
OTHER_UID = 12345


def _cli(*args, timeout=120, env=None):
    return subprocess.run([sys.executable, "-m", "moth_ocp.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=dict(os.environ, **(env or {})))


def _sha(p) -> str:
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


# --- 7: symlinks at temp names, foreign journals and caches ------------------------------------
def test_symlinked_temp_names_are_not_followed(tmp_path):
    """Defect 7: `DIR/out.h5.tmp -> victim` (and a journal part's .bin.tmp) no longer get written."""
    victim = tmp_path / "victim"
    victim.write_bytes(b"precious")
    out = tmp_path / "out.h5"
    os.symlink(victim, str(out) + ".tmp")
    journal = Path(str(out) + ".parts")
    journal.mkdir()
    os.symlink(victim, journal / "part-00000000.bin.tmp")
    generate_dataset(out, DatasetSpec(n=300, seed=3), chunk_size=100)
    assert victim.read_bytes() == b"precious"
    assert out.is_file() and not journal.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.h5.")]  # no temp left


def test_dataset_gets_the_mode_of_an_ordinary_new_file(tmp_path):
    """mkstemp makes the temp file 0600; the finished dataset is 0644 less the umask, like any file
    the user creates (a dataset shared with a group stays readable)."""
    for umask, mode in ((0o022, 0o644), (0o077, 0o600)):
        old = os.umask(umask)
        try:
            out = tmp_path / f"d{umask:o}.h5"
            generate_dataset(out, DatasetSpec(n=50, seed=3))
        finally:
            os.umask(old)
        assert (out.stat().st_mode & 0o777) == mode


def test_world_writable_journal_refused(tmp_path):
    out = tmp_path / "out.h5"
    journal = Path(str(out) + ".parts")
    journal.mkdir()
    journal.chmod(0o777)
    with pytest.raises(OSError, match="writable by others"):
        generate_dataset(out, DatasetSpec(n=100, seed=1), chunk_size=100)


@pytest.mark.skipif(not IS_ROOT, reason="chown to another uid needs root")
def test_foreign_journal_and_cache_refused(tmp_path, monkeypatch):
    """Defect 7: a journal or a kernel cache owned by another user is refused (root included)."""
    out = tmp_path / "out.h5"
    journal = Path(str(out) + ".parts")
    journal.mkdir()
    os.chown(journal, OTHER_UID, OTHER_UID)
    with pytest.raises(OSError, match="owned by uid 12345"):
        generate_dataset(out, DatasetSpec(n=100, seed=1), chunk_size=100)
    # the compiled-kernel cache: copy this user's kernels into a fresh cache, hand one set to another
    # user; a process that would load them refuses (the kernel is found by its cached name)
    src = Path(os.environ.get("MOTH_OCP_CACHE", Path.home() / ".cache" / "moth_ocp"))
    code = ("from moth_ocp import simulate; import numpy as np; "
            "simulate(np.zeros((1, 8)), np.zeros((1, 3)), workers=1)")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300, cwd=ROOT)  # make sure it is built
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    for so in src.glob("moth_rodas4*.so"):
        (cache / so.name).write_bytes(so.read_bytes())
        os.chown(cache / so.name, OTHER_UID, OTHER_UID)
    env = dict(os.environ, MOTH_OCP_CACHE=str(cache))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT,
                       env=env)
    assert r.returncode != 0 and "cached compiled library" in r.stderr and "owned by uid 12345" in r.stderr, \
        r.stderr[-2000:]
    os.chown(cache, OTHER_UID, OTHER_UID)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT,
                       env=env)
    assert r.returncode != 0 and "cache directory" in r.stderr and "owned by uid 12345" in r.stderr, \
        r.stderr[-2000:]


# --- 6: disk full ---------------------------------------------------------------------------
@pytest.fixture
def small_tmpfs(tmp_path):
    if not IS_ROOT:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=12m", "tmpfs", str(mnt)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_disk_full_in_final_write_is_clean_and_resumes(small_tmpfs, tmp_path):
    """Defect 6: the reproduction of the issue: rc 2 with a clear message (was SIGSEGV, rc 139),
    no temp file left, the journal kept; after freeing space the rerun is byte-identical."""
    out = small_tmpfs / "f.h5"
    args = ["generate", "--n", "100000", "--seed", "7", "--out", str(out), "--workers", "1",
            "--chunk-size", "8192", "--quiet"]
    r = _cli(*args, timeout=300)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr and ("free disk space" in r.stderr or "no space left" in r.stderr), \
        r.stderr
    assert sorted(p.name for p in small_tmpfs.iterdir()) == ["f.h5.parts"]
    # the write itself hitting ENOSPC (the free-space check bypassed): still a clean error
    code = ("import moth_ocp.data as D\nD.generation.check_free_space = lambda *a, **k: None\n"
            f"try:\n    D.generate_dataset({str(out)!r}, D.DatasetSpec(n=100000, seed=7), chunk_size=8192)\n"
            "except OSError as e:\n    print('ENOSPC' if e.errno == 28 else e)\n")
    r2 = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r2.returncode == 0 and "ENOSPC" in r2.stdout, (r2.returncode, r2.stdout, r2.stderr[-2000:])
    assert sorted(p.name for p in small_tmpfs.iterdir()) == ["f.h5.parts"]
    subprocess.run(["mount", "-o", "remount,size=64m", str(small_tmpfs)], check=True)
    r3 = _cli(*args, timeout=300)
    assert r3.returncode == 0, r3.stderr[-2000:]
    direct = tmp_path / "direct.h5"
    generate_dataset(direct, DatasetSpec(n=100000, seed=7), chunk_size=50000)
    assert _sha(out) == _sha(direct)


# --- 8, 9: bad sizes before any work ----------------------------------------------------------
def test_huge_n_refused_at_once(tmp_path):
    """Defect 8: `generate --n 1e30` is refused before anything is built (was unbounded memory)."""
    t = time.monotonic()
    r = _cli("generate", "--n", "1e30", "--out", str(tmp_path / "a.h5"), "--workers", "1", timeout=60)
    assert r.returncode == 2 and "DatasetSpec.n must be in [1, 10000000000]" in r.stderr, r.stderr
    assert time.monotonic() - t < 30 and not list(tmp_path.iterdir())
    with pytest.raises(OSError, match="not enough free disk space"):  # the largest n: the disk check
        generate_dataset(tmp_path / "b.h5", DatasetSpec(n=10**10))
    assert not list(tmp_path.glob("b.h5.parts/part-*"))


def test_huge_scale_refused_and_no_journal_left(tmp_path):
    """Defect 9: --scale 1e300 is a clear error (was an OverflowError traceback) and leaves nothing."""
    out = tmp_path / "a.h5"
    r = _cli("generate", "--n", "10", "--scale", "1e300", "--out", str(out), "--workers", "1", timeout=60)
    assert r.returncode == 2 and "scale factor s must be in" in r.stderr and "Traceback" not in r.stderr
    assert not list(tmp_path.iterdir())
    from moth_ocp import MothParams

    with pytest.raises(ValueError, match="derived"):
        MothParams(a_head=1e120, b_head=1e120)
    # an empty journal of other settings (nothing computed) no longer blocks the next run
    journal = Path(str(out) + ".parts")
    journal.mkdir()
    (journal / "manifest.json").write_text(json.dumps({"n_rows": 10, "seed": 99}))
    generate_dataset(out, DatasetSpec(n=10, seed=1), chunk_size=10)
    assert out.is_file()


# --- 10: output checked at the start -------------------------------------------------------------
def test_inverse_and_train_check_output_first(tmp_path):
    """Defect 10: an unwritable output fails at once, before the (slow, far-target) solve."""
    csv = tmp_path / "p.csv"
    csv.write_text("x,xdot,y,ydot,theta,thetadot,phi,phidot,x_f,y_f,theta_f,phi_f\n"
                   "0,0,0,0,1,0,4.14,0,500,-500,1,4.14\n")
    bad = tmp_path / "missing-dir" / "out.h5"
    t = time.monotonic()
    r = _cli("inverse", str(csv), "-o", str(bad), "--workers", "1", timeout=120)
    assert r.returncode == 2 and "output directory" in r.stderr, r.stderr
    r = _cli("train", "--data", str(tmp_path / "no-data.h5"), "--out", str(bad), timeout=120)
    assert r.returncode == 2 and "--out directory" in r.stderr, r.stderr
    assert time.monotonic() - t < 60
    if IS_ROOT:  # a read-only mount stops root too
        ro = tmp_path / "ro"
        ro.mkdir()
        if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m,ro", "tmpfs", str(ro)],
                          capture_output=True).returncode == 0:
            try:
                r = _cli("inverse", str(csv), "-o", str(ro / "out.h5"), "--workers", "1", timeout=120)
                assert r.returncode == 2 and "cannot write the output" in r.stderr, r.stderr
            finally:
                subprocess.run(["umount", "-l", str(ro)], capture_output=True)


# --- 11, 12 and simulate(workers=0) ---------------------------------------------------------------
def test_library_errors_name_the_argument():
    from moth_ocp import simulate, solve_inverse

    with pytest.raises(ValueError, match="x0: empty batch"):  # defect 11 (was IndexError)
        solve_inverse(np.zeros((0, 8)), np.zeros((0, 4)))
    with pytest.raises(ValueError, match="x0: not a rectangular array: row 1 has 7 values"):  # defect 12
        simulate([[0.0] * 8, [0.0] * 7], [[0.0] * 3] * 2)
    with pytest.raises(ValueError, match="u: not a rectangular array"):
        simulate([[0.0] * 8] * 2, [[0.0] * 3, [0.0]])
    with pytest.raises(ValueError, match="simulate.workers must be >= 1"):
        simulate(np.zeros((1, 8)), np.zeros((1, 3)), workers=0)
