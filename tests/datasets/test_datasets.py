"""Dataset generation (layout, determinism, resume after SIGKILL/SIGINT), validation, reader, bad input."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from moth_ocp import simulate
from moth_ocp.cli import main
from moth_ocp.data import (
    DatasetSpec,
    MinMaxScaler,
    finished_chunks,
    generate_dataset,
    load_network_data,
    load_scalers,
    network_inputs,
    network_outputs,
    open_dataset,
    sample_inputs,
    save_scalers,
    validate_dataset,
)
from moth_ocp.data import generation as D  # the generation module: tests interrupt it by patching
from moth_ocp.model import CONTROL_NAMES, STATE_NAMES, STATE_UNITS, MothParams, SamplingRanges

ROOT = Path(__file__).resolve().parents[2]
TOL = 1e-8  # looser than the reference default, to keep the tests quick
N = 600
SEED = 7


def spec(n=N, seed=SEED, **kw) -> DatasetSpec:
    return DatasetSpec(n=n, seed=seed, method="reference", rtol=TOL, atol=TOL, **kw)


def sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def cli_args(out, n=N, seed=SEED, chunk=50, workers=1, extra=()):
    return ["generate", "--n", str(n), "--seed", str(seed), "--out", str(out), "--method", "reference",
            "--rtol", str(TOL), "--atol", str(TOL), "--chunk-size", str(chunk), "--workers", str(workers),
            "--quiet", *extra]


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """An uninterrupted reference run (N rows, in-process, chunk 100)."""
    out = tmp_path_factory.mktemp("base") / "base.h5"
    generate_dataset(out, spec(), chunk_size=100, workers=1)
    return out


# ----------------------------------------------------------------------------- layout
def test_layout_and_attrs(base):
    with h5py.File(base, "r") as f:
        assert set(f) == {"x0", "u", "xf", "status", "row", "state", "control"}  # + dimension scales
        assert [d[0].name for d in f["x0"].dims] == ["/row", "/state"]
        assert [d[0].name for d in f["u"].dims] == ["/row", "/control"]
        assert list(f["state"].asstr()[:]) == list(f["x0"].attrs["columns"])
        for k, shape in (("x0", (N, 8)), ("u", (N, 3)), ("xf", (N, 8))):
            assert f[k].shape == shape and f[k].dtype == np.float64
            assert f[k].chunks is not None and f[k].compression is None  # floats: not worth gzip
        assert f["status"].chunks is not None and f["status"].compression == "gzip"
        assert f["status"].shape == (N,) and f["status"].dtype == np.int8
        assert list(f["x0"].attrs["columns"]) == list(STATE_NAMES)
        assert list(f["u"].attrs["columns"]) == list(CONTROL_NAMES)
        a = f.attrs
        assert a["format"] == "moth_ocp.dataset" and a["format_version"] == 1
        assert a["n_rows"] == N and a["seed"] == SEED and a["method"] == "reference"
        assert a["rtol"] == TOL and a["atol"] == TOL and a["package_version"] == "0.1.0"
        assert list(a["state_units"]) == list(STATE_UNITS) and list(a["atol_scale"]) == [1.0] * 8
        assert json.loads(a["params"]) == MothParams().to_dict()
        assert json.loads(a["ranges"]) == SamplingRanges().to_dict()
        assert json.loads(a["status_counts"])["FAILED"] == 0
        x0, u = f["x0"][:], f["u"][:]
    with open_dataset(base) as ds:
        assert ds.params == MothParams() and ds.ranges == SamplingRanges() and ds.n_rows == N
        assert ds.status_counts() == {"OK": N, "FALLBACK": 0, "FAILED": 0}
    # inputs are the seed's sample, inside the Table S3 box, x0 = y0 = 0
    rx0, ru = sample_inputs(SEED, None, 0, N)
    assert np.array_equal(rx0, x0) and np.array_equal(ru, u)
    assert np.all(x0[:, [0, 2]] == 0)
    assert np.all(np.abs(x0[:, [1, 3]]) <= 1500) and np.all((u[:, 0] >= 0) & (u[:, 0] <= 44300))
    assert not os.path.exists(str(base) + ".parts") and not os.path.exists(str(base) + ".tmp")


def test_sampling_is_independent_of_slicing():
    x0, u = sample_inputs(3, None, 0, 10000)
    for a, b in ((0, 1), (4090, 4100), (8191, 8193), (123, 9999)):
        sx, su = sample_inputs(3, None, a, b)
        assert np.array_equal(sx, x0[a:b]) and np.array_equal(su, u[a:b])
    other, _ = sample_inputs(4, None, 0, 100)
    assert not np.array_equal(other, x0[:100])
    # changing one range changes only that column
    rx, ru = sample_inputs(3, SamplingRanges(tau=(0.0, 1.0)), 0, 100)
    assert np.array_equal(rx, x0[:100]) and np.array_equal(ru[:, :2], u[:100, :2])
    assert np.all((ru[:, 2] >= 0) & (ru[:, 2] <= 1))
    # into given arrays (shared memory in generate): the same numbers; wrong buffers are named
    bx, bu = np.full((4100 - 4090, 8), np.nan), np.full((10, 3), np.nan)
    rx, ru = sample_inputs(3, None, 4090, 4100, out=(bx, bu))
    assert rx is bx and ru is bu and np.array_equal(bx, x0[4090:4100]) and np.array_equal(bu, u[4090:4100])
    for bad in ((np.empty((10, 8)), np.empty((9, 3))), (np.empty((10, 8), np.float32), bu),
                (np.empty((8, 10)).T, bu)):
        with pytest.raises(ValueError, match="sample_inputs: out"):
            sample_inputs(3, None, 4090, 4100, out=bad)


def test_same_seed_identical_file_whatever_workers_and_chunks(base, tmp_path):
    out = tmp_path / "w2.h5"
    generate_dataset(out, spec(), chunk_size=37, workers=2)
    assert sha(out) == sha(base)
    # a shorter dataset is the prefix of a longer one
    short = tmp_path / "short.h5"
    generate_dataset(short, spec(n=150), chunk_size=64)
    with h5py.File(short, "r") as s, h5py.File(base, "r") as b:
        for k in ("x0", "u", "xf", "status"):
            assert np.array_equal(s[k][:], b[k][:150])


def test_fast_method_identical_file_whatever_threads_and_chunks(tmp_path):
    """The fast method's workers are threads and the file is written while the chunks are
    integrated: still the same bytes for any worker count and chunk size (chunks that do and do
    not line up with the HDF5 chunks or with the 4096-row pieces the threads take, a window of
    out-of-order results, two integrator threads per worker)."""
    n = 40000
    files = []
    for i, (workers, threads, chunk) in enumerate(((1, 1, 40000), (2, 1, 4096), (2, 1, 7000), (3, 1, 16384),
                                                   (2, 2, 5000))):
        out = tmp_path / f"fast{i}.h5"
        generate_dataset(out, DatasetSpec(n=n, seed=11), chunk_size=chunk, workers=workers, threads=threads)
        files.append(sha(out))
    assert len(set(files)) == 1
    with h5py.File(tmp_path / "fast0.h5", "r") as f:
        x0, u, xf = f["x0"][:], f["u"][:], f["xf"][:]
    rx0, ru = sample_inputs(11, None, 0, n)
    assert np.array_equal(x0, rx0) and np.array_equal(u, ru)
    assert np.array_equal(xf, simulate(rx0, ru).xf)


def test_forked_and_spawned_writer_write_the_same_file(tmp_path):
    """The streaming writer is forked (chunks handed over in shared memory) unless JAX or torch is
    loaded (then spawned, chunks through a shared file): the same bytes either way, also when the
    script is read from standard input (a spawned child cannot re-run '<stdin>').  Each run in a
    fresh interpreter, so that which modules this test process has loaded does not matter."""
    code = ("import sys\n{pre}\nfrom moth_ocp.data import DatasetSpec, generate_dataset\n"
            "assert ('jax' in sys.modules) == {jax}\n"
            "generate_dataset(sys.argv[1], DatasetSpec(n=20000, seed=12), chunk_size=3000, workers=2)\n")
    outs = []
    for name, pre, jax, stdin in (("forked", "", False, False), ("spawned", "import jax", True, False),
                                  ("spawned_from_stdin", "import jax", True, True)):
        out = tmp_path / f"{name}.h5"
        src = code.format(pre=pre, jax=jax)
        cmd = [sys.executable, "-", str(out)] if stdin else [sys.executable, "-c", src, str(out)]
        r = subprocess.run(cmd, input=src if stdin else None, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        outs.append(sha(out))
    assert len(set(outs)) == 1


def test_chunks_larger_than_the_ring_go_through_the_pipe(tmp_path, monkeypatch):
    """Work chunks too large for the shared-memory slots are pickled to the writer: same bytes."""
    ring = tmp_path / "ring.h5"
    generate_dataset(ring, DatasetSpec(n=20000, seed=12), chunk_size=3000, workers=2)
    monkeypatch.setattr(D, "ring_fits", lambda rows, slots=3: False)
    piped = tmp_path / "piped.h5"
    generate_dataset(piped, DatasetSpec(n=20000, seed=12), chunk_size=3000, workers=2)
    assert sha(ring) == sha(piped)


@pytest.mark.parametrize("victim", ["command", "writer"])
def test_fast_method_resume_after_sigkill_with_threads(tmp_path, victim):
    """SIGKILL to the command, or to its forked writer while chunks are integrated (the command may
    be waiting for a free shared-memory slot: it then stops with a message naming the writer, no
    traceback, no temp file): the journal kept, and the same command finishes the same file."""
    n, chunk = 300_000, 8192
    out = tmp_path / "out.h5"
    args = ["generate", "--n", str(n), "--seed", "5", "--out", str(out), "--chunk-size", str(chunk),
            "--workers", "2", "--quiet"]
    journal = Path(str(out) + ".parts")
    p = subprocess.Popen([sys.executable, "-m", "moth_ocp.cli", *args], cwd=tmp_path, env=_env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and p.poll() is None:
            if journal.is_dir() and len(list(journal.glob("part-*.bin"))) >= 3 and _children(p.pid):
                break
            time.sleep(0.01)
        kids = _children(p.pid)  # the fast method's workers are threads: the one child is the writer
        assert p.poll() is None and kids, f"finished before it could be interrupted: {p.communicate()}"
        if victim == "command":
            p.kill()
        else:
            for k in kids:
                os.kill(k, signal.SIGKILL)
        _, err = p.communicate(timeout=120)  # a killed command's writer exits with it (its pipes close)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert not out.exists() and journal.is_dir()
    if victim == "writer":  # the command cleaned up (a killed command's temp file: the rerun removes it)
        assert p.returncode == 2, (p.returncode, err[-2000:])
        assert "writer process was killed by SIGKILL" in err and "Traceback" not in err, err[-2000:]
        assert not list(tmp_path.glob(".out.h5.*.tmp"))
    r = subprocess.run([sys.executable, "-m", "moth_ocp.cli", *args[:-2], "1", "--quiet"], cwd=tmp_path,
                       env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    direct = tmp_path / "direct.h5"
    generate_dataset(direct, DatasetSpec(n=n, seed=5), chunk_size=50000, workers=2)
    assert sha(out) == sha(direct)
    assert not journal.exists() and not list(tmp_path.glob(".out.h5.*.tmp"))


# ----------------------------------------------------------------------------- resume
def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            pass
    return kids


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _interrupt(tmp_path, out, sig, n=2000, workers=1, min_parts=3, kids=None):
    """Start the CLI, wait until some chunks are journaled, send ``sig``; return the exit code.

    ``kids``: a list that receives the pids of the CLI's child processes at the time of the signal.
    """
    journal = Path(str(out) + ".parts")
    # SIGINT at its default in the child, as in a user's terminal: a test run started in the
    # background of a non-interactive shell inherits SIGINT ignored, and the CLI would never see it
    p = subprocess.Popen([sys.executable, "-m", "moth_ocp.cli", *cli_args(out, n=n, workers=workers)],
                         cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and p.poll() is None:
            if journal.is_dir() and len(list(journal.glob("part-*.bin"))) >= min_parts:
                break
            time.sleep(0.01)
        assert p.poll() is None, f"finished before it could be interrupted: {p.communicate()}"
        if kids is not None and os.path.isdir("/proc"):
            kids += _children(p.pid)
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return p.returncode, err.decode()


@pytest.mark.parametrize("workers", [1, 2])
def test_resume_after_sigkill_gives_identical_file(tmp_path, workers):
    n = 2000
    ref = tmp_path / "ref.h5"
    generate_dataset(ref, spec(n=n), chunk_size=500)
    out = tmp_path / "out.h5"
    kids: list[int] = []
    rc, _ = _interrupt(tmp_path, out, signal.SIGKILL, n=n, workers=workers, kids=kids)
    assert rc == -signal.SIGKILL
    if workers > 1 and os.path.isdir("/proc"):  # the orphaned workers notice and exit
        assert kids
        deadline = time.monotonic() + 20
        while any(_alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(k) for k in kids), "worker processes outlived the killed parent"
    journal = Path(str(out) + ".parts")
    assert not out.exists() and journal.is_dir()
    n_parts = len(list(journal.glob("part-*.bin")))
    assert 3 <= n_parts < n // 50
    r = subprocess.run([sys.executable, "-m", "moth_ocp.cli", *cli_args(out, n=n, workers=3 - workers)[:-1]],
                       cwd=tmp_path,
                       env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stderr and f"{n_parts} resumed" in r.stdout
    assert sha(out) == sha(ref)
    assert not journal.exists()


def test_resume_after_ctrl_c_with_workers(tmp_path):
    n = 2000
    out = tmp_path / "out.h5"
    rc, err = _interrupt(tmp_path, out, signal.SIGINT, n=n, workers=2, min_parts=2)
    assert rc == 130 and "resume" in err
    assert not out.exists()
    assert main(cli_args(out, n=n, workers=2)) == 0
    ref = tmp_path / "ref.h5"
    generate_dataset(ref, spec(n=n), chunk_size=1000)
    assert sha(out) == sha(ref)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc to find the worker processes")
def test_dead_worker_is_a_clear_error_and_resumable(tmp_path):
    n = 2000
    out = tmp_path / "out.h5"
    journal = Path(str(out) + ".parts")
    p = subprocess.Popen([sys.executable, "-m", "moth_ocp.cli", *cli_args(out, n=n, workers=2)],
                         cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and p.poll() is None:
            if journal.is_dir() and len(list(journal.glob("part-*.bin"))) >= 2:
                break
            time.sleep(0.01)
        workers = [k for k in _children(p.pid) if b"spawn_main" in _cmdline(k)]
        assert workers and p.poll() is None
        os.kill(workers[0], signal.SIGKILL)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 2 and "worker process died" in err.decode()
    assert main(cli_args(out, n=n)) == 0
    ref = tmp_path / "ref.h5"
    generate_dataset(ref, spec(n=n), chunk_size=1000)
    assert sha(out) == sha(ref)


class _Stop(KeyboardInterrupt):
    pass


def _partial_journal(monkeypatch, out, s, chunk=100):
    """Run a job up to (not including) the final rename of the file, leaving its full journal
    (the file is written while the chunks are integrated; the rename is the last step)."""
    def boom(*a, **k):
        raise _Stop

    monkeypatch.setattr(D, "commit_file", boom)
    with pytest.raises(_Stop):
        generate_dataset(out, s, chunk_size=chunk)
    monkeypatch.undo()
    assert Path(str(out) + ".parts").is_dir()


def test_resume_repairs_leftovers_and_kill_during_assembly(base, tmp_path, monkeypatch):
    out = tmp_path / "out.h5"
    _partial_journal(monkeypatch, out, spec())
    journal = Path(str(out) + ".parts")
    parts = sorted(journal.glob("part-*.bin"))
    parts[2].unlink()  # a chunk that was never finished
    (journal / "part-00000003.bin.tmp").write_bytes(b"half a file")  # killed mid-write
    Path(str(out) + ".tmp").write_bytes(b"half an HDF5 file")  # killed mid-assembly (older name)
    (tmp_path / ".out.h5.abcd1234.tmp").write_bytes(b"half an HDF5 file")  # killed mid-assembly
    res = generate_dataset(out, spec(), chunk_size=100)
    assert res.chunks_computed == 1 and res.chunks_resumed == len(parts) - 1
    assert sha(out) == sha(base)
    assert not journal.exists() and not Path(str(out) + ".tmp").exists()
    assert not list(tmp_path.glob(".out.h5.*.tmp"))


def test_damaged_journal_parts_are_recomputed(base, tmp_path, monkeypatch):
    """A part with a flipped byte (checksum), one cut short and one of another job are each
    reported and computed again; the file is the same as an uninterrupted run's."""
    out = tmp_path / "out.h5"
    _partial_journal(monkeypatch, out, spec())
    parts = sorted(Path(str(out) + ".parts").glob("part-*.bin"))
    blob = bytearray(parts[0].read_bytes())
    blob[-100] ^= 0x01  # inside xf
    parts[0].write_bytes(bytes(blob))
    parts[1].write_bytes(parts[1].read_bytes()[:-7])
    parts[2].write_bytes(parts[3].read_bytes())  # another chunk's rows under this name
    logs: list[str] = []
    res = generate_dataset(out, spec(), chunk_size=100, log=logs.append)
    assert res.chunks_computed == 3 and res.chunks_resumed == len(parts) - 3
    text = "\n".join(logs)
    assert "checksum" in text and "truncated" in text and "does not belong" in text
    assert sha(out) == sha(base)


def test_finished_chunks_counts_the_parts_by_name(tmp_path, monkeypatch):
    """What the service shows as a job's progress: the chunks whose part is in the journal, in
    either format, below the job's chunk count; other names and a missing journal count nothing."""
    out = tmp_path / "out.h5"
    _partial_journal(monkeypatch, out, spec())
    journal = Path(str(out) + ".parts")
    assert finished_chunks(str(journal), 6) == set(range(6))
    (journal / "part-00000000.bin").rename(journal / "part-00000000.npz")
    for junk in ("part-abcdefgh.bin", "part-00000009.bin", "part-00000001.bin.tmp", "ring.tmp"):
        (journal / junk).write_bytes(b"x")
    assert finished_chunks(str(journal), 6) == set(range(6))
    assert finished_chunks(str(journal), 3) == {0, 1, 2}
    assert finished_chunks(str(tmp_path / "missing.parts"), 6) == set()


def test_journal_parts_of_the_earlier_npz_format_resume(base, tmp_path, monkeypatch):
    """A job interrupted under the earlier journal format (part-N.npz) resumes from those parts."""
    out = tmp_path / "out.h5"
    _partial_journal(monkeypatch, out, spec())
    journal = Path(str(out) + ".parts")
    parts = sorted(journal.glob("part-*.bin"))
    with h5py.File(base) as f:  # the rows of an uninterrupted run
        xf, status = f["xf"][:], f["status"][:]
    for p in parts[:3]:  # rewrite three parts as the earlier version did
        blob = p.read_bytes()
        r0, r1 = np.frombuffer(blob, dtype="<i8", count=2, offset=16)
        manifest = np.frombuffer(blob, dtype=np.uint8, count=32, offset=40)
        digest = np.frombuffer(blob, dtype=np.uint8, count=32, offset=72)
        with open(journal / (p.name[:-4] + ".npz"), "wb") as fh:
            np.savez(fh, rows=np.array([r0, r1], dtype=np.int64), xf=xf[r0:r1], status=status[r0:r1],
                     digest=digest, manifest=manifest)
        p.unlink()
    res = generate_dataset(out, spec(), chunk_size=100)
    assert res.chunks_computed == 0 and res.chunks_resumed == len(parts)
    assert sha(out) == sha(base)


def test_killed_after_rename_before_cleanup(base, tmp_path, monkeypatch):
    out = tmp_path / "out.h5"
    monkeypatch.setattr(D.shutil, "rmtree", lambda *a, **k: None)
    generate_dataset(out, spec(), chunk_size=100)
    monkeypatch.undo()
    assert Path(str(out) + ".parts").is_dir()
    res = generate_dataset(out, spec(), chunk_size=100)  # the same command again: just finishes
    assert res.already_complete and not Path(str(out) + ".parts").exists()
    assert sha(out) == sha(base)


def test_resume_with_other_settings_is_refused(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out.h5"
    _partial_journal(monkeypatch, out, spec(n=300))
    with pytest.raises(ValueError, match="seed"):
        generate_dataset(out, spec(n=300, seed=SEED + 1), chunk_size=100)
    with pytest.raises(ValueError, match="chunk_size"):
        generate_dataset(out, spec(n=300), chunk_size=50)
    assert main(cli_args(out, n=300, chunk=100, extra=["--param", "K=20000"])) == 2
    assert "other settings" in capsys.readouterr().err
    res = generate_dataset(out, spec(n=300, seed=SEED + 1), chunk_size=100, overwrite=True)
    assert res.chunks_resumed == 0
    with open_dataset(out) as ds:
        assert ds.seed == SEED + 1


def test_existing_output_needs_overwrite(tmp_path, capsys):
    out = tmp_path / "o.h5"
    assert main(cli_args(out, n=50)) == 0
    before = sha(out)
    assert main(cli_args(out, n=50)) == 2
    assert "already exists" in capsys.readouterr().err and sha(out) == before
    assert main(cli_args(out, n=60, extra=["--overwrite"])) == 0
    with pytest.raises(FileExistsError, match=r"pass overwrite=True to replace") as e:  # library wording
        generate_dataset(out, spec(n=60))
    assert "--overwrite" not in str(e.value)
    with open_dataset(out) as ds:
        assert ds.n_rows == 60


def test_progress_bar_and_log(tmp_path, capsys):
    msgs = []
    generate_dataset(tmp_path / "p.h5", spec(n=30), chunk_size=10, progress=True, log=msgs.append)
    err = capsys.readouterr().err
    assert "integrating" in err and "writing" in err and "30" in err


def test_overrides_recorded(tmp_path):
    out = tmp_path / "o.h5"
    extra = ["--scale", "1.5", "--param", "g=981", "--range", "tau=-10,10"]
    assert main(cli_args(out, n=40, extra=extra)) == 0
    with open_dataset(out) as ds:
        assert ds.params == MothParams().scaled(1.5).replace(g=981.0)
        assert ds.ranges.tau == (-10.0, 10.0)
        assert np.all(np.abs(ds.u[:, 2]) <= 10)
    assert validate_dataset(out).ok


# ----------------------------------------------------------------------------- validate
def test_validate_good_and_bad(base, tmp_path, capsys):
    assert main(["validate", str(base), "--check", "5"]) == 0
    out = capsys.readouterr().out
    assert "OK" in out and f"rows: {N}" in out and "max scaled error" in out and "x0.xdot" in out
    bad = tmp_path / "bad.h5"
    shutil.copy(base, bad)
    with h5py.File(bad, "r+") as f:
        f["xf"][17, 3] = np.nan
        f["u"][40, 0] = -5.0
    rep = validate_dataset(bad)
    assert not rep.ok
    text = " | ".join(rep.problems)
    assert "row 17, column xf.ydot" in text and "row 40, column u.F" in text
    assert main(["validate", str(bad)]) == 1
    assert "INVALID" in capsys.readouterr().out


def test_validate_detects_wrong_final_states(base, tmp_path):
    bad = tmp_path / "bad.h5"
    shutil.copy(base, bad)
    with h5py.File(bad, "r+") as f:
        xf = f["xf"][:]
        xf[:, 1] *= 1.01
        f["xf"][:] = xf
    rep = validate_dataset(bad, check_rows=5)
    assert not rep.ok and rep.max_scaled_error > 1e-3 and "re-integration" in rep.problems[-1]


# ----------------------------------------------------------------------------- the reader
@pytest.fixture(scope="module")
def with_failed(base, tmp_path_factory) -> Path:
    """The base file with rows 5 and 550 marked FAILED (xf NaN), as the integrator writes them."""
    p = tmp_path_factory.mktemp("failed") / "failed.h5"
    shutil.copy(base, p)
    with h5py.File(p, "r+") as f:
        for r in (5, 550):
            f["status"][r] = 2
            f["xf"][r] = np.nan
        f.attrs["status_counts"] = json.dumps({"OK": N - 2, "FALLBACK": 0, "FAILED": 2})
    return p


def test_reader_splits_and_scalers(with_failed, tmp_path):
    d = load_network_data(with_failed, test_fraction=0.1, val_fraction=0.2)
    assert d.n_excluded == 2 and d.n_rows == N
    M = N - 2
    n_test = round(M * 0.1)
    n_val = round((M - n_test) * 0.2)
    assert len(d.idx_test) == n_test and len(d.idx_val) == n_val
    assert len(d.idx_train) == M - n_test - n_val
    allidx = np.concatenate([d.idx_train, d.idx_val, d.idx_test])
    assert np.array_equal(allidx, np.setdiff1d(np.arange(N), [5, 550]))  # file order, FAILED excluded
    assert d.X_train.shape == (len(d.idx_train), 10) and d.Y_test.shape == (n_test, 7)
    assert d.X_train.dtype == np.float32
    assert d.input_names[0] == "xdot_i" and d.output_names[0] == "Fx"
    # scalers are fitted on the training rows only
    x0, u, xf = d.raw("train")
    assert np.all(np.isfinite(xf))
    xs = MinMaxScaler.fit(network_inputs(x0, xf))
    ys = MinMaxScaler.fit(network_outputs(u, xf))
    assert np.array_equal(xs.lo, d.x_scaler.lo) and np.array_equal(ys.hi, d.y_scaler.hi)
    varying = d.x_scaler.hi > d.x_scaler.lo
    assert np.allclose(d.X_train[:, varying].min(0), -0.5) and np.allclose(d.X_train[:, varying].max(0), 0.5)
    x0t, ut, xft = d.raw("test")
    np.testing.assert_allclose(d.X_test, d.x_scaler.transform(network_inputs(x0t, xft)), atol=1e-6)
    np.testing.assert_allclose(d.Y_test, d.y_scaler.transform(network_outputs(ut, xft)), atol=1e-6)
    # save / load without pickle
    sp = tmp_path / "scalers.json"
    d.save_scalers(sp)
    lx, ly = load_scalers(sp)
    assert np.array_equal(lx.lo, d.x_scaler.lo) and np.array_equal(ly.hi, d.y_scaler.hi)
    json.loads(sp.read_text())
    # max_rows and float64
    d2 = load_network_data(with_failed, max_rows=100, dtype=np.float64)
    assert d2.n_rows == 100 and d2.n_excluded == 1 and d2.X_train.dtype == np.float64
    assert d2.idx_test.max() == 99


def test_reader_rejects_nonfinite_certified_row(base, tmp_path):
    p = tmp_path / "nan.h5"
    shutil.copy(base, p)
    with h5py.File(p, "r+") as f:
        f["xf"][123, 6] = np.inf
    with pytest.raises(ValueError, match=r"row 123, xf column 6 \(phi\)"):
        load_network_data(p)


def test_reader_bad_arguments(base, tmp_path):
    with pytest.raises(ValueError, match="test_fraction"):
        load_network_data(base, test_fraction=1.0)
    with pytest.raises(ValueError, match="val_fraction"):
        load_network_data(base, val_fraction=-0.1)
    with pytest.raises(ValueError, match="max_rows"):
        load_network_data(base, max_rows=0)
    with pytest.raises(TypeError, match="dtype"):
        load_network_data(base, dtype=np.int32)
    with pytest.raises(FileNotFoundError):
        load_scalers(tmp_path / "none.json")
    (tmp_path / "x.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a moth_ocp scaler"):
        load_scalers(tmp_path / "x.json")


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("extra, message", [
    (["--n", "0"], "--n must be a positive"),
    (["--n", "-5"], "--n must be a positive"),
    (["--chunk-size", "0"], "--chunk-size must be >= 1"),
    (["--workers", "0"], "--workers must be >= 1"),
    (["--param", "gravity=980"], "unknown parameter 'gravity'"),
    (["--param", "g"], "expected NAME=VALUE"),
    (["--param", "g=abc"], "not a number"),
    (["--param", "g=nan"], "MothParams.g must be finite"),
    (["--param", "L1=-1"], "MothParams.L1 must be > 0"),
    (["--scale", "0"], "scale factor s must be > 0"),
    (["--range", "tau=5,1"], "SamplingRanges.tau: low 5.0 > high 1.0"),
    (["--range", "tau=1"], "two numbers"),
    (["--range", "speed=1,2"], "unknown range 'speed'"),
    (["--range", "F=-1,2"], "force magnitude cannot be negative"),
    (["--range", "xdot=0,inf"], "SamplingRanges.xdot must be finite"),
    (["--rtol", "nan"], "DatasetSpec.rtol must be in"),
    (["--seed", "-1"], "--seed must be >= 0"),
])
def test_generate_bad_input(tmp_path, capsys, extra, message):
    out = tmp_path / "o.h5"
    assert main(cli_args(out, n=10) + extra) == 2
    err = capsys.readouterr().err
    assert "moth-ocp generate: error:" in err and message in err, err
    assert not out.exists() and not Path(str(out) + ".parts").exists()


def test_generate_missing_directory(tmp_path, capsys):
    out = tmp_path / "nope" / "o.h5"
    assert main(cli_args(out, n=10)) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and str(tmp_path / "nope") in err


def test_library_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="DatasetSpec.n"):
        DatasetSpec(n=0)
    with pytest.raises(TypeError, match="DatasetSpec.n"):
        DatasetSpec(n=1.5)
    with pytest.raises(ValueError, match="DatasetSpec.method"):
        DatasetSpec(n=1, method="rk4")
    with pytest.raises(TypeError, match="DatasetSpec.params"):
        DatasetSpec(n=1, params={"g": 980})
    with pytest.raises(ValueError, match="chunk_size"):
        generate_dataset(tmp_path / "a.h5", spec(n=5), chunk_size=-1)
    with pytest.raises(TypeError, match="spec"):
        generate_dataset(tmp_path / "a.h5", 5)
    with pytest.raises(ValueError, match="is a directory"):
        generate_dataset(tmp_path, spec(n=5))


def test_fast_method_unavailable_is_a_clear_error(tmp_path):
    try:
        from moth_ocp.integrate import compile_kernel  # noqa: F401
    except ImportError:
        with pytest.raises(ValueError, match="'fast' is unavailable"):
            generate_dataset(tmp_path / "a.h5", DatasetSpec(n=5, method="fast"))
    else:
        generate_dataset(tmp_path / "a.h5", DatasetSpec(n=50, method="fast"), chunk_size=20)
        assert validate_dataset(tmp_path / "a.h5", check_rows=10).ok


def _h5(path, **attrs):
    with h5py.File(path, "w") as f:
        for k, v in attrs.items():
            f.attrs[k] = v
    return path


def test_foreign_and_broken_files(base, tmp_path, capsys):
    with pytest.raises(FileNotFoundError):
        open_dataset(tmp_path / "missing.h5")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        open_dataset(junk)
    with pytest.raises(ValueError, match="not a moth_ocp dataset"):
        open_dataset(_h5(tmp_path / "foreign.h5", format="something.else"))
    with pytest.raises(ValueError, match="format_version"):
        open_dataset(_h5(tmp_path / "v9.h5", format="moth_ocp.dataset", format_version=9))
    with pytest.raises(ValueError, match="missing dataset"):
        open_dataset(_h5(tmp_path / "empty.h5", format="moth_ocp.dataset", format_version=1))
    wrong = tmp_path / "wrong.h5"
    shutil.copy(base, wrong)
    with h5py.File(wrong, "r+") as f:
        del f["u"]
        f["u"] = np.zeros((N, 2))
    with pytest.raises(ValueError, match=r"'u' has shape \(600, 2\), expected \(600, 3\)"):
        open_dataset(wrong)
    wrongt = tmp_path / "wrongt.h5"
    shutil.copy(base, wrongt)
    with h5py.File(wrongt, "r+") as f:
        del f["status"]
        f["status"] = np.zeros(N, dtype=np.float32)
    with pytest.raises(ValueError, match="'status'"):
        load_network_data(wrongt)
    for p in (junk, tmp_path / "foreign.h5", wrong):
        assert main(["validate", str(p)]) == 2
        assert "moth-ocp validate: error:" in capsys.readouterr().err


def test_save_scalers_checks(tmp_path):
    s = MinMaxScaler(np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="columns"):
        save_scalers(tmp_path / "s.json", s, s)
    with pytest.raises(TypeError, match="x_scaler"):
        save_scalers(tmp_path / "s.json", None, s)
