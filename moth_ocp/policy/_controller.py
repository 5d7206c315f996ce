"""A stored policy network (safe ``.npz``, no pickle) and :class:`PolicyController`, which flies it
through the sparse inference path (:class:`moth_ocp.inference.SparseNetwork`).

File format (``numpy.savez_compressed``, read with ``allow_pickle=False``): ``meta`` (a JSON string:
format ``moth_ocp.policy``, version, sizes, activation, horizon, input names/units, label names,
``prev_control_input`` (whether the previous control is an input: ``6 + 5 H`` inputs without it,
``9 + 5 H`` with it; files without the key have it), ``input_features`` (the feature set of
:func:`moth_ocp.policy._features.transform_inputs`, "raw" or "drift"; files without the key:
"raw"), sparsity, the command and settings that made it), ``W0.. W{L-1}`` (n_in, n_out) float64 with zeros
where pruned, ``b0..``, the min-max scalers ``x_lo, x_hi, y_lo, y_hi`` and, for a policy trained
with ``input_scaling="asinh"``, ``c_center, c_scale``: the inputs (after the feature transform) are
compressed to asinh((z - c_center) / c_scale) before the min-max scaler; for one trained with
``label_scaling="asinh"``, ``o_center, o_scale`` (3 each): the network (after ``y_lo, y_hi``) gives
asinh((w - o_center) / o_scale) of the scaled control w, so w = o_center + o_scale sinh(output).
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .._util import atomic_write, build_extension
from ..control import PredictionModel
from ..data import MinMaxScaler
from ..inference import SparseConfig, SparseNetwork, thorough_swaps, window_order
from ..model import MothParams
from ._features import (
    _STATE_IDX,
    F_MAX,
    FEATURE_SETS,
    STROKE_S,
    TAU_MAX,
    drift_coefficients,
    n_inputs,
    transform_inputs,
)

_GOAL_COLS = [0, 2, 1, 3, 4]  # x_g, y_g, xdot_g, ydot_g, theta_g (minus x, y, 0, 0, theta)

__all__ = ["POLICY_FORMAT", "Policy", "load_policy", "save_policy", "PolicyController", "initial_w_prev",
           "order_for_kernel"]

POLICY_FORMAT = "moth_ocp.policy"
POLICY_VERSION = 1


@dataclass
class Policy:
    """weights [(n_in, n_out)], biases [(n_out,)], activation, x_scaler / y_scaler, meta (dict),
    compress: None or (center (n_in,), scale (n_in,)) of the asinh input compression (the inputs'
    units; module docstring); out_compress: None or (center (3,), scale (3,)) of the labels'."""

    weights: list
    biases: list
    activation: str
    x_scaler: MinMaxScaler
    y_scaler: MinMaxScaler
    meta: dict = field(default_factory=dict)
    compress: tuple | None = None
    out_compress: tuple | None = None

    @property
    def horizon(self) -> int:
        return int(self.meta["horizon"])

    @property
    def prev_control_input(self) -> bool:
        """Whether the inputs include the previous control (files before this key: yes)."""
        return bool(self.meta.get("prev_control_input", True))

    @property
    def features(self) -> str:
        """The input feature set ("raw" or "drift", :func:`transform_inputs`; files before this key: raw)."""
        return str(self.meta.get("input_features", "raw"))

    @property
    def n_weights(self) -> int:
        return int(sum(np.asarray(w).size for w in self.weights))

    @property
    def n_nonzero(self) -> int:
        return int(sum(np.count_nonzero(w) for w in self.weights))

    @property
    def sparsity(self) -> float:
        return 1.0 - self.n_nonzero / self.n_weights

    def predict_dense(self, X: ArrayLike) -> np.ndarray:
        """Reference numpy forward pass on raw physical inputs (n, d_in) (:func:`policy_inputs`,
        before the feature set's transform) -> scaled labels (n, 3)."""
        return self.forward(self.network_inputs(X))

    def network_inputs(self, X: ArrayLike) -> np.ndarray:
        """Raw physical inputs (n, d_in) -> the network's inputs (n, d_in), before the min-max
        scaler: the feature transform, then the asinh compression if the policy has one."""
        Z = transform_inputs(X, self.horizon, self.prev_control_input, self.features)
        if self.compress is not None:
            Z = np.arcsinh((Z - self.compress[0]) / self.compress[1])
        return Z

    def forward(self, X: ArrayLike) -> np.ndarray:
        """Reference numpy forward pass on network inputs (n, d_in) (after the feature transform)
        -> scaled labels (n, 3)."""
        h = self.x_scaler.transform(np.asarray(X, np.float64))
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < len(self.weights) - 1:
                h = np.tanh(h) if self.activation == "tanh" else np.arctan(h)
        y = self.y_scaler.inverse_transform(h)
        if self.out_compress is not None:
            y = self.out_compress[0] + self.out_compress[1] * np.sinh(y)
        return y


def save_policy(path: str | os.PathLike[str], policy: Policy) -> str:
    path = os.fspath(path)
    meta = dict(policy.meta)
    meta.update(format=POLICY_FORMAT, version=POLICY_VERSION, activation=policy.activation,
                sizes=[int(np.shape(policy.weights[0])[0])] + [int(np.shape(w)[1]) for w in policy.weights],
                n_weights=policy.n_weights, n_nonzero=policy.n_nonzero, sparsity=policy.sparsity)
    arrays = {"meta": np.array(json.dumps(meta, sort_keys=True))}
    for i, (w, b) in enumerate(zip(policy.weights, policy.biases, strict=True)):
        arrays[f"W{i}"] = np.asarray(w, np.float64)
        arrays[f"b{i}"] = np.asarray(b, np.float64)
    arrays.update(x_lo=policy.x_scaler.lo, x_hi=policy.x_scaler.hi, y_lo=policy.y_scaler.lo,
                  y_hi=policy.y_scaler.hi)
    if policy.compress is not None:
        arrays.update(c_center=np.asarray(policy.compress[0], np.float64),
                      c_scale=np.asarray(policy.compress[1], np.float64))
    if policy.out_compress is not None:
        arrays.update(o_center=np.asarray(policy.out_compress[0], np.float64),
                      o_scale=np.asarray(policy.out_compress[1], np.float64))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))  # type: ignore[arg-type]  # numpy's stub matches **kwds against allow_pickle: bool
    return path


def order_for_kernel(policy: Policy) -> Policy:
    """The same policy (the same function: its hidden neurons permuted, each layer's outputs and the
    next layer's inputs alike) in the order the single-query kernel wants, searched longer than
    :class:`moth_ocp.inference.SparseNetwork` does on construction (``window_order`` with
    :func:`moth_ocp.inference.thorough_swaps` swaps; float lanes): fewer kernel
    steps, so a shorter weight stream for each stroke to fetch from a cache the plant's integration
    has cooled.  Measured on a merged 4 x 256-256 policy: 3 304 steps at the construction's 100 000
    swaps, 2 425 after 6.1 M (6 s).  The choice of order is recorded in ``meta["kernel_order"]``."""
    iters = thorough_swaps(policy.weights)
    ws, bs, info = window_order(policy.weights, policy.biases, 16, iters=iters)
    if info["perm"] is None:  # no compiler, or nothing to order
        return policy
    meta = dict(policy.meta, kernel_order={"swaps": iters, "steps_before": info["steps_before"],
                                           "steps_after": info["steps_after"], "lanes": 16})
    return Policy(ws, bs, policy.activation, policy.x_scaler, policy.y_scaler, meta, policy.compress,
                  policy.out_compress)


def load_policy(path: str | os.PathLike[str]) -> Policy:
    """Read a policy file; FileNotFoundError, or ValueError naming what is wrong with a foreign or
    broken file.  Never unpickles."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"policy network file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path} is not a readable .npz policy file ({e})") from None
    if "meta" not in d:
        raise ValueError(f"{path} is not a moth_ocp policy file (no 'meta' entry; a networks file of "
                         f"'moth-ocp train' is an inverse map, not a policy)")
    try:
        meta = json.loads(str(d["meta"]))
    except (json.JSONDecodeError, TypeError) as e:
        raise ValueError(f"{path}: malformed meta ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != POLICY_FORMAT:
        raise ValueError(f"{path} is not a moth_ocp policy file (format "
                         f"{meta.get('format') if isinstance(meta, dict) else None!r}, "
                         f"expected {POLICY_FORMAT!r})")
    if int(meta.get("version", -1)) != POLICY_VERSION:
        raise ValueError(f"{path}: unsupported policy version {meta.get('version')!r} "
                         f"(reader: {POLICY_VERSION})")
    L = len(meta["sizes"]) - 1
    try:
        ws = [d[f"W{i}"] for i in range(L)]
        bs = [d[f"b{i}"] for i in range(L)]
        xs = MinMaxScaler(d["x_lo"], d["x_hi"])
        ys = MinMaxScaler(d["y_lo"], d["y_hi"])
        compress = (d["c_center"], d["c_scale"]) if "c_center" in d else None
        out_compress = (d["o_center"], d["o_scale"]) if "o_center" in d else None
    except KeyError as e:
        raise ValueError(f"{path}: missing array {e}") from None
    for i, w in enumerate(ws):
        if w.shape != (meta["sizes"][i], meta["sizes"][i + 1]) or bs[i].shape != (meta["sizes"][i + 1],):
            raise ValueError(f"{path}: layer {i} has shape {w.shape}, expected "
                             f"({meta['sizes'][i]}, {meta['sizes'][i + 1]})")
    prev = bool(meta.get("prev_control_input", True))
    if meta["sizes"][0] != n_inputs(int(meta["horizon"]), prev) or meta["sizes"][-1] != 3:
        raise ValueError(f"{path}: sizes {meta['sizes']} do not match a horizon-{meta['horizon']} policy "
                         f"({'with' if prev else 'without'} the previous control among its inputs)")
    if compress is not None and not (compress[0].shape == compress[1].shape == (meta["sizes"][0],)
                                     and np.all(np.isfinite(compress[0])) and np.all(compress[1] > 0)):
        raise ValueError(f"{path}: c_center / c_scale must be {meta['sizes'][0]} finite values (scale > 0)")
    if out_compress is not None and not (out_compress[0].shape == out_compress[1].shape == (3,)
                                         and np.all(np.isfinite(out_compress[0]))
                                         and np.all(out_compress[1] > 0)):
        raise ValueError(f"{path}: o_center / o_scale must be 3 finite values (scale > 0)")
    if meta.get("input_features", "raw") not in FEATURE_SETS:
        raise ValueError(f"{path}: unknown input_features {meta.get('input_features')!r} "
                         f"(known: {', '.join(FEATURE_SETS)})")
    return Policy(ws, bs, str(meta["activation"]), xs, ys, meta, compress, out_compress)


_EXT: list = []
_EXT_LOCK = threading.Lock()


def _step_ext():
    """The CPython extension ``_step_ext.c`` (the whole stroke in one C call), or None when Python's
    headers or a compiler are missing (the controller then builds its inputs with numpy)."""
    with _EXT_LOCK:
        if not _EXT:
            try:
                src = Path(__file__).with_name("_step_ext.c").read_text()
                _EXT.append(build_extension(src, "moth_policy_step", what="the policy step extension"))
            except (OSError, RuntimeError, ImportError, KeyError):
                _EXT.append(None)
        return _EXT[0]


def initial_w_prev(x, params) -> np.ndarray:
    """The MPC's first 'previous control': gravity-cancelling force along the body, scaled."""
    weight = (params.m1 + params.m2) * params.g
    alpha = math.pi / 2 - float(x[4])
    return np.array([weight * math.cos(alpha) / F_MAX, weight * math.sin(alpha) / F_MAX, 0.0])


class PolicyController:
    """A policy network as a closed-loop controller (the :class:`moth_ocp.control.Controller`
    protocol): once per stroke, inputs from the state, the goal states at the next ``H`` stroke
    ends and (if the policy takes it) the previous control (:func:`policy_inputs`) -> the stroke's
    controls (F g*cm/s^2, alpha rad, tau g*cm^2/s^2).

    policy: a :class:`Policy` or a path.  sparse: run through the compiled sparse path - else the
    numpy reference.  config: the sparse path's :class:`SparseConfig`; the default runs the
    single-query kernel (windowed permutes on AVX-512, else SELL) in float32
    (``single_query="c", dtype="float32"``; float64 in and out); ``single_query="sx"`` the
    CasADi-generated code.

    ``compute_path`` says which runs: "c-step" (inputs, network and bounds in one C call, the
    default where a compiler and Python's headers exist), "c" (inputs with numpy, then the
    single-query kernel), "sx" or "numpy".  ``last_solve_time`` (s) is the whole step; ``last_w`` the stroke's
    scaled control (Fx / F_max, Fy / F_max, tau / tau_max).
    """

    def __init__(self, policy: Policy | str | os.PathLike[str], params: MothParams | None = None, *,
                 sparse: bool = True, config: SparseConfig | None = None, label: str = "policy") -> None:
        self.policy = policy if isinstance(policy, Policy) else load_policy(policy)
        self.model = PredictionModel() if params is None else PredictionModel(params=params)
        self.period = self.model.params.dt
        self.H = self.policy.horizon
        self.label = label
        self.sparse = bool(sparse)
        self.net: SparseNetwork | None = None
        self._prev = self.policy.prev_control_input
        g0 = 9 if self._prev else 6
        d_in = n_inputs(self.H, self._prev)
        self._z = np.zeros(d_in)  # input buffer, filled in place each step
        self._zs = self._z[:6]
        self._zr = self._z[g0:].reshape(self.H, 5)
        self._y = np.zeros(3)
        self._off = np.zeros(5)
        self._sidx = np.array(_STATE_IDX)
        self._gcols = np.array(_GOAL_COLS)
        self._drift = self.policy.features == "drift"
        self._vidx = np.array([1, 3, 1, 3, 5])  # xdot, ydot, xdot, ydot, thetadot of the state
        self._v = np.zeros(5)
        self._coef = drift_coefficients(self.H)
        self._tmp = np.zeros((self.H, 5))
        cp = self.policy.compress
        self._cc = None if cp is None else np.asarray(cp[0], np.float64)
        self._ci = None if cp is None else 1.0 / np.asarray(cp[1], np.float64)
        oc = self.policy.out_compress
        self._oc = None if oc is None else (np.asarray(oc[0], np.float64), np.asarray(oc[1], np.float64))
        self._q = None
        self._cstep = None
        single = (config or SparseConfig()).single_query
        self.compute_path = ("c" if single == "c" else "sx") if sparse else "numpy"
        self._w = np.zeros(3)
        self._u = np.zeros(3)
        if self.sparse:
            # float32 arithmetic inside the kernel: 15-16 us per stroke in flights against 18-19 us in
            # float64 (measured, quiet machine); the labels differ by ~1e-7 where 1e-3 matters
            cfg = config or SparseConfig(single_query="c", dtype="float32")
            self.net = SparseNetwork(self.policy.weights, self.policy.biases, self.policy.activation,
                                     x_scaler=self.policy.x_scaler, y_scaler=self.policy.y_scaler,
                                     config=cfg)
            # compiled before the clock starts
            if cfg.single_query == "c":
                self._q = self.net.predict_fast_one()  # one vectorcall into the single-query kernel
                ext = _step_ext()
                if ext is not None:  # inputs, network and bounds in one C call
                    fn, h, owner = self.net.single_query_handle()
                    self._cstep = ext.Step(fn, h, self.H, int(self._prev), int(self._drift), STROKE_S,
                                           self._cc, self._ci, *(self._oc or (None, None)), owner)
                    self.compute_path = "c-step"
            else:
                fn = self.net.raw_single_query()
                zp, yp = self._z.ctypes.data, self._y.ctypes.data

                def q(z: np.ndarray, y: np.ndarray) -> np.ndarray:  # the controller's own buffers
                    fn(zp, yp)
                    return y

                self._q = q
        self.reset()

    def reset(self) -> None:
        self._w_prev: np.ndarray | None = None
        self.last_solve_time = 0.0
        self.last_status = ""
        self._last_w: np.ndarray | None = None

    @property
    def last_w(self) -> np.ndarray | None:
        """The last stroke's scaled control (Fx / F_max, Fy / F_max, tau / tau_max), a copy; None
        before the first stroke."""
        return None if self._last_w is None else self._last_w.copy()

    def inputs(self, x, goal) -> np.ndarray:
        """The network inputs for state x (8,) and goal (H, 8) (fills and returns the input
        buffer): :func:`policy_inputs`, then the policy's feature transform and compression
        (:meth:`Policy.network_inputs`)."""
        z = self._z
        np.take(x, self._sidx, out=self._zs)
        if self._prev:
            z[6:9] = self._w_prev
        off = self._off
        off[0], off[1], off[4] = x[0], x[2], x[4]
        zr = self._zr
        np.take(goal, self._gcols, axis=1, out=zr)
        zr -= off
        if self._drift:
            np.take(x, self._vidx, out=self._v)
            np.multiply(self._coef, self._v, out=self._tmp)
            zr -= self._tmp
        if self._cc is not None and self._ci is not None:
            z -= self._cc
            z *= self._ci
            np.arcsinh(z, out=z)
        return z

    def step(self, x: ArrayLike, t: float, goal: ArrayLike) -> np.ndarray:
        """State x (8,), time t (s), goal (H, 8) goal states at the next H stroke ends -> controls
        (F g*cm/s^2, alpha rad, tau g*cm^2/s^2) of this stroke.  ``last_solve_time`` (s) is the
        whole call (inputs, network, bounds)."""
        t0 = time.perf_counter()
        cstep = self._cstep
        if cstep is not None and self._w_prev is self._w:  # after its first stroke: one C call
            # (in flight, between the plant's integrations, every line here runs cold: the old step
            # spent 4-6 us in Python around the call, more than the network itself)
            try:
                cstep(x, goal, self._w, self._u)
            except TypeError:  # not 8 / 8 H float64 values in C order: converted below
                pass
            else:
                u = self._u.copy()
                self.last_solve_time = time.perf_counter() - t0
                return u
        if type(x) is not np.ndarray or x.dtype != np.float64:
            x = np.asarray(x, np.float64)
        if type(goal) is not np.ndarray or goal.dtype != np.float64 or goal.shape != (self.H, 8):
            goal = np.asarray(goal, np.float64).reshape(self.H, 8)
        if self._w_prev is None:
            self._w_prev = initial_w_prev(x, self.model.params)
        if self._cstep is not None:
            w = self._w
            if self._w_prev is not w:  # set from outside (a DAgger rollout) or the first stroke
                w[:] = self._w_prev
            self._cstep(x, goal, w, self._u)  # a non-finite input keeps the previous control in w
            self._w_prev = self._last_w = w
            u = self._u.copy()
            self.last_solve_time = time.perf_counter() - t0
            self.last_status = "policy"
            return u
        z = self.inputs(x, goal)
        if self._q is not None:
            try:
                y = self._q(z, self._y)
                if self._oc is not None:
                    y = self._oc[0] + self._oc[1] * np.sinh(y)
                wx, wy, wt = y.tolist()
            except ValueError:  # a non-finite input: keep the previous control
                wx, wy, wt = self._w_prev.tolist()
        else:
            wx, wy, wt = self.policy.forward(z[None])[0].tolist()
        if not (math.isfinite(wx) and math.isfinite(wy) and math.isfinite(wt)):
            wx, wy, wt = self._w_prev.tolist()
        # the MPC's bounds: |(Fx, Fy)| <= F_max, |tau| <= tau_max
        r = math.hypot(wx, wy)
        if r > 1.0:
            wx, wy, r = wx / r, wy / r, 1.0
        wt = -1.0 if wt < -1.0 else (1.0 if wt > 1.0 else wt)
        self._w_prev = self._last_w = np.array([wx, wy, wt])
        u = np.array([r * F_MAX, math.atan2(wy, wx) % (2 * math.pi), wt * TAU_MAX])
        self.last_solve_time = time.perf_counter() - t0
        self.last_status = "policy"
        return u
