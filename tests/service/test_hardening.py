"""Issue 15, the service: /inverse cannot starve /simulate, the token is checked before the body
is read, dataset jobs have quotas, cancel, pagination, retention and a bounded retry, and every
error has one shape with strict JSON types.  One real server (uvicorn on 127.0.0.1) with small
limits; each test is bounded in time."""

from __future__ import annotations

import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

httpx = pytest.importorskip("httpx")
pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from benchmarks.service_load import free_port, start_server  # noqa: E402

TOKEN = "hardening-token-0123456789"
AUTH = {"authorization": f"Bearer {TOKEN}"}
FAR = {"x0": [[0, 0, 0, 0, 1, 0, 4.14, 0]], "target": [[500, -500, 1, 4.14]]}
SIM = {"x0": [[0, 1, 0, 0, 1, 0, 4, 0]], "u": [[1e4, 1.0, 0.0]]}


def _free_mb(path) -> float:
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize / 2**20


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    d = tmp_path_factory.mktemp("hard")
    (d / "token").write_text(TOKEN + "\n")
    port = free_port()
    log = open(d / "server.log", "wb")  # noqa: SIM115
    keep_free = max(0, int(_free_mb(d) - 300))  # so that a job of 2e6 rows (~460 MB) hits the disk check
    args = ["--token-file", str(d / "token"), "--compute-workers", "1", "--inverse-workers", "1",
            "--max-inverse-pending", "2", "--inverse-deadline", "4", "--max-dataset-rows", "3000000",
            "--max-queued-jobs", "3", "--max-pending-rows", "4000000", "--min-free-mb", str(keep_free),
            "--max-page", "5", "--max-job-attempts", "2"]
    env = {k: v for k, v in os.environ.items() if k != "MOTH_OCP_TOKEN"}
    proc = start_server(str(d / "data"), port, args, log=log, env=env)
    try:
        yield {"url": f"http://127.0.0.1:{port}", "port": port, "dir": d / "data", "proc": proc}
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()


@pytest.fixture
def c(srv):
    with httpx.Client(base_url=srv["url"], headers=AUTH, timeout=60.0) as cl:
        yield cl


def _sim_latency(c, k: int) -> list[float]:
    out = []
    for _ in range(k):
        t = time.perf_counter()
        r = c.post("/simulate", json=SIM)
        assert r.status_code == 200, r.text
        out.append(time.perf_counter() - t)
    return out


# --- 1 ----------------------------------------------------------------------------------------
def test_inverse_cannot_starve_simulate(srv, c):
    """Defect 1: 4 clients hammer /inverse with an unreachable row for ~12 s; /simulate keeps a
    median under 10x its idle latency; the solves are stopped at the deadline (504) or refused
    when the queue is full (429), never left running."""
    idle = statistics.median(_sim_latency(c, 15))
    stop = time.monotonic() + 14.0
    codes: list[int] = []

    def hammer():
        with httpx.Client(base_url=srv["url"], headers=AUTH, timeout=30.0) as h:
            while time.monotonic() < stop:
                r = h.post("/inverse", json=FAR)
                codes.append(r.status_code)
                if r.status_code == 429:
                    assert "server busy" in r.json()["error"]
                    time.sleep(0.05)
                elif r.status_code == 504:
                    assert "stopped" in r.json()["error"] and "deadline" in r.json()["error"]
                elif r.status_code == 200:  # README: a far target is 'unreachable', not 'failed'
                    assert r.json()["outcome"] == ["unreachable"] and r.json()["residual"][0] > 1.0

    threads = [threading.Thread(target=hammer) for _ in range(4)]
    for t in threads:
        t.start()
    time.sleep(1.0)
    busy = []
    while time.monotonic() < stop - 0.5:
        busy += _sim_latency(c, 1)
        time.sleep(0.05)
    for t in threads:
        t.join(60)
    # idle again, after the load (this machine is shared: the reference is the larger of the two)
    idle = max(idle, statistics.median(_sim_latency(c, 15)))
    med = statistics.median(busy)
    print(f"/simulate median idle {idle * 1e3:.1f} ms, under /inverse load {med * 1e3:.1f} ms "
          f"({len(busy)} requests); /inverse answers {sorted(set(codes))}")
    assert set(codes) <= {200, 429, 504} and 429 in codes and (200 in codes or 504 in codes), codes
    assert med < 10 * idle, (idle, med)
    # a client that gives up: its solve is stopped too (3 far rows, about 3 s of solves: still
    # running when the client leaves at 1 s, even when a loaded machine delays the start)
    before = c.get("/health").json()["stopped"]["disconnected"]
    with pytest.raises(httpx.TimeoutException):
        httpx.post(srv["url"] + "/inverse", json={"x0": FAR["x0"] * 3, "target": FAR["target"] * 3},
                   headers=AUTH, timeout=1.0)
    deadline = time.monotonic() + 10
    while c.get("/health").json()["stopped"]["disconnected"] == before and time.monotonic() < deadline:
        time.sleep(0.2)
    assert c.get("/health").json()["stopped"]["disconnected"] > before
    # a request whose solves overrun the deadline (4 s here; 8 far rows at a 1 s budget each) is
    # stopped and reported as such
    r = httpx.post(srv["url"] + "/inverse", json={"x0": FAR["x0"] * 8, "target": FAR["target"] * 8},
                   headers=AUTH, timeout=120.0)
    assert r.status_code == 504 and "ran past this server's deadline of 4 s" in r.json()["error"], r.text
    assert c.get("/health").json()["stopped"]["deadline"] >= 1


# --- 2 ----------------------------------------------------------------------------------------
def test_token_checked_before_the_body_is_read(srv, c):
    """Defect 2: an unauthenticated request announcing 8 MiB gets its 401 at once, without the
    server waiting for (or parsing) a byte of body; ten such requests do not stall /health."""
    def raw_unauth() -> tuple[float, bytes]:
        s = socket.create_connection(("127.0.0.1", srv["port"]), timeout=10)
        try:
            t = time.perf_counter()
            s.sendall(b"POST /simulate HTTP/1.1\r\nhost: x\r\ncontent-type: application/json\r\n"
                      b"content-length: 8388000\r\n\r\n")  # and no body at all
            data = s.recv(4096)
            dt = time.perf_counter() - t
            while b"bearer token" not in data:  # headers and body may come in separate segments
                more = s.recv(4096)
                if not more:
                    break
                data += more
            return dt, data
        finally:
            s.close()

    dt, data = raw_unauth()
    assert data.startswith(b"HTTP/1.1 401") and b"bearer token" in data, data
    assert dt < 2.0, dt
    big = b'{"x0": [' + b"[0,0,0,0,0,0,0,0]," * 400000 + b'[0,0,0,0,0,0,0,0]], "u": []}'  # ~7 MB
    res: list[int] = []

    def post_big():
        res.append(httpx.post(srv["url"] + "/simulate", content=big, timeout=30,
                              headers={"content-type": "application/json"}).status_code)

    threads = [threading.Thread(target=post_big) for _ in range(10)]
    lat = []
    for t in threads:
        t.start()
    with httpx.Client(base_url=srv["url"], timeout=10) as h:
        while True:  # at least one /health: the ten posts may all be answered before the first
            t0 = time.perf_counter()
            assert h.get("/health").status_code == 200
            lat.append(time.perf_counter() - t0)
            if not any(t.is_alive() for t in threads):
                break
            time.sleep(0.02)
    # the bytes still cross loopback (the client sends them anyway), but nothing is parsed: on
    # this shared 2-core machine /health stays well under the 4.9 s stall of the issue
    print(f"/health during 10 unauthenticated 7 MB posts: median {statistics.median(lat) * 1e3:.0f} ms, "
          f"max {max(lat) * 1e3:.0f} ms")
    assert res == [401] * 10 and statistics.median(lat) < 0.5 and max(lat) < 3.0, (res, lat)


# --- 3, 4, 5 ------------------------------------------------------------------------------------
def _job_files(srv, job_id) -> list[str]:
    out = []
    for sub in ("datasets", "logs"):
        out += [f for f in os.listdir(srv["dir"] / sub) if job_id in f]
    return out


def test_dataset_quotas_cancel_and_pages(srv, c):
    """Defects 3 and 4: rows per job (413), queued jobs (429), pending rows (429), free disk (429),
    DELETE cancels and removes the files, GET /datasets is paginated."""
    r = c.post("/datasets", json={"n": 3_000_001})
    assert r.status_code == 413 and "limit of 3000000 per job" in r.json()["error"], r.text
    r = c.post("/datasets", json={"n": 2_000_000})
    assert r.status_code == 429 and "not enough free disk" in r.json()["error"], r.text
    ids = []
    for seed in range(3):
        r = c.post("/datasets", json={"n": 20000, "seed": seed, "method": "reference", "chunk_size": 100})
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
    r = c.post("/datasets", json={"n": 10, "seed": 9})
    assert r.status_code == 429 and "3 dataset jobs are queued or running (limit 3)" in r.json()["error"]
    page = c.get("/datasets", params={"limit": 2}).json()
    assert len(page["jobs"]) == 2 and page["total"] >= 3 and page["next"].startswith("/datasets?offset=2")
    rest = c.get(page["next"]).json()
    assert {j["id"] for j in page["jobs"] + rest["jobs"]} >= set(ids)
    r = c.get("/datasets", params={"limit": 6})
    assert r.status_code == 422 and "at most 5 jobs per page" in r.json()["error"]
    deadline = time.monotonic() + 60
    while c.get(f"/datasets/{ids[0]}").json()["state"] != "running" and time.monotonic() < deadline:
        time.sleep(0.2)
    while not c.get(f"/datasets/{ids[0]}").json()["progress"]["chunks_done"] and time.monotonic() < deadline:
        time.sleep(0.2)
    for job_id in ids:
        r = c.delete(f"/datasets/{job_id}")
        assert r.status_code == 200 and r.json()["deleted"], r.text
        assert c.get(f"/datasets/{job_id}").status_code == 404
        assert _job_files(srv, job_id) == [], _job_files(srv, job_id)
    assert c.delete(f"/datasets/{ids[0]}").status_code == 404
    # pending rows: 4e6 in all
    big = []
    for seed in range(2):
        r = c.post("/datasets", json={"n": 1_500_000, "seed": seed, "method": "reference"})
        if r.status_code == 429:  # disk check, on a fuller disk than expected
            assert "free disk" in r.json()["error"]
            break
        big.append(r.json()["id"])
    if len(big) == 2:
        r = c.post("/datasets", json={"n": 1_500_000, "seed": 5})
        assert r.status_code == 429 and "limit of 4000000 rows in all" in r.json()["error"], r.text
    for job_id in big:
        assert c.delete(f"/datasets/{job_id}").status_code == 200


def test_killed_job_is_retried_then_failed_and_cleaned(srv, c):
    """Defect 5: a job whose process is SIGKILLed is started again (bounded: 2 attempts here);
    killed again, it fails for good and its journal is removed."""
    r = c.post("/datasets", json={"n": 20000, "seed": 4, "method": "reference", "chunk_size": 100})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    log = srv["dir"] / "logs" / f"{job_id}.log"
    pids: list[int] = []
    done_at_kill = 0
    deadline = time.monotonic() + 90
    for attempt in (1, 2):
        while time.monotonic() < deadline:
            j = c.get(f"/datasets/{job_id}").json()
            text = log.read_text() if log.exists() else ""
            started = [int(ln.split("process ")[1].split()[0])
                       for ln in text.splitlines() if " process " in ln]
            # progress is read from the journal, which the second attempt inherits: it counts as
            # started only once it has said it resumed and has written a chunk of its own
            working = j["progress"]["chunks_done"] > done_at_kill and (attempt == 1 or "resuming" in text)
            if j["attempts"] == attempt and len(started) == attempt and working:
                break
            time.sleep(0.2)
        else:
            pytest.fail(f"attempt {attempt} did not start: {c.get(f'/datasets/{job_id}').json()}")
        pids.append(started[-1])
        os.kill(pids[-1], signal.SIGKILL)
        time.sleep(0.3)  # the killed process can no longer write; read what its journal holds
        done_at_kill = c.get(f"/datasets/{job_id}").json()["progress"]["chunks_done"]
    while time.monotonic() < deadline:
        j = c.get(f"/datasets/{job_id}").json()
        if j["state"] == "failed":
            break
        time.sleep(0.2)
    assert j["state"] == "failed" and j["attempts"] == 2 and "after 2 attempt(s)" in j["error"], j
    assert "resuming" in log.read_text()  # the second attempt resumed from the journal
    assert not (srv["dir"] / "datasets" / f"{job_id}.h5.parts").exists()
    assert c.delete(f"/datasets/{job_id}").status_code == 200


def test_retention_removes_finished_jobs(tmp_path):
    from moth_ocp.data import DatasetSpec
    from moth_ocp.service import JobRunner, JobStore, dataset_path

    store = JobStore(tmp_path)
    job = store.create(DatasetSpec(n=10), 10)
    store.mark_done(job.id, {"OK": 10, "FALLBACK": 0, "FAILED": 0})
    Path(dataset_path(str(tmp_path), job.id)).write_bytes(b"x")
    runner = JobRunner(store, retention_s=0.05, sweep_s=0.0)
    time.sleep(0.1)
    runner._step()
    assert store.get(job.id) is None and not os.path.exists(dataset_path(str(tmp_path), job.id))


# --- also noted -------------------------------------------------------------------------------
@pytest.mark.parametrize("body, words", [
    ({"x0": [["1e3"] * 8], "u": [[0, 0, 0]]}, "x0.0.0: Input should be a valid number"),
    ({"x0": [[True] + [0] * 7], "u": [[0, 0, 0]]}, "x0.0.0: Input should be a valid number"),
    ({"x0": [[0] * 8], "u": [[0, 0, 0]], "method": 1}, "method"),
])
def test_strict_json_types(c, body, words):
    r = c.post("/simulate", json=body)
    assert r.status_code == 422 and words in r.json()["error"], r.text
    r = c.post("/datasets", json={"n": "10"})
    assert r.status_code == 422 and "n: Input should be a valid integer" in r.json()["error"]
    r = c.post("/datasets", json={"n": 10.0})
    assert r.status_code == 422


def test_one_error_shape_and_anchored_patterns(srv, c):
    answers = [
        httpx.post(srv["url"] + "/simulate", json=SIM),  # 401, no token
        c.post("/simulate", content=b"{not json", headers={"content-type": "application/json"}),  # 422
        c.get("/nowhere"),  # 404
        c.put("/simulate"),  # 405
        c.get("/datasets/0123456789abcdef%0A"),  # trailing newline: 404, not a match
        c.post("/inverse", json={**FAR, "solver": "network", "network": "tiny\n"}),  # 422
        c.post("/simulate", json={"x0": [[0] * 8] * 20001, "u": [[0, 0, 0]] * 20001}),  # 413
    ]
    codes = [a.status_code for a in answers]
    assert codes == [401, 422, 404, 405, 404, 422, 413], codes
    for a in answers:
        doc = a.json()
        assert set(doc) == {"error", "detail"} and isinstance(doc["error"], str), doc
        assert isinstance(doc["detail"], list) and all("msg" in d and "loc" in d for d in doc["detail"]), doc
    assert "not a valid name" in answers[5].json()["error"]


def test_token_not_on_the_command_line(srv, tmp_path):
    cmdline = Path(f"/proc/{srv['proc'].pid}/cmdline").read_bytes()
    assert TOKEN.encode() not in cmdline  # the fixture's server read it from --token-file
    # --token still works but warns (port 0 stops the command right after reading the token)
    r = subprocess.run([sys.executable, "-m", "moth_ocp.cli", "serve", "--token", "x" * 20, "--port", "0",
                        "--data-dir", str(tmp_path)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "visible in ps" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "moth_ocp.cli", "serve", "--token-file", str(tmp_path / "no"),
                        "--data-dir", str(tmp_path)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "--token-file" in r.stderr, r.stderr
