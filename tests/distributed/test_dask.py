"""Scale-out on a real dask.distributed cluster of separate processes on loopback.

The cluster-built dataset is byte-identical to the local one; a worker process SIGKILLed in the
middle of a job costs only its chunk (the job completes, every chunk stored once, same file).
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                     dashboard_address=None, silence_logs=logging.ERROR)
    try:
        yield c
    finally:
        c.close()


def _parts(journal: str) -> int:
    try:
        return sum(f.startswith("part-") and f.endswith(".bin") for f in os.listdir(journal))
    except OSError:
        return 0


def test_cluster_output_identical(cluster, tmp_path):
    from moth_ocp.data import DatasetSpec, generate_dataset

    spec = DatasetSpec(n=20000, seed=3)
    res = generate_dataset(tmp_path / "dask.h5", spec, chunk_size=2000, scheduler=cluster.scheduler_address)
    assert res.chunks_computed == 10 and res.n_rows == 20000
    generate_dataset(tmp_path / "local.h5", spec, chunk_size=5000, workers=1)
    assert (tmp_path / "dask.h5").read_bytes() == (tmp_path / "local.h5").read_bytes()


def test_cli_scheduler_option(cluster, tmp_path):
    from moth_ocp.data import DatasetSpec, generate_dataset

    out = tmp_path / "cli.h5"
    r = subprocess.run([sys.executable, "-m", "moth_ocp.cli", "generate", "--n", "6000", "--seed", "4",
                        "--chunk-size", "1000", "--scheduler", cluster.scheduler_address, "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    generate_dataset(tmp_path / "local.h5", DatasetSpec(n=6000, seed=4), workers=1)
    assert out.read_bytes() == (tmp_path / "local.h5").read_bytes()


def test_worker_killed_mid_job(cluster, tmp_path):
    """SIGKILL one worker process while chunks are in flight: the job still completes, same file."""
    from distributed import Client

    from moth_ocp.data import DatasetSpec, generate_dataset

    spec = DatasetSpec(n=1600, seed=2, method="reference")  # ~0.2 s per 100-row chunk and core
    out = tmp_path / "killed.h5"
    with Client(cluster) as client:
        before = client.run(os.getpid)
        result, error = {}, []

        def job():
            try:
                result["r"] = generate_dataset(out, spec, chunk_size=100, scheduler=cluster.scheduler_address)
            except BaseException as e:  # reported below
                error.append(e)

        th = threading.Thread(target=job)
        th.start()
        journal = str(out) + ".parts"
        deadline = time.monotonic() + 60
        while _parts(journal) < 2 and th.is_alive() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert th.is_alive() and _parts(journal) < 16, "the job finished before a worker could be killed"
        victim = sorted(before.values())[0]
        os.kill(victim, signal.SIGKILL)
        th.join(120)
        assert not th.is_alive() and not error, error
        after = client.run(os.getpid)
    assert victim not in after.values()  # the nanny started a fresh worker process
    r = result["r"]
    assert r.chunks_computed == 16 and r.chunks_resumed == 0 and sum(r.counts.values()) == 1600
    generate_dataset(tmp_path / "local.h5", spec, chunk_size=800, workers=1)
    assert out.read_bytes() == (tmp_path / "local.h5").read_bytes()


def test_resume_local_journal_on_cluster(cluster, tmp_path, monkeypatch):
    """A job interrupted locally resumes on the cluster (the journal is the same) to the same file."""
    from moth_ocp.data import generation as D

    spec = D.DatasetSpec(n=8000, seed=9)
    out = tmp_path / "mixed.h5"
    calls = []
    real = D._write_part

    def fail_after_three(*a, **k):
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(a[1])
        return real(*a, **k)

    monkeypatch.setattr(D, "_write_part", fail_after_three)
    with pytest.raises(KeyboardInterrupt):
        D.generate_dataset(out, spec, chunk_size=1000, workers=1)
    monkeypatch.setattr(D, "_write_part", real)
    res = D.generate_dataset(out, spec, chunk_size=1000, scheduler=cluster.scheduler_address)
    assert res.chunks_resumed == 3 and res.chunks_computed == 5
    D.generate_dataset(tmp_path / "local.h5", spec, workers=1)
    assert out.read_bytes() == (tmp_path / "local.h5").read_bytes()


def test_service_jobs_on_cluster(cluster, tmp_path):
    """`moth-ocp serve --scheduler ADDR`: a dataset job's chunks run on the cluster; same file."""
    httpx = pytest.importorskip("httpx")
    pytest.importorskip("fastapi")
    sys.path.insert(0, str(ROOT))
    from benchmarks.service_load import free_port, start_server
    from moth_ocp.data import DatasetSpec, generate_dataset

    port = free_port()
    proc = start_server(str(tmp_path / "data"), port, ["--compute-workers", "1", "--scheduler",
                                                        cluster.scheduler_address])
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60.0) as c:
            job = c.post("/datasets", json={"n": 9000, "seed": 5, "chunk_size": 1000}).json()
            deadline = time.monotonic() + 120
            while (j := c.get(f"/datasets/{job['id']}").json())["state"] not in ("done", "failed"):
                assert time.monotonic() < deadline, j
                time.sleep(0.2)
            assert j["state"] == "done", j
            body = c.get(j["file_url"]).content
    finally:
        proc.terminate()
        proc.wait(30)
    generate_dataset(tmp_path / "local.h5", DatasetSpec(n=9000, seed=5), workers=1)
    assert body == (tmp_path / "local.h5").read_bytes()


NET = ["--hidden", "8,8", "--batch-size", "32", "--max-epochs", "1"]


def _h5_arrays(path) -> dict:
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset)
                     else None)
    return out


def test_montecarlo_on_cluster(cluster, tmp_path):
    """`moth-ocp montecarlo --scheduler ADDR`: batches run on the workers; results equal the local run."""
    import numpy as np

    from moth_ocp.cli import main
    from moth_ocp.data import DatasetSpec, generate_dataset

    data = tmp_path / "d.h5"
    generate_dataset(data, DatasetSpec(n=500, seed=3, method="reference", rtol=1e-8, atol=1e-8),
                     chunk_size=500)
    args = ["montecarlo", "--data", str(data), "--networks", "3", "--parallel", "2", "--seed", "1",
            "--schedule", "0.5,0.9", *NET]
    assert main([*args, "--out", str(tmp_path / "local")]) == 0
    assert main([*args, "--out", str(tmp_path / "dask"), "--scheduler", cluster.scheduler_address]) == 0
    names = sorted(p.name for p in (tmp_path / "local").glob("batch_*.h5"))
    assert names == ["batch_00000.h5", "batch_00001.h5"]
    assert sorted(p.name for p in (tmp_path / "dask").glob("batch_*.h5")) == names
    for name in names:
        a, b = _h5_arrays(tmp_path / "local" / name), _h5_arrays(tmp_path / "dask" / name)
        assert sorted(a) == sorted(b) and "loss/val" in a
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{name}: {k}")
