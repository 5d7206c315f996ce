"""`moth-ocp serve`: the HTTP API (see ``moth_ocp.service``), served by uvicorn.  Heavy imports
happen inside ``run``."""

from __future__ import annotations

import argparse
import os
import sys

TOKEN_ENV = "MOTH_OCP_TOKEN"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = ("Serve POST /simulate, POST /inverse, dataset jobs (POST /datasets, GET /datasets/ID, "
                     "GET /datasets/ID/file) and GET /health; schema at /openapi.json, docs at /docs.  Jobs "
                     "persist in DATA_DIR/jobs.sqlite: a restarted server resumes unfinished jobs.  "
                     "Bound to 127.0.0.1 by default; any other address needs a bearer token "
                     f"(--token or ${TOKEN_ENV}).")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="TCP port (default 8000)")
    p.add_argument("--data-dir", required=True, help="job table, datasets, logs and networks/ live here")
    p.add_argument("--token", default=None,
                   help=f"bearer token clients must send (default: ${TOKEN_ENV}); required off loopback")
    p.add_argument("--compute-workers", type=int, default=None,
                   help="processes for simulate/inverse (default: min(2, cores))")
    p.add_argument("--job-parallel", type=int, default=1, help="dataset jobs run at once (default 1)")
    p.add_argument("--job-workers", type=int, default=1, help="worker processes per dataset job (default 1)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="run dataset jobs' chunks on this Dask scheduler")
    p.add_argument("--max-body-mb", type=float, default=8.0, help="request body limit in MiB (default 8)")
    p.add_argument("--max-rows", type=int, default=20000, help="rows per /simulate request (default 20000)")
    p.add_argument("--max-dataset-rows", type=int, default=20_000_000,
                   help="largest n a dataset job may ask for (default 2e7)")
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))
    p.add_argument("--access-log", action="store_true", help="log every request")


def run(args: argparse.Namespace) -> int:
    from ..service import ServiceConfig, create_app, is_loopback

    token = args.token if args.token is not None else os.environ.get(TOKEN_ENV) or None
    if not is_loopback(args.host) and token is None:
        print(f"moth-ocp serve: refusing to bind {args.host} (not a loopback address) without a bearer "
              f"token; pass --token or set ${TOKEN_ENV} (at least 16 characters)", file=sys.stderr)
        return 2
    if not (0 < args.port < 65536):
        raise ValueError(f"--port must be in 1..65535, got {args.port}")
    if not (args.max_body_mb > 0):
        raise ValueError(f"--max-body-mb must be > 0, got {args.max_body_mb}")
    workers = args.compute_workers or min(2, os.cpu_count() or 1)
    cfg = ServiceConfig(data_dir=os.path.abspath(args.data_dir), token=token,
                        max_body_bytes=int(args.max_body_mb * 2**20), max_simulate_rows=args.max_rows,
                        max_dataset_rows=args.max_dataset_rows, compute_workers=workers,
                        job_parallel=args.job_parallel, job_workers=args.job_workers,
                        scheduler=args.scheduler)
    import uvicorn

    app = create_app(cfg)
    print(f"moth-ocp serve: http://{args.host}:{args.port} (data {cfg.data_dir}; "
          f"auth {'bearer token' if token else 'none'})", file=sys.stderr, flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, access_log=args.access_log,
                timeout_graceful_shutdown=5)
    return 0
