"""The HTTP service, run for real: `moth-ocp serve` in a subprocess on 127.0.0.1, called over HTTP.

Covers every endpoint, bad inputs (shape, finiteness, range, caps, body size, auth), a SIGKILL of
the server in the middle of a dataset job (the restarted server finishes it, byte-identical to a
direct generate_dataset), and a short bounded load test (10 clients, 5 s, zero errors).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

httpx = pytest.importorskip("httpx")
pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from benchmarks.service_load import free_port, start_server  # noqa: E402

TOKEN = "test-token-0123456789abcdef"


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """A server with small caps: 500 rows per /simulate, 1 MiB bodies, n <= 100000 per dataset."""
    d = tmp_path_factory.mktemp("svc")
    port = free_port()
    log = open(d / "server.log", "wb")  # noqa: SIM115
    args = ["--compute-workers", "1", "--max-rows", "500", "--max-body-mb", "1",
            "--max-dataset-rows", "100000"]
    proc = start_server(str(d / "data"), port, args, log=log)
    try:
        yield {"url": f"http://127.0.0.1:{port}", "dir": d / "data", "tmp": d}
    finally:
        _stop(proc)
        log.close()


@pytest.fixture
def client(server):
    with httpx.Client(base_url=server["url"], timeout=120.0) as c:
        yield c


def _box(n, seed=0):
    from moth_ocp import SamplingRanges

    rng = np.random.default_rng(seed)
    r = SamplingRanges()
    (slo, shi), (clo, chi) = r.state_bounds(), r.control_bounds()
    return rng.uniform(slo, shi, (n, 8)), rng.uniform(clo, chi, (n, 3))


def _wait_job(c, job_id, timeout=120.0, until=lambda j: j["state"] in ("done", "failed")):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        j = c.get(f"/datasets/{job_id}").json()
        if until(j):
            return j
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} did not get there in {timeout} s: {j}")


# ---------------------------------------------------------------------------------------------
def test_health_and_openapi(client):
    h = client.get("/health")
    assert h.status_code == 200 and h.json()["status"] == "ok"
    spec = client.get("/openapi.json").json()
    for path in ("/simulate", "/inverse", "/datasets", "/datasets/{job_id}", "/datasets/{job_id}/file",
                 "/health"):
        assert path in spec["paths"], path
    assert "SimulateRequest" in spec["components"]["schemas"]
    index = client.get("/").json()  # a first visit to the bare address says where to look
    assert index["service"] == "moth_ocp" and index["docs"] == "/docs" and index["version"]
    served = {(e["method"], e["path"]) for e in index["endpoints"]}
    assert {("POST", "/simulate"), ("POST", "/inverse"), ("GET", "/datasets/{job_id}/file"),
            ("DELETE", "/datasets/{job_id}")} <= served
    assert {p for _, p in served} == set(spec["paths"]) - {"/"}


def test_simulate_matches_library(client):
    from moth_ocp import simulate

    x0, u = _box(16, seed=3)
    r = client.post("/simulate", json={"x0": x0.tolist(), "u": u.tolist()})
    assert r.status_code == 200, r.text
    doc = r.json()
    ref = simulate(x0, u, workers=1)
    np.testing.assert_allclose(np.array(doc["xf"], dtype=float), ref.xf, rtol=1e-12, atol=0)
    assert doc["status"] == ref.status.tolist() and doc["counts"]["OK"] + doc["counts"]["FALLBACK"] == 16


@pytest.mark.parametrize("body, status, words", [
    ({"x0": [[0, 1, 0, 0, 1, 0, 4, 0]], "u": [[1e4, 1.0, float("nan")]]}, 422, ["u: row 0, column 2 (tau)",
                                                                               "not finite"]),
    ({"x0": [[0, 1, 0, 0, 1, 0, 4]], "u": [[1e4, 1.0, 0]]}, 422, ["x0: row 0 has 7 values, expected 8"]),
    ({"x0": [[0] * 8, [0] * 8], "u": [[1e4, 1.0, 0]]}, 422, ["u: has 1 rows but x0 has 2"]),
    ({"x0": [[0] * 8], "u": [[-5, 1.0, 0]]}, 422, ["u: row 0, column 0 (F)", "outside the accepted range"]),
    ({"x0": [[0, 1e9, 0, 0, 0, 0, 0, 0]], "u": [[0, 0, 0]]}, 422, ["x0: row 0, column 1 (xdot)"]),
    ({"x0": [], "u": []}, 422, ["x0: empty batch"]),
    ({"x0": [[0] * 8] * 501, "u": [[0, 0, 0]] * 501}, 413, ["501 rows exceed the limit of 500"]),
    ({"x0": [[0] * 8], "u": [[0, 0, 0]], "method": "rk4"}, 422, ["method"]),
    ({"x0": [[0] * 8], "u": [[0, 0, 0]], "extra": 1}, 422, ["extra", "not permitted"]),
    ({"x0": [["a"] * 8], "u": [[0, 0, 0]]}, 422, ["x0.0.0"]),
])
def test_simulate_bad_inputs(client, body, status, words):
    r = client.post("/simulate", content=json.dumps(body), headers={"content-type": "application/json"})
    assert r.status_code == status, r.text
    err = r.json()["error"]
    for w in words:
        assert w in err, (w, err)


def test_malformed_json_and_body_limit(client, server):
    r = client.post("/simulate", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422 and "JSON" in r.json()["error"]
    big = b'{"x0": [' + b"[0,0,0,0,0,0,0,0]," * 70000 + b'[0,0,0,0,0,0,0,0]], "u": []}'  # ~1.3 MB
    r = client.post("/simulate", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "exceeds the limit" in r.json()["error"]

    def stream():  # chunked transfer: no Content-Length, the middleware counts the bytes
        for i in range(0, len(big), 65536):
            yield big[i:i + 65536]

    try:
        r = httpx.post(server["url"] + "/simulate", content=stream(),
                       headers={"content-type": "application/json"}, timeout=30.0)
    except httpx.HTTPError as e:  # the server may close before the client finishes sending
        pytest.fail(f"no 413 answer for a streamed oversized body: {e!r}")
    assert r.status_code == 413, r.text
    assert client.get("/health").status_code == 200


def _make_network(path: Path) -> dict:
    from nets import MLPParams, save_networks

    rng = np.random.default_rng(5)
    sizes = (10, 6, 7)
    W = tuple(rng.normal(0, 0.3, (2, a, b)).astype(np.float32)
              for a, b in zip(sizes[:-1], sizes[1:], strict=True))
    B = tuple(rng.normal(0, 0.1, (2, b)).astype(np.float32) for b in sizes[1:])
    xs = {"lo": [-1500, -1500, 0, 0, -25, -25, -30, -30, -1, -1],
          "hi": [1500, 1500, 7, 7, 25, 25, 30, 30, 8, 8]}
    ys = {"lo": [-44300, -44300, -1e5, -2000, -2000, -200, -200],
          "hi": [44300, 44300, 1e5, 2000, 2000, 200, 200]}
    meta = {"mlp": {"sizes": list(sizes), "activation": "tanh", "init": "normal", "init_scale": 0.2,
                    "bias_init": 0.0}, "data": {"x_scaler": xs, "y_scaler": ys}}
    save_networks(path, MLPParams(W, B), None, meta)
    return {"W": W, "B": B, "xs": xs, "ys": ys}


def test_inverse_network(client, server):
    from moth_ocp import MinMaxScaler, controls_from_outputs, network_inputs

    net = _make_network(server["dir"] / "networks" / "tiny.h5")
    assert "tiny.h5" in client.get("/networks").json()["networks"]
    x0, _ = _box(5, seed=8)
    target = np.column_stack([np.linspace(-2, 2, 5), np.linspace(-1, 1, 5), x0[:, 4], x0[:, 6]])
    r = client.post("/inverse", json={"x0": x0.tolist(), "target": target.tolist(), "solver": "network",
                                      "network": "tiny", "network_index": 1})
    assert r.status_code == 200, r.text
    doc = r.json()
    xf = np.zeros((5, 8))
    xf[:, [0, 2, 4, 6]] = target
    h = MinMaxScaler(np.array(net["xs"]["lo"]), np.array(net["xs"]["hi"])).transform(network_inputs(x0, xf))
    h = np.tanh(h @ net["W"][0][1].astype(float) + net["B"][0][1])
    h = h @ net["W"][1][1].astype(float) + net["B"][1][1]
    want = controls_from_outputs(MinMaxScaler(np.array(net["ys"]["lo"]), np.array(net["ys"]["hi"]))
                                 .inverse_transform(h))
    np.testing.assert_allclose(np.array(doc["controls"]), want, rtol=1e-9, atol=1e-9)
    assert len(doc["residual"]) == 5 and doc["solver"] == "network" and "success" not in doc
    # bad requests
    bad = client.post("/inverse", json={"x0": x0.tolist(), "target": target.tolist(), "solver": "network",
                                        "network": "nope"})
    assert bad.status_code == 404 and "nope" in bad.json()["error"]
    bad = client.post("/inverse", json={"x0": x0.tolist(), "target": target.tolist(), "solver": "network"})
    assert bad.status_code == 422 and "network: required" in bad.json()["error"]
    bad = client.post("/inverse", json={"x0": x0.tolist(), "target": target.tolist(), "solver": "network",
                                        "network": "../jobs.sqlite"})
    assert bad.status_code == 422 and "not a valid name" in bad.json()["error"]
    bad = client.post("/inverse", json={"x0": x0.tolist(), "target": target[:, :3].tolist()})
    assert bad.status_code == 422 and "target: row 0 has 3 values, expected 4" in bad.json()["error"]
    bad = client.post("/inverse", json={"x0": x0.tolist(), "target": target.tolist(), "solver": "network",
                                        "network": "tiny", "network_index": 2})
    assert bad.status_code == 422 and "network_index 2" in bad.json()["error"]


def test_inverse_optimizer(client, server):
    from moth_ocp import simulate

    x0, _ = _box(1, seed=11)
    u = np.array([[30000.0, 1.5, 2000.0]])
    xf = simulate(x0, u, method="reference").xf
    target = xf[:, [0, 2, 4, 6]]
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", httpx.post(
        server["url"] + "/inverse", json={"x0": x0.tolist(), "target": target.tolist()}, timeout=120.0)))
    th.start()
    slowest = 0.0
    while th.is_alive():  # /health answers while the optimizer runs in the compute pool
        t = time.perf_counter()
        assert client.get("/health").status_code == 200
        slowest = max(slowest, time.perf_counter() - t)
        time.sleep(0.05)
    th.join()
    assert slowest < 2.0, slowest
    r = out["r"]
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["solver"] == "optimizer" and doc["success"] == [True], doc
    assert doc["residual"][0] < 1e-6
    got = simulate(x0, np.array(doc["controls"]), method="reference").xf[:, [0, 2, 4, 6]]
    np.testing.assert_allclose(got, target, atol=1e-6)


def test_dataset_job_roundtrip(client, server, tmp_path):
    from moth_ocp.data import DatasetSpec, generate_dataset

    r = client.post("/datasets", json={"n": 5000, "seed": 7, "chunk_size": 1024})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["state"] in ("queued", "running") and len(job["id"]) == 16
    j = _wait_job(client, job["id"])
    assert j["state"] == "done", j
    assert j["progress"]["fraction"] == 1.0 and sum(j["counts"].values()) == 5000
    f = client.get(j["file_url"])
    assert f.status_code == 200 and f.headers["content-type"] == "application/x-hdf5"
    direct = tmp_path / "direct.h5"
    generate_dataset(direct, DatasetSpec(n=5000, seed=7))
    assert f.content == direct.read_bytes()
    assert any(x["id"] == job["id"] for x in client.get("/datasets", params={"limit": 1000}).json()["jobs"])
    # bad requests
    assert client.get("/datasets/0123456789abcdef").status_code == 404
    assert client.get("/datasets/..%2Fjobs").status_code == 404
    r = client.post("/datasets", json={"n": 200000})
    assert r.status_code == 413 and "limit of 100000" in r.json()["error"], r.text
    for body, words in [({"n": 0}, "n: Input should be greater than or equal to 1"),
                        ({"n": 10, "ranges": {"speed": [0, 1]}}, "ranges: SamplingRanges has no field"),
                        ({"n": 10, "ranges": {"F": [-5, 1]}}, "ranges: SamplingRanges.F"),
                        ({"n": 10, "params": {"K": -1}}, "params:"),
                        ({"n": 10, "rtol": 2}, "rtol")]:
        r = client.post("/datasets", json=body)
        assert r.status_code == 422 and words in r.json()["error"], (body, r.text)


def test_refuses_public_address_without_token(tmp_path):
    r = subprocess.run([sys.executable, "-m", "moth_ocp.cli", "serve", "--host", "0.0.0.0", "--data-dir",
                        str(tmp_path)], capture_output=True, text=True, timeout=60,
                       env={k: v for k, v in os.environ.items() if k != "MOTH_OCP_TOKEN"})
    assert r.returncode == 2 and "without a bearer token" in r.stderr


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (not yet reaped) counts as gone
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    if int(fh.read().split(")")[-1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, ValueError, IndexError):
                pass
    return out


def test_restart_mid_job(tmp_path):
    """SIGKILL the server while a job runs; the restarted server resumes it to the identical file."""
    from moth_ocp.data import DatasetSpec, generate_dataset

    data = tmp_path / "data"
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = {"MOTH_OCP_TOKEN": TOKEN}
    auth = {"authorization": f"Bearer {TOKEN}"}
    log = open(tmp_path / "server.log", "ab")  # noqa: SIM115
    proc = start_server(str(data), port, ["--compute-workers", "1"], env=env, log=log)
    try:
        assert httpx.get(url + "/health").status_code == 200  # open
        job = {"n": 2400, "seed": 1, "method": "reference", "chunk_size": 100}
        r = httpx.post(url + "/datasets", json=job)
        assert r.status_code == 401 and "bearer token" in r.json()["error"]
        r = httpx.post(url + "/datasets", json=job,
                       headers={"authorization": "Bearer wrong-token-xxxxxxxxxxxx"})
        assert r.status_code == 401
        with httpx.Client(base_url=url, headers=auth, timeout=60.0) as c:
            r = c.post("/datasets", json=job)
            assert r.status_code == 202, r.text
            job_id = r.json()["id"]
            j = _wait_job(c, job_id, 120, lambda j: j["progress"]["chunks_done"] >= 3
                          or j["state"] not in ("queued", "running"))
            assert j["state"] == "running" and j["progress"]["chunks_done"] < 24, j
            r = c.get(f"/datasets/{job_id}/file")
            assert r.status_code == 409 and "running" in r.json()["error"]
        first = (data / "logs" / f"{job_id}.log").read_text().splitlines()[0]
        job_pid = int(first.split("process ")[1].split()[0])
        children = _children(proc.pid)  # the job process and the compute pool
        assert job_pid in children and len(children) >= 2, children
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in children) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [p for p in children if _alive(p)], "processes outlived their server"

        proc = start_server(str(data), port, ["--compute-workers", "1"], env=env, log=log)
        with httpx.Client(base_url=url, headers=auth, timeout=60.0) as c:
            j = _wait_job(c, job_id, 150)
            assert j["state"] == "done" and j["attempts"] == 2, j
            body = c.get(f"/datasets/{job_id}/file").content
        assert "resuming" in (data / "logs" / f"{job_id}.log").read_text()
    finally:
        _stop(proc)
        log.close()
    direct = tmp_path / "direct.h5"
    generate_dataset(direct, DatasetSpec(n=2400, seed=1, method="reference"), chunk_size=1200)
    assert body == direct.read_bytes()


def test_load_short(server, tmp_path):
    """10 clients for 5 s against the running server: zero errors; the figures are printed."""
    out = tmp_path / "load.json"
    r = subprocess.run([sys.executable, "-m", "benchmarks.service_load", "--url", server["url"],
                        "--clients", "10", "--duration", "5", "--json", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    print(r.stdout)
    res = json.loads(out.read_text())
    assert r.returncode == 0 and res["errors"] == 0, r.stdout + r.stderr
    assert res["requests"] > 20 and res["elapsed_s"] < 20
    assert res["latency_ms_health"]["p99"] < 5000
