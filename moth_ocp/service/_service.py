"""The HTTP API (FastAPI + pydantic): simulate, inverse, dataset jobs.  Start it with ``moth-ocp serve``.

Endpoints (JSON; units CGS and radians, state order STATE_NAMES, controls (F, alpha, tau)):

    GET  /health                 liveness, version, job counts (never waits for a computation)
    POST /simulate               {x0 (N, 8), u (N, 3), method} -> {xf (N, 8), status (N,)}
    POST /inverse                {x0 (N, 8), target (N, 4) = (x_f, y_f, theta_f, phi_f), solver,
                                  network?} -> {controls (N, 3), residual (N,), ...}
    GET  /networks               names of the stored networks (DIR/networks/*.h5|*.npz)
    POST /datasets               a DatasetSpec -> 202 {id, state, ...}; the job runs in its own process
    GET  /datasets?offset&limit  one page of jobs;  GET /datasets/{id}: state and progress
    DELETE /datasets/{id}        cancel the job (if running) and remove it and its files
    GET  /datasets/{id}/file     the finished HDF5 file (409 while the job is not done)
    GET  /openapi.json, /docs    the schema

Validation happens at the edge: shapes, finiteness and value ranges (``STATE_LIMITS`` etc.: far
outside the sampling box, they reject garbage, not physics) and per-request row caps, with 422
errors that name the field, row and column; JSON types are strict (``"1e3"`` and ``true`` are
not numbers).  Every error body has one shape: ``{"error": "<message>", "detail": [{"loc": [...],
"msg": "..."}, ...]}``.  Request bodies over ``max_body_bytes`` get 413 (the Content-Length header
and the streamed bytes are both counted).  When a token is configured, every endpoint but /health
and the schema needs ``Authorization: Bearer <token>``; it is checked by the outermost (pure
ASGI) middleware before any byte of the body is read.  Bodies over 64 KiB are parsed in a thread,
off the event loop.

CPU-bound work runs in two bounded pools of killable worker processes (``_pool``): /simulate and
/inverse never share a worker, each pool has a queue bound (beyond it: 429) and a per-request
deadline (a computation that runs past it is stopped: 504), and a computation whose client has
disconnected is stopped.  Dataset jobs run in their own processes (``_jobs``) under quotas
(rows per job: 413; queued jobs, pending rows, free disk: 429; each with the reason).
"""

from __future__ import annotations

import asyncio
import hmac
import os
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial
from typing import Literal

import numpy as np
from fastapi import Depends, FastAPI, HTTPException, Query, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from .._util import first_bad
from ..integrate import STATUS_NAMES
from ..model import POSITION_INDEX
from ._pool import PoolBusy, PoolDeadline, PoolDisconnected, PoolWorkerDied, WorkerPool

__all__ = ["ServiceConfig", "create_app", "STATE_LIMITS", "CONTROL_LIMITS", "TARGET_LIMITS"]

TARGET_NAMES = ("x_f", "y_f", "theta_f", "phi_f")
# (low, high) accepted at the edge, per column (units as STATE_UNITS / CONTROL_UNITS)
STATE_LIMITS = {"x": (-1e6, 1e6), "xdot": (-1e5, 1e5), "y": (-1e6, 1e6), "ydot": (-1e5, 1e5),
                "theta": (-1e3, 1e3), "thetadot": (-1e4, 1e4), "phi": (-1e3, 1e3), "phidot": (-1e4, 1e4)}
CONTROL_LIMITS = {"F": (0.0, 1e6), "alpha": (-1e3, 1e3), "tau": (-1e7, 1e7)}
TARGET_LIMITS = {"x_f": (-1e6, 1e6), "y_f": (-1e6, 1e6), "theta_f": (-1e3, 1e3), "phi_f": (-1e3, 1e3)}
_JOB_ID = re.compile(r"[0-9a-f]{16}")  # used with fullmatch: a trailing newline does not pass
_NET_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
PUBLIC_PATHS = frozenset({"/health", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"})
PARSE_IN_THREAD_BYTES = 65536


@dataclass(frozen=True)
class ServiceConfig:
    """Settings of one server.

    data_dir: job table, datasets, logs, networks (see ``_jobs``).  token: bearer token (None: no
    auth; required by ``moth-ocp serve`` on a non-loopback address).  max_body_bytes: request body
    cap.  max_simulate_rows / max_reference_rows: rows per /simulate (fast / reference method).
    max_inverse_rows / max_network_rows: rows per /inverse (optimizer / network).
    compute_workers: processes of the /simulate pool; max_pending: /simulate requests queued or
    running at once (beyond: 429); simulate_deadline_s: a /simulate computation is stopped after
    this long (504).  inverse_workers / max_inverse_pending / inverse_deadline_s: the same for
    /inverse (its own pool, lower CPU priority).
    Dataset jobs: max_dataset_rows: n cap per job (413); max_queued_jobs: jobs queued or running
    (429); max_pending_rows: their rows in all (429); min_free_bytes: disk that must stay free
    after the estimated output of all pending jobs (429); retention_s: finished and failed jobs
    (and their files) are removed this long after they ended; max_job_attempts: a job whose
    process died is started again up to this many attempts in all; max_page: largest ``limit``
    of GET /datasets.  job_parallel: dataset jobs run at once; job_workers / job_threads /
    scheduler: passed to generate_dataset.
    """

    data_dir: str
    token: str | None = None
    max_body_bytes: int = 8 * 2**20
    max_simulate_rows: int = 20000
    max_reference_rows: int = 2000
    max_inverse_rows: int = 32
    max_network_rows: int = 20000
    max_dataset_rows: int = 20_000_000
    compute_workers: int = 2
    max_pending: int = 256
    simulate_deadline_s: float = 30.0
    inverse_workers: int = 1
    max_inverse_pending: int = 4
    inverse_deadline_s: float = 30.0
    max_queued_jobs: int = 16
    max_pending_rows: int = 40_000_000
    min_free_bytes: int = 2**30
    retention_s: float = 7 * 86400.0
    max_job_attempts: int = 3
    max_page: int = 1000
    job_parallel: int = 1
    job_workers: int = 1
    job_threads: int = 1
    scheduler: str | None = None

    def __post_init__(self) -> None:
        for name in ("max_body_bytes", "max_simulate_rows", "max_reference_rows", "max_inverse_rows",
                     "max_network_rows", "max_dataset_rows", "compute_workers", "max_pending",
                     "inverse_workers", "max_inverse_pending", "max_queued_jobs", "max_pending_rows",
                     "max_job_attempts", "max_page", "job_parallel", "job_workers", "job_threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ServiceConfig.{name} must be a positive integer, got {v!r}")
        if isinstance(self.min_free_bytes, bool) or not isinstance(self.min_free_bytes, int) \
                or self.min_free_bytes < 0:
            raise ValueError("ServiceConfig.min_free_bytes must be an integer >= 0, got "
                             f"{self.min_free_bytes!r}")
        for name in ("simulate_deadline_s", "inverse_deadline_s", "retention_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 < v < float("inf")):
                raise ValueError(f"ServiceConfig.{name} must be a positive number of seconds, got {v!r}")
        if self.token is not None and (not isinstance(self.token, str) or len(self.token) < 16):
            raise ValueError("ServiceConfig.token must be a string of at least 16 characters")


# ---------------------------------------------------------------------------------------------
# request / response models
# ---------------------------------------------------------------------------------------------
Rows = list[list[float]]


class SimulateRequest(BaseModel):
    """A batch of trajectories: one wing stroke (params.dt = 0.02 s) each, controls held constant."""

    model_config = ConfigDict(extra="forbid", strict=True)
    x0: Rows = Field(..., description="(N, 8) initial states (x, xdot, y, ydot, theta, thetadot, phi, phidot)"
                                      "; cm, cm/s, rad, rad/s")
    u: Rows = Field(..., description="(N, 3) controls (F [g cm/s^2] >= 0, alpha [rad], tau [g cm^2/s^2])")
    method: Literal["fast", "reference"] = Field("fast", description="fast Rosenbrock or CVODES reference")


class SimulateResponse(BaseModel):
    xf: list[list[float | None]] = Field(..., description="(N, 8) final states; null where status is FAILED")
    status: list[int] = Field(..., description="(N,) 0 OK, 1 FALLBACK (certified by the reference), 2 FAILED")
    counts: dict[str, int]
    method: str


class InverseRequest(BaseModel):
    """Problems: constant controls that take x0 to the target position after one stroke."""

    model_config = ConfigDict(extra="forbid", protected_namespaces=(), strict=True)
    x0: Rows = Field(..., description="(N, 8) initial states")
    target: Rows = Field(..., description="(N, 4) final (x_f [cm], y_f [cm], theta_f [rad], phi_f [rad])")
    solver: Literal["optimizer", "network"] = Field(
        "optimizer", description="Ipopt (solve_inverse) or a stored network (then `network` is required)")
    network: str | None = Field(None, description="name of a stored network file in DATA_DIR/networks")
    network_index: int = Field(0, ge=0, description="which of the file's stacked networks")
    initial_guess: Rows | None = Field(None, description="(N, 3) optimizer warm start (F, alpha, tau)")


class InverseResponse(BaseModel):
    controls: list[list[float | None]] = Field(..., description="(N, 3) (F, alpha in [0, 2 pi), tau)")
    residual: list[float | None] = Field(
        ..., description="(N,) max |position(T) - target| over (x, y, theta, phi), cm / rad; null if the "
                         "check simulation failed")
    success: list[bool] | None = Field(None, description="optimizer only: converged within residual_tol")
    outcome: list[str] | None = Field(None, description="optimizer only: solved, unreachable or failed")
    iterations: list[int] | None = None
    solve_time: list[float] | None = Field(None, description="optimizer only: s per problem")
    solver: str
    network: str | None = None


class DatasetRequest(BaseModel):
    """A dataset job (see DatasetSpec): n rows sampled from the (overridable) Table S3 box."""

    model_config = ConfigDict(extra="forbid", strict=True)
    n: int = Field(..., ge=1, description="rows")
    seed: int = Field(0, ge=0, le=2**63 - 1)
    method: Literal["fast", "reference"] = "fast"
    rtol: float | None = Field(None, gt=0, lt=1)
    atol: float | None = Field(None, gt=0, lt=1)
    chunk_size: int = Field(16384, ge=1, le=1_000_000, description="rows per journal chunk (file unchanged)")
    params: dict[str, float] = Field(default_factory=dict, description="MothParams overrides")
    ranges: dict[str, tuple[float, float]] = Field(default_factory=dict, description="SamplingRanges "
                                                                                     "overrides")


class Progress(BaseModel):
    rows_done: int
    rows_total: int
    chunks_done: int
    chunks_total: int
    fraction: float


class JobResponse(BaseModel):
    id: str
    state: Literal["queued", "running", "done", "failed"]
    created: float
    started: float | None
    finished: float | None
    attempts: int
    progress: Progress
    counts: dict[str, int] | None
    error: str | None
    spec: dict
    chunk_size: int
    file_url: str | None


class Health(BaseModel):
    status: str
    version: str
    jobs: dict[str, int]
    compute_workers: int
    pending: int
    stopped: dict[str, int] = Field(default_factory=dict, description="computations stopped: at the "
                                    "deadline, or because the client disconnected")


# ---------------------------------------------------------------------------------------------
# edge validation
# ---------------------------------------------------------------------------------------------
class EdgeError(Exception):
    """A bad request value: answered 422 with ``msg`` (naming the field, row and column)."""

    def __init__(self, msg: str, loc: tuple = (), status: int = 422):
        super().__init__(msg)
        self.msg, self.loc, self.status = msg, loc, status


def _as_array(name: str, rows: Rows, limits: dict[str, tuple[float, float]], n: int | None = None,
              cap: int | None = None, cap_hint: str = "") -> np.ndarray:
    """rows -> float64 (N, len(limits)); EdgeError naming the row/column of the first bad value."""
    names = list(limits)
    k = len(names)
    if len(rows) == 0:
        raise EdgeError(f"{name}: empty batch; give at least one row of {k} values", (name,))
    if cap is not None and len(rows) > cap:
        raise EdgeError(f"{name}: {len(rows)} rows exceed the limit of {cap} per request{cap_hint}; "
                        "split the batch", (name,), 413)
    if n is not None and len(rows) != n:
        raise EdgeError(f"{name}: has {len(rows)} rows but x0 has {n}", (name,))
    for i, r in enumerate(rows):
        if len(r) != k:
            raise EdgeError(f"{name}: row {i} has {len(r)} values, expected {k} ({', '.join(names)})",
                            (name, i))
    a = np.asarray(rows, dtype=np.float64)
    bad = ~np.isfinite(a)
    rc = first_bad(bad)
    if rc is not None:
        i, j = rc
        raise EdgeError(f"{name}: row {i}, column {j} ({names[j]}): value {float(a[i, j])!r} is not finite "
                        f"({int(bad.sum())} non-finite values in all)", (name, i, j))
    lo = np.array([limits[c][0] for c in names])
    hi = np.array([limits[c][1] for c in names])
    rc = first_bad((a < lo) | (a > hi))
    if rc is not None:
        i, j = rc
        raise EdgeError(f"{name}: row {i}, column {j} ({names[j]}): value {float(a[i, j])!r} is outside the "
                        f"accepted range [{lo[j]:g}, {hi[j]:g}]", (name, i, j))
    return a


def _nulls(a: np.ndarray) -> list:
    """Array -> nested lists with None for non-finite values (JSON has no NaN)."""
    obj = a.astype(object)
    obj[~np.isfinite(a)] = None
    return obj.tolist()


# ---------------------------------------------------------------------------------------------
# computations (run in the compute pool's worker processes)
# ---------------------------------------------------------------------------------------------
_NETS: dict = {}  # (path, mtime) -> the file's predictors, in order of use
_NETS_KEPT = 4


def _pool_init() -> None:
    """Warm-up of a /simulate worker: load the compiled integrator now."""
    from ..integrate import simulate

    simulate(np.zeros((1, 8)), np.zeros((1, 3)), workers=1)


def _inverse_init(budget_s: float) -> None:
    """Warm-up of an /inverse worker: the integrator, and the Ipopt collocation solver with the
    server's settings (building it takes seconds; a worker must not spend its first request's
    deadline on it): one far target, solved within ``budget_s``."""
    _pool_init()
    from ..integrate import simulate
    from ..model import VELOCITY_INDEX
    from ..ocp import InverseSettings, solve_inverse

    # an exactly reachable target with a velocity term: the collocation solver runs (no shooting)
    # and converges in a few iterations; the solver object is then cached for this worker
    x0, u = np.array([[0, 0, 0, 0, 1, 0, 4.14, 0]], float), np.array([[3000.0, 1.5, 0.0]])
    xf = np.asarray(simulate(x0, u, workers=1).xf)
    solve_inverse(x0, xf[:, list(POSITION_INDEX)], velocity_target=xf[:, list(VELOCITY_INDEX)],
                  velocity_weights=np.full(4, 1e-6), settings=InverseSettings(time_budget=budget_s),
                  workers=1)


def _do_simulate(x0: np.ndarray, u: np.ndarray, method: str) -> tuple[np.ndarray, np.ndarray]:
    from ..integrate import simulate

    r = simulate(x0, u, method=method, workers=1)
    return np.asarray(r.xf, dtype=np.float64), np.asarray(r.status, dtype=np.int8)


def _positions(x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    from ..integrate import simulate

    r = simulate(x0, u, workers=1)
    return np.asarray(r.xf)[:, list(POSITION_INDEX)]


def _do_inverse_optimizer(x0: np.ndarray, target: np.ndarray, guess: np.ndarray | None,
                          budget_s: float | None = None) -> dict:
    from ..ocp import InverseSettings, solve_inverse

    settings = InverseSettings(time_budget=budget_s) if budget_s else None
    r = solve_inverse(x0, target, initial_guess=guess, workers=1, settings=settings)
    return {"controls": np.asarray(r.controls, dtype=np.float64),
            "residual": np.asarray(r.residual, dtype=np.float64),
            "success": [bool(v) for v in r.success], "outcome": [str(v) for v in r.outcome],
            "iterations": [int(v) for v in r.iterations], "solve_time": [float(v) for v in r.solve_time]}


def _load_network(path: str, index: int):
    """Network ``index`` of a stored networks file as the public :class:`nets.Predictor` (float64
    arithmetic, the file's own scalers); the file's predictors are cached by modification time (the
    last few files only)."""
    key = (path, os.stat(path).st_mtime_ns)
    preds = _NETS.pop(key, None)
    if preds is None:
        from nets import load_predictors

        try:
            preds = load_predictors(path, dtype="float64")
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"network file {os.path.basename(path)}: "
                             f"{str(e).replace(path, os.path.basename(path))}") from None
    _NETS[key] = preds  # most recently used last
    while len(_NETS) > _NETS_KEPT:
        del _NETS[next(iter(_NETS))]
    if index >= len(preds):
        raise ValueError(f"network_index {index} is out of range: the file holds {len(preds)} network(s)")
    return preds[index]


def _do_inverse_network(path: str, index: int, x0: np.ndarray, target: np.ndarray) -> dict:
    from ..data import INPUT_NAMES, OUTPUT_NAMES, controls_from_outputs, network_inputs

    pred = _load_network(path, index)
    if pred.n_in != len(INPUT_NAMES) or pred.n_out != len(OUTPUT_NAMES):
        raise ValueError(f"network {pred.n_in}->{pred.n_out} is not an inverse network "
                         f"({len(INPUT_NAMES)} inputs -> {len(OUTPUT_NAMES)} outputs)")
    xf = np.zeros_like(x0)
    xf[:, list(POSITION_INDEX)] = target
    controls = controls_from_outputs(pred.predict(network_inputs(x0, xf)))
    controls[:, 0] = np.clip(controls[:, 0], *CONTROL_LIMITS["F"])
    pos = _positions(x0, controls)
    return {"controls": controls, "residual": np.abs(pos - target).max(axis=1)}


# ---------------------------------------------------------------------------------------------
# middleware
# ---------------------------------------------------------------------------------------------
def _error_doc(msg: str, loc: tuple | list = ()) -> dict:
    """The one error body shape of every answer that is not a success."""
    return {"error": msg, "detail": [{"loc": list(loc), "msg": msg}]}


class Guard:
    """Pure ASGI middleware, outermost: the bearer token is checked from the headers before any
    byte of the body is read (401), then the body size (413 for a Content-Length or a streamed
    body over ``limit`` bytes).  ``public``: paths open without a token."""

    def __init__(self, app, limit: int, token: str | None = None, public: frozenset = PUBLIC_PATHS):
        self.app, self.limit, self.public = app, limit, public
        self.token = None if token is None else token.encode()

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = scope.get("headers", [])
        if self.token is not None and scope.get("path", "") not in self.public:
            auth = b""
            for k, v in headers:
                if k == b"authorization":
                    auth = v
                    break
            scheme, _, tok = auth.partition(b" ")
            if scheme.lower() != b"bearer" or not hmac.compare_digest(tok.strip(), self.token):
                return await _send_json(send, 401, _error_doc(
                    "missing or wrong bearer token (Authorization: Bearer <token>)"),
                    extra=[(b"www-authenticate", b"Bearer")])
        for k, v in headers:
            if k == b"content-length":
                try:
                    declared = int(v)
                except ValueError:
                    return await _send_json(send, 400, _error_doc("invalid Content-Length header"))
                if declared > self.limit:
                    return await _send_json(send, 413, self._msg(declared))
        if scope.get("method") in ("GET", "HEAD", "DELETE", "OPTIONS"):
            return await self.app(scope, receive, send)
        chunks, total = [], 0
        while True:  # read the whole body (at most `limit` bytes), counting what actually arrives
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            body = msg.get("body", b"")
            total += len(body)
            if total > self.limit:
                return await _send_json(send, 413, self._msg(total, streamed=True))
            chunks.append(body)
            if not msg.get("more_body", False):
                break
        data = b"".join(chunks)
        sent = False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": data, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    def _msg(self, n: int, streamed: bool = False) -> dict:
        what = "more than " if streamed else ""
        return _error_doc(f"request body of {what}{n} bytes exceeds the limit of {self.limit} bytes; "
                          "split the batch")


BodyLimit = Guard  # the former name


async def _send_json(send, status: int, doc: dict, extra: list | None = None) -> None:
    import json

    body = json.dumps(doc).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()), (b"connection", b"close"),
                            *(extra or [])]})
    await send({"type": "http.response.body", "body": body})


# ---------------------------------------------------------------------------------------------
# the app
# ---------------------------------------------------------------------------------------------
_PARSER = ThreadPoolExecutor(2, thread_name_prefix="moth-ocp-parse")


def _body(model: type[BaseModel]):
    """A dependency that reads and validates the JSON body as ``model`` (strict types); bodies
    over PARSE_IN_THREAD_BYTES are parsed in a thread so the event loop keeps answering."""

    async def parse(request: Request) -> BaseModel:
        raw = await request.body()
        try:
            if len(raw) > PARSE_IN_THREAD_BYTES:
                return await asyncio.get_running_loop().run_in_executor(_PARSER, model.model_validate_json,
                                                                        raw)
            return model.model_validate_json(raw)
        except ValidationError as e:
            raise RequestValidationError([{k: v for k, v in err.items() if k in ("loc", "msg", "type")}
                                          for err in e.errors()]) from None

    return Depends(parse)


_SIMULATE_BODY = _body(SimulateRequest)
_INVERSE_BODY = _body(InverseRequest)
_DATASET_BODY = _body(DatasetRequest)


def _body_doc(model: type[BaseModel]) -> dict:
    return {"requestBody": {"required": True, "content": {"application/json": {
        "schema": {"$ref": f"#/components/schemas/{model.__name__}"}}}}}


def is_loopback(host: str) -> bool:
    """True for 'localhost' and loopback IP addresses (127.0.0.0/8, ::1)."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def create_app(config: ServiceConfig) -> FastAPI:
    """The FastAPI application for ``config`` (job runner and compute pools start with the app)."""
    from contextlib import asynccontextmanager

    from .._version import __version__
    from ._jobs import JobRunner, JobStore, ServerLock, dataset_path, job_progress, remove_job_files

    data_dir = os.path.abspath(config.data_dir)
    state: dict = {}
    sim_pool = WorkerPool("simulate", config.compute_workers, config.max_pending, config.simulate_deadline_s,
                          warm=_pool_init)
    budget = config.inverse_deadline_s / 4  # soft time budget per problem, see /inverse
    inv_pool = WorkerPool("inverse", config.inverse_workers, config.max_inverse_pending,
                          config.inverse_deadline_s, nice=19, warm=partial(_inverse_init, budget))

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        os.makedirs(data_dir, exist_ok=True)
        lock = ServerLock(data_dir)
        store = JobStore(data_dir)
        runner = JobRunner(store, max_parallel=config.job_parallel, workers=config.job_workers,
                           threads=config.job_threads, scheduler=config.scheduler,
                           max_attempts=config.max_job_attempts, retention_s=config.retention_s)
        state.update(store=store, runner=runner)
        loop = asyncio.get_running_loop()
        await asyncio.gather(loop.run_in_executor(None, sim_pool.start),
                             loop.run_in_executor(None, inv_pool.start))
        runner.start()
        try:
            yield
        finally:
            runner.stop()
            sim_pool.stop()
            inv_pool.stop()
            lock.release()

    app = FastAPI(title="moth_ocp", version=__version__, lifespan=lifespan,
                  description="Hawkmoth flight model: simulate, inverse control, dataset generation jobs. "
                              "CGS units and radians; states (x, xdot, y, ydot, theta, thetadot, phi, "
                              "phidot), controls (F, alpha, tau).  Every error answer is "
                              '{"error": message, "detail": [{"loc", "msg"}]}.')
    app.add_middleware(Guard, limit=config.max_body_bytes, token=config.token)

    def custom_openapi() -> dict:
        if app.openapi_schema:
            return app.openapi_schema
        from fastapi.openapi.utils import get_openapi

        schema = get_openapi(title=app.title, version=app.version, description=app.description,
                             routes=app.routes)
        comps = schema.setdefault("components", {}).setdefault("schemas", {})
        for m in (SimulateRequest, InverseRequest, DatasetRequest):
            js = m.model_json_schema(ref_template="#/components/schemas/{model}")
            for k, v in js.pop("$defs", {}).items():
                comps.setdefault(k, v)
            comps[m.__name__] = js
        if config.token is not None:
            comps_sec = schema["components"].setdefault("securitySchemes", {})
            comps_sec["bearer"] = {"type": "http", "scheme": "bearer"}
        app.openapi_schema = schema
        return schema

    app.openapi = custom_openapi  # type: ignore[method-assign]  # FastAPI's documented way to extend the schema

    @app.exception_handler(EdgeError)
    async def _edge(request: Request, exc: EdgeError):
        return JSONResponse(_error_doc(exc.msg, exc.loc), status_code=exc.status)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        msg = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        return JSONResponse(_error_doc(msg), status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):  # still the one error shape
        return JSONResponse(_error_doc(f"internal error ({type(exc).__name__}); see the server log"),
                            status_code=500)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        detail, msgs = [], []
        for e in exc.errors():
            loc = [p for p in e.get("loc", ()) if p != "body"]
            msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
            detail.append({"loc": loc, "msg": msg, "type": e.get("type")})
            where = ".".join(str(p) for p in loc)
            msgs.append(f"{where}: {msg}" if where else msg)
        return JSONResponse(jsonable_encoder({"error": "; ".join(msgs[:5]), "detail": detail[:20]}),
                            status_code=422)

    async def compute(pool: WorkerPool, request: Request, fn, *args):
        try:
            return await pool.run(fn, *args, is_disconnected=request.is_disconnected)
        except PoolBusy as e:
            raise HTTPException(429, f"server busy: {e}", headers={"Retry-After": "5"}) from None
        except PoolDeadline as e:
            raise HTTPException(504, f"stopped: {e}") from None
        except PoolDisconnected as e:
            raise HTTPException(499, str(e)) from None
        except PoolWorkerDied as e:
            raise HTTPException(503, str(e)) from None
        except ValueError as e:  # input the model code refused: still the client's fault
            raise EdgeError(str(e)) from None
        except RuntimeError as e:
            raise HTTPException(500, f"the computation failed: {e}") from None

    @app.get("/", summary="this index: the endpoints and where the documentation is")
    async def index() -> dict:
        """What this service is and what it serves: the endpoints (from the app's own routes), the
        interactive documentation at /docs and the schema at /openapi.json."""
        from fastapi.routing import APIRoute

        routes = [{"method": m, "path": r.path, "summary": r.summary or r.name.replace("_", " ")}
                  for r in app.routes if isinstance(r, APIRoute) and r.path != "/"
                  for m in sorted(r.methods or ())]
        return {"service": "moth_ocp", "version": __version__, "docs": "/docs",
                "openapi": "/openapi.json", "endpoints": routes}

    @app.get("/health", response_model=Health, summary="status, version, job counts, computations in flight")
    async def health():
        store = state["store"]
        counts = await asyncio.get_running_loop().run_in_executor(None, store.state_counts)
        return Health(status="ok", version=__version__, jobs=counts, compute_workers=config.compute_workers,
                      pending=sim_pool.inflight + inv_pool.inflight,
                      stopped={"deadline": sim_pool.stopped_by_deadline + inv_pool.stopped_by_deadline,
                               "disconnected": sim_pool.stopped_by_disconnect
                               + inv_pool.stopped_by_disconnect})

    @app.post("/simulate", response_model=SimulateResponse, openapi_extra=_body_doc(SimulateRequest),
              summary="final states after one wing stroke for rows of (x0, u)")
    async def simulate(request: Request, req: SimulateRequest = _SIMULATE_BODY):
        cap = config.max_simulate_rows if req.method == "fast" else config.max_reference_rows
        x0 = _as_array("x0", req.x0, STATE_LIMITS, cap=cap, cap_hint=f" with method {req.method!r}")
        u = _as_array("u", req.u, CONTROL_LIMITS, n=len(x0))
        xf, status = await compute(sim_pool, request, _do_simulate, x0, u, req.method)
        counts = {name: int((status == code).sum()) for code, name in STATUS_NAMES.items()}
        return SimulateResponse(xf=_nulls(xf), status=status.astype(int).tolist(), counts=counts,
                                method=req.method)

    def _network_path(name: str) -> str:
        if not _NET_NAME.fullmatch(name):
            raise EdgeError(f"network: {name!r} is not a valid name (letters, digits, _ . -; at most 64)",
                            ("network",))
        base = os.path.join(data_dir, "networks")
        for cand in (name, f"{name}.h5", f"{name}.hdf5", f"{name}.npz"):
            p = os.path.join(base, cand)
            if os.path.isfile(p) and os.path.splitext(p)[1].lower() in (".h5", ".hdf5", ".npz"):
                return p
        raise HTTPException(404, f"no stored network {name!r} (see GET /networks)")

    @app.get("/networks", summary="the stored networks that /inverse can use")
    async def networks() -> dict:
        base = os.path.join(data_dir, "networks")
        exts = (".h5", ".hdf5", ".npz")
        names = sorted(f for f in os.listdir(base) if os.path.splitext(f)[1].lower() in exts
                       and not f.startswith(".")) if os.path.isdir(base) else []
        return {"networks": names}

    @app.post("/inverse", response_model=InverseResponse, response_model_exclude_none=True,
              summary="controls that take x0 to a target position (optimizer or a stored network)",
              openapi_extra=_body_doc(InverseRequest))
    async def inverse(request: Request, req: InverseRequest = _INVERSE_BODY):
        network = req.solver == "network"
        cap = config.max_network_rows if network else config.max_inverse_rows
        x0 = _as_array("x0", req.x0, STATE_LIMITS, cap=cap, cap_hint=f" with solver {req.solver!r}")
        target = _as_array("target", req.target, TARGET_LIMITS, n=len(x0))
        if req.network_index < 0:
            raise EdgeError("network_index: must be >= 0", ("network_index",))
        if network:
            if req.network is None:
                raise EdgeError("network: required when solver is 'network'", ("network",))
            if req.initial_guess is not None:
                raise EdgeError("initial_guess: only used by solver 'optimizer'", ("initial_guess",))
            path = _network_path(req.network)
            r = await compute(sim_pool, request, _do_inverse_network, path, req.network_index, x0, target)
        else:
            if req.network is not None:
                raise EdgeError("network: only used with solver 'network'", ("network",))
            guess = None if req.initial_guess is None else _as_array("initial_guess", req.initial_guess,
                                                                     CONTROL_LIMITS, n=len(x0))
            # a soft budget per problem (InverseSettings.time_budget, fewer starts) so that a 1-row far
            # target comes back 'unreachable' well before the hard deadline kills the worker
            r = await compute(inv_pool, request, _do_inverse_optimizer, x0, target, guess, budget)
        return InverseResponse(controls=_nulls(r["controls"]), residual=_nulls(r["residual"]),
                               success=r.get("success"), outcome=r.get("outcome"),
                               iterations=r.get("iterations"), solve_time=r.get("solve_time"),
                               solver=req.solver, network=req.network)

    def _job_response(job) -> JobResponse:
        store = state["store"]
        return JobResponse(id=job.id, state=job.state, created=job.created, started=job.started,
                           finished=job.finished, attempts=job.attempts,
                           progress=Progress(**job_progress(store, job)), counts=job.counts, error=job.error,
                           spec=job.spec, chunk_size=job.chunk_size,
                           file_url=f"/datasets/{job.id}/file" if job.state == "done" else None)

    def _admit(n: int) -> None:
        """Quotas of a new job (runs in a thread): queued jobs, pending rows, free disk."""
        from ..data import FILE_BYTES_PER_ROW, JOURNAL_BYTES_PER_ROW

        store = state["store"]
        jobs, rows = store.pending_totals()
        if jobs >= config.max_queued_jobs:
            raise HTTPException(429, f"{jobs} dataset jobs are queued or running (limit "
                                f"{config.max_queued_jobs}); wait for one to finish or DELETE one",
                                headers={"Retry-After": "60"})
        if rows + n > config.max_pending_rows:
            raise HTTPException(429, f"pending dataset jobs hold {rows} rows; {n} more would exceed the "
                                f"limit of {config.max_pending_rows} rows in all; wait or DELETE a job",
                                headers={"Retry-After": "60"})
        st = os.statvfs(os.path.join(data_dir, "datasets"))
        free = st.f_bavail * st.f_frsize
        need = (rows + n) * (FILE_BYTES_PER_ROW + JOURNAL_BYTES_PER_ROW) + config.min_free_bytes
        if need > free:
            raise HTTPException(429, f"not enough free disk: the pending jobs and this one need about "
                                f"{need / 2**30:.2f} GiB (with {config.min_free_bytes / 2**30:.2f} GiB kept "
                                f"free), {free / 2**30:.2f} GiB are free; DELETE finished jobs or ask for "
                                "fewer rows", headers={"Retry-After": "300"})

    @app.post("/datasets", response_model=JobResponse, status_code=202,
              summary="start a dataset job (generate in the background)",
              openapi_extra=_body_doc(DatasetRequest))
    async def submit(req: DatasetRequest = _DATASET_BODY):
        from ..data import DatasetSpec
        from ..model import MothParams, SamplingRanges

        if req.n > config.max_dataset_rows:
            raise EdgeError(f"n: {req.n} rows exceed this server's limit of {config.max_dataset_rows} per "
                            "job", ("n",), 413)
        try:
            params = MothParams().replace(**req.params) if req.params else MothParams()
        except (ValueError, TypeError) as e:
            raise EdgeError(f"params: {e}", ("params",)) from None
        try:
            ranges = SamplingRanges().replace(**req.ranges) if req.ranges else SamplingRanges()
        except (ValueError, TypeError) as e:
            raise EdgeError(f"ranges: {e}", ("ranges",)) from None
        for name, (lo, hi) in ranges.to_dict().items():
            lim = {**STATE_LIMITS, **CONTROL_LIMITS}[name]
            if lo < lim[0] or hi > lim[1]:
                raise EdgeError(f"ranges: {name} ({lo:g}, {hi:g}) is outside the accepted range "
                                f"[{lim[0]:g}, {lim[1]:g}]", ("ranges", name))
        try:
            spec = DatasetSpec(n=req.n, seed=req.seed, params=params, ranges=ranges, method=req.method,
                               rtol=req.rtol, atol=req.atol)
        except (ValueError, TypeError) as e:
            raise EdgeError(str(e)) from None
        store = state["store"]
        loop = asyncio.get_running_loop()
        async with state.setdefault("admit_lock", asyncio.Lock()):  # quotas and insert as one step
            await loop.run_in_executor(None, _admit, req.n)
            job = await loop.run_in_executor(None, store.create, spec, req.chunk_size)
        state["runner"].wake()
        return _job_response(job)

    async def _get_job(job_id: str):
        if not _JOB_ID.fullmatch(job_id):
            raise HTTPException(404, f"no dataset job {job_id!r} (ids are 16 hex digits)")
        job = await asyncio.get_running_loop().run_in_executor(None, state["store"].get, job_id)
        if job is None:
            raise HTTPException(404, f"no dataset job {job_id!r}")
        return job

    @app.get("/datasets", summary="the dataset jobs, in submission order, a page at a time")
    async def list_jobs(offset: int = Query(0, ge=0, description="jobs to skip (submission order)"),
                        limit: int = Query(100, ge=1, description=f"jobs per page (at most "
                                                                  f"{config.max_page})")) -> dict:
        if limit > config.max_page:
            raise EdgeError(f"limit: at most {config.max_page} jobs per page, got {limit}", ("limit",))

        def page() -> dict:
            store = state["store"]
            total = store.count()
            jobs = store.list(limit=limit, offset=offset)
            nxt = offset + len(jobs)
            return {"jobs": [jsonable_encoder(_job_response(j)) for j in jobs], "total": total,
                    "offset": offset, "limit": limit,
                    "next": f"/datasets?offset={nxt}&limit={limit}" if nxt < total else None}

        return await asyncio.get_running_loop().run_in_executor(None, page)

    @app.get("/datasets/{job_id}", response_model=JobResponse, summary="one job: state and progress")
    async def job_status(job_id: str):
        job = await _get_job(job_id)
        return await asyncio.get_running_loop().run_in_executor(None, _job_response, job)

    @app.delete("/datasets/{job_id}", summary="stop a job if it runs, remove it and its files")
    async def job_delete(job_id: str) -> dict:
        job = await _get_job(job_id)
        was = await asyncio.get_running_loop().run_in_executor(None, state["runner"].cancel, job.id)
        return {"id": job.id, "deleted": True, "state_was": was}

    @app.get("/datasets/{job_id}/file", summary="download a finished job's HDF5 file",
             responses={200: {"content": {"application/x-hdf5": {}}, "description": "the HDF5 dataset"}})
    async def job_file(job_id: str):
        job = await _get_job(job_id)
        if job.state != "done":
            raise HTTPException(409, f"dataset job {job_id} is {job.state}, not done"
                                + (f": {job.error}" if job.error else ""))
        path = dataset_path(data_dir, job_id)
        if not os.path.isfile(path):
            raise HTTPException(410, f"the file of job {job_id} was removed from the server")
        return FileResponse(path, media_type="application/x-hdf5", filename=f"{job_id}.h5")

    app.state.config = config
    app.state.pools = (sim_pool, inv_pool)
    _ = remove_job_files
    return app
