"""Bounded concurrent load test of the HTTP service (loopback only).

    python -m benchmarks.service_load                   # starts its own server, 50 clients, 30 s
    python -m benchmarks.service_load --clients 10 --duration 5 --url http://127.0.0.1:8000

Each client loops until the deadline: POST /simulate with a batch of ``--rows`` random box
samples (method fast), and every ``--health-every``-th request GET /health.  The run stops by
itself (deadline, then a hard timeout of duration + 30 s).  Reports requests/s, latency
percentiles (ms) and errors (any non-2xx answer or transport error), prints them and writes
benchmarks/results/service_load.json (or ``--json``).  Only loopback addresses are accepted.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from urllib.parse import urlparse

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_JSON = os.path.join(HERE, "results", "service_load.json")


def _check_loopback(url: str) -> None:
    import ipaddress

    host = urlparse(url).hostname or ""
    ok = host == "localhost"
    if not ok:
        try:
            ok = ipaddress.ip_address(host).is_loopback
        except ValueError:
            ok = False
    if not ok:
        raise SystemExit(f"service_load: refusing {url}: only loopback addresses (127.0.0.1, ::1) "
                         "are allowed")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: str, port: int, extra: list[str] | None = None, env: dict | None = None,
                 log=None, wait_s: float = 120.0) -> subprocess.Popen:
    """Start ``moth-ocp serve`` on 127.0.0.1:port and wait until /health answers."""
    import httpx

    cmd = [sys.executable, "-m", "moth_ocp.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
           "--data-dir", data_dir, "--log-level", "warning"] + list(extra or [])
    proc = subprocess.Popen(cmd, stdout=log or subprocess.DEVNULL, stderr=subprocess.STDOUT,
                            env=dict(os.environ, **(env or {})))
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with status {proc.returncode} during start-up")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/health", timeout=2.0).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError(f"server did not answer /health within {wait_s} s")


def _bodies(rows: int, k: int = 64, seed: int = 0) -> list[bytes]:
    from moth_ocp import SamplingRanges

    rng = np.random.default_rng(seed)
    r = SamplingRanges()
    (slo, shi), (clo, chi) = r.state_bounds(), r.control_bounds()
    out = []
    for _ in range(k):
        x0 = rng.uniform(slo, shi, (rows, 8))
        u = rng.uniform(clo, chi, (rows, 3))
        out.append(json.dumps({"x0": x0.tolist(), "u": u.tolist(), "method": "fast"}).encode())
    return out


async def _load(url: str, clients: int, duration_s: float, rows: int, health_every: int,
                token: str | None) -> dict:
    import httpx

    bodies = _bodies(rows)
    headers = {"content-type": "application/json"}
    if token:
        headers["authorization"] = f"Bearer {token}"
    lat: dict[str, list[float]] = {"simulate": [], "health": []}
    errors: list[str] = []
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    t0 = time.perf_counter()
    deadline = t0 + duration_s

    async with httpx.AsyncClient(base_url=url, headers=headers, limits=limits, timeout=30.0) as client:
        async def worker(c: int) -> None:
            i = 0
            while time.perf_counter() < deadline:
                kind = "health" if health_every and i % health_every == health_every - 1 else "simulate"
                t = time.perf_counter()
                try:
                    if kind == "health":
                        r = await client.get("/health")
                    else:
                        r = await client.post("/simulate", content=bodies[(c * 7 + i) % len(bodies)])
                    if r.status_code != 200:
                        errors.append(f"{kind}: HTTP {r.status_code} {r.text[:200]}")
                    elif kind == "simulate" and len(r.json()["status"]) != rows:
                        errors.append("simulate: wrong number of rows in the answer")
                except httpx.HTTPError as e:
                    errors.append(f"{kind}: {type(e).__name__}: {e}")
                lat[kind].append(time.perf_counter() - t)
                i += 1

        await asyncio.wait_for(asyncio.gather(*(worker(c) for c in range(clients))), duration_s + 30.0)
    elapsed = time.perf_counter() - t0
    allv = np.array(lat["simulate"] + lat["health"]) * 1e3
    res = {"clients": clients, "duration_s": duration_s, "elapsed_s": elapsed, "rows_per_request": rows,
           "requests": int(allv.size), "errors": len(errors), "error_samples": errors[:5],
           "requests_per_s": allv.size / elapsed if elapsed > 0 else 0.0,
           "trajectories_per_s": len(lat["simulate"]) * rows / elapsed if elapsed > 0 else 0.0}
    for name, v in (("all", allv), ("simulate", np.array(lat["simulate"]) * 1e3),
                    ("health", np.array(lat["health"]) * 1e3)):
        if v.size:
            res[f"latency_ms_{name}"] = {"p50": float(np.percentile(v, 50)),
                                         "p90": float(np.percentile(v, 90)),
                                         "p99": float(np.percentile(v, 99)), "max": float(v.max()),
                                         "n": int(v.size)}
    return res


def run_load(url: str, clients: int = 50, duration_s: float = 30.0, rows: int = 4, health_every: int = 5,
             token: str | None = None) -> dict:
    """Run the load test against a running server at ``url`` (loopback); returns the figures."""
    _check_loopback(url)
    if not (1 <= clients <= 1000) or not (0 < duration_s <= 600):
        raise ValueError("clients must be in 1..1000 and duration in (0, 600] s")
    return asyncio.run(_load(url.rstrip("/"), clients, duration_s, rows, health_every, token))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--url", default=None, help="a running server (loopback); default: start one")
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--duration", type=float, default=30.0, help="seconds (at most 600)")
    ap.add_argument("--rows", type=int, default=4, help="trajectories per /simulate request")
    ap.add_argument("--health-every", type=int, default=5, help="every k-th request is GET /health")
    ap.add_argument("--compute-workers", type=int, default=None, help="for a server this script starts")
    ap.add_argument("--token", default=os.environ.get("MOTH_OCP_TOKEN"))
    ap.add_argument("--json", default=DEFAULT_JSON, help="output file")
    args = ap.parse_args(argv)
    proc = None
    tmp = None
    url = args.url
    try:
        if url is None:
            tmp = tempfile.TemporaryDirectory(prefix="moth_ocp_load_")
            port = free_port()
            extra = [] if args.compute_workers is None else ["--compute-workers", str(args.compute_workers)]
            proc = start_server(tmp.name, port, extra)
            url = f"http://127.0.0.1:{port}"
        res = run_load(url, args.clients, args.duration, args.rows, args.health_every, args.token)
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
        if tmp is not None:
            tmp.cleanup()
    res["machine"] = {"cpus": os.cpu_count(), "processor": platform.machine(),
                      "python": platform.python_version()}
    res["url_host"] = urlparse(url).hostname
    a = res.get("latency_ms_all", {})
    print(f"{res['clients']} clients, {res['elapsed_s']:.1f} s: {res['requests']} requests, "
          f"{res['requests_per_s']:.0f} requests/s ({res['trajectories_per_s']:.0f} trajectories/s), "
          f"p50 {a.get('p50', float('nan')):.1f} ms, p99 {a.get('p99', float('nan')):.1f} ms, "
          f"errors {res['errors']}")
    if res["errors"]:
        print("first errors:", *res["error_samples"], sep="\n  ")
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as fh:
        json.dump(res, fh, indent=1)
    return 0 if res["errors"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
