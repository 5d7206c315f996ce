"""`moth-ocp serve`: the HTTP API (see ``moth_ocp.service``), served by uvicorn.  Heavy imports
happen inside ``run``."""

from __future__ import annotations

import argparse
import os
import sys

TOKEN_ENV = "MOTH_OCP_TOKEN"


# (flag, ServiceConfig field, type, default, help): limits, each also settable by an environment
# variable MOTH_OCP_<FLAG> (e.g. MOTH_OCP_MAX_QUEUED_JOBS=4); the flag wins.
LIMITS = (
    ("--max-rows", "max_simulate_rows", int, 20000, "rows per /simulate request"),
    ("--max-inverse-rows", "max_inverse_rows", int, 32, "rows per /inverse request with the optimizer"),
    ("--max-pending", "max_pending", int, 256, "/simulate requests queued or running (then 429)"),
    ("--simulate-deadline", "simulate_deadline_s", float, 30.0, "seconds a /simulate computation may run"),
    ("--inverse-workers", "inverse_workers", int, 1, "processes for /inverse (optimizer)"),
    ("--max-inverse-pending", "max_inverse_pending", int, 4,
     "/inverse requests queued or running (then 429)"),
    ("--inverse-deadline", "inverse_deadline_s", float, 30.0, "seconds an /inverse solve may run (then 504)"),
    ("--max-dataset-rows", "max_dataset_rows", int, 20_000_000, "largest n of one dataset job (then 413)"),
    ("--max-queued-jobs", "max_queued_jobs", int, 16, "dataset jobs queued or running (then 429)"),
    ("--max-pending-rows", "max_pending_rows", int, 40_000_000, "rows of all queued/running jobs (then 429)"),
    ("--min-free-mb", "min_free_bytes", float, 1024.0, "MiB of disk kept free after the pending jobs' "
                                                        "estimated output (then 429)"),
    ("--retention-hours", "retention_s", float, 168.0, "hours a finished/failed job and its file are kept"),
    ("--max-job-attempts", "max_job_attempts", int, 3, "attempts of a job whose process died"),
    ("--max-page", "max_page", int, 1000, "largest limit of GET /datasets"),
)
TOKEN_FILE_ENV = "MOTH_OCP_TOKEN_FILE"


def _env_name(flag: str) -> str:
    return "MOTH_OCP_" + flag.lstrip("-").replace("-", "_").upper()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = ("Serve POST /simulate, POST /inverse, dataset jobs (POST /datasets, GET /datasets, "
                     "GET|DELETE /datasets/ID, GET /datasets/ID/file) and GET /health; schema at "
                     "/openapi.json, docs at /docs.  Jobs persist in DATA_DIR/jobs.sqlite: a restarted "
                     "server resumes unfinished jobs.  Bound to 127.0.0.1 by default; any other address "
                     f"needs a bearer token (${TOKEN_ENV} or --token-file).  Limits: flags below, or the "
                     "environment variable MOTH_OCP_<FLAG> (e.g. MOTH_OCP_MAX_QUEUED_JOBS).")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="TCP port (default 8000)")
    p.add_argument("--data-dir", required=True, help="job table, datasets, logs and networks/ live here")
    p.add_argument("--token-file", default=None,
                   help=f"file holding the bearer token (default: ${TOKEN_FILE_ENV}, else ${TOKEN_ENV}); "
                        "required off loopback")
    p.add_argument("--token", default=None,
                   help="DEPRECATED (visible in ps): the bearer token itself; use --token-file or "
                        f"${TOKEN_ENV} (default: none)")
    p.add_argument("--compute-workers", type=int, default=None,
                   help="processes for /simulate (default: min(2, cores))")
    p.add_argument("--job-parallel", type=int, default=1, help="dataset jobs run at once (default 1)")
    p.add_argument("--job-workers", type=int, default=1, help="worker processes per dataset job (default 1)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="run dataset jobs' chunks on this Dask scheduler")
    p.add_argument("--max-body-mb", type=float, default=None, help="request body limit in MiB (default 8)")
    for flag, _field, typ, default, text in LIMITS:
        p.add_argument(flag, type=typ, default=None, help=f"{text} (default {default:g}; ${_env_name(flag)})")
    p.add_argument("--max-connections", type=int, default=None,
                   help="concurrent connections uvicorn accepts before answering 503 (default 256; "
                        "$MOTH_OCP_MAX_CONNECTIONS)")
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))
    p.add_argument("--access-log", action="store_true", help="log every request")


def _limit(args, flag: str, typ, default):
    v = getattr(args, flag.lstrip("-").replace("-", "_"))
    if v is None:
        env = os.environ.get(_env_name(flag))
        if env is not None and env.strip():
            try:
                v = typ(env)
            except ValueError:
                raise ValueError(f"${_env_name(flag)}: {env!r} is not a valid {typ.__name__}") from None
    v = default if v is None else v
    if not (v > 0 if flag != "--min-free-mb" else v >= 0):
        raise ValueError(f"{flag} must be > 0, got {v}")
    return v


def read_token(args) -> str | None:
    """The token from --token-file / $MOTH_OCP_TOKEN_FILE, else $MOTH_OCP_TOKEN, else --token (with a
    warning: a command line is visible to every user in ps)."""
    path = args.token_file or os.environ.get(TOKEN_FILE_ENV) or None
    if path:
        try:
            with open(path, encoding="utf-8") as fh:
                tok = fh.read().strip()
        except OSError as e:
            raise OSError(f"--token-file {path}: {e.strerror or e}") from None
        if not tok:
            raise ValueError(f"--token-file {path} is empty")
        return tok
    if args.token is not None:
        print("moth-ocp serve: warning: --token puts the token on the command line, visible in ps; use "
              f"--token-file or ${TOKEN_ENV}", file=sys.stderr)
        return args.token
    return os.environ.get(TOKEN_ENV) or None


def run(args: argparse.Namespace) -> int:
    from ..service import ServiceConfig, create_app, is_loopback

    token = read_token(args)
    if not is_loopback(args.host) and token is None:
        print(f"moth-ocp serve: refusing to bind {args.host} (not a loopback address) without a bearer "
              f"token; set ${TOKEN_ENV} or pass --token-file (at least 16 characters)", file=sys.stderr)
        return 2
    if not (0 < args.port < 65536):
        raise ValueError(f"--port must be in 1..65535, got {args.port}")
    body_mb = _limit(args, "--max-body-mb", float, 8.0)
    limits = {}
    for flag, field, typ, default, _text in LIMITS:
        v = _limit(args, flag, typ, default)
        if field == "min_free_bytes":
            v = int(v * 2**20)
        elif field == "retention_s":
            v = float(v) * 3600.0
        limits[field] = v
    max_conn = _limit(args, "--max-connections", int, 256)
    workers = args.compute_workers or min(2, os.cpu_count() or 1)
    cfg = ServiceConfig(data_dir=os.path.abspath(args.data_dir), token=token,
                        max_body_bytes=int(body_mb * 2**20), compute_workers=workers,
                        job_parallel=args.job_parallel, job_workers=args.job_workers,
                        scheduler=args.scheduler, **limits)
    import uvicorn

    app = create_app(cfg)
    print(f"moth-ocp serve: http://{args.host}:{args.port} (data {cfg.data_dir}; "
          f"auth {'bearer token' if token else 'none'})", file=sys.stderr, flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, access_log=args.access_log,
                timeout_graceful_shutdown=5, limit_concurrency=max_conn, timeout_keep_alive=5)
    return 0
