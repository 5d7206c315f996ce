"""A stored policy network (safe ``.npz``, no pickle) and :class:`PolicyController`, which flies it
through the sparse inference path (:class:`moth_ocp.inference.SparseNetwork`).

File format (``numpy.savez_compressed``, read with ``allow_pickle=False``): ``meta`` (a JSON string:
format ``moth_ocp.policy``, version, sizes, activation, horizon, input names/units, label names,
``prev_control_input`` (whether the previous control is an input: ``6 + 5 H`` inputs without it,
``9 + 5 H`` with it; files without the key have it), sparsity, the command and settings that made
it), ``W0.. W{L-1}`` (n_in, n_out) float64 with zeros
where pruned, ``b0..``, and the min-max scalers ``x_lo, x_hi, y_lo, y_hi``.
"""

from __future__ import annotations

import json
import math
import os
import time
import zipfile
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from .._util import atomic_write
from ..control import PredictionModel
from ..data import MinMaxScaler
from ..inference import SparseConfig, SparseNetwork
from ..model import MothParams
from ._features import _STATE_IDX, F_MAX, TAU_MAX, n_inputs

_GOAL_COLS = [0, 2, 1, 3, 4]  # x_g, y_g, xdot_g, ydot_g, theta_g (minus x, y, 0, 0, theta)

__all__ = ["POLICY_FORMAT", "Policy", "load_policy", "save_policy", "PolicyController", "initial_w_prev"]

POLICY_FORMAT = "moth_ocp.policy"
POLICY_VERSION = 1


@dataclass
class Policy:
    """weights [(n_in, n_out)], biases [(n_out,)], activation, x_scaler / y_scaler, meta (dict)."""

    weights: list
    biases: list
    activation: str
    x_scaler: MinMaxScaler
    y_scaler: MinMaxScaler
    meta: dict = field(default_factory=dict)

    @property
    def horizon(self) -> int:
        return int(self.meta["horizon"])

    @property
    def prev_control_input(self) -> bool:
        """Whether the inputs include the previous control (files before this key: yes)."""
        return bool(self.meta.get("prev_control_input", True))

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
        """Reference numpy forward pass on physical inputs (n, d_in) -> scaled labels (n, 3)."""
        h = self.x_scaler.transform(np.asarray(X, np.float64))
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < len(self.weights) - 1:
                h = np.tanh(h) if self.activation == "tanh" else np.arctan(h)
        return self.y_scaler.inverse_transform(h)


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
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))  # type: ignore[arg-type]  # numpy's stub matches **kwds against allow_pickle: bool
    return path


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
    return Policy(ws, bs, str(meta["activation"]), xs, ys, meta)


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

    policy: a :class:`Policy` or a path.  sparse: run through the compiled sparse path
    (``SparseNetwork.predict_one``, CasADi SX code generation) - else the numpy reference.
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
        self._zr = self._z[g0:].reshape(self.H, 5)
        self._y = np.zeros(3)
        self._off = np.zeros(5)
        if self.sparse:
            self.net = SparseNetwork(self.policy.weights, self.policy.biases, self.policy.activation,
                                     x_scaler=self.policy.x_scaler, y_scaler=self.policy.y_scaler,
                                     config=config or SparseConfig(single_query="sx"))
            self._fn = self.net.raw_single_query()  # compiled before the clock starts
            self._zp, self._yp = self._z.ctypes.data, self._y.ctypes.data
        self.reset()

    def reset(self) -> None:
        self._w_prev: np.ndarray | None = None
        self.last_solve_time = 0.0
        self.last_status = ""
        self.last_w: np.ndarray | None = None

    def inputs(self, x, goal) -> np.ndarray:
        """The network inputs for state x and goal (H, 8) (fills and returns the input buffer;
        the same values as :func:`policy_inputs`)."""
        z = self._z
        z[:6] = x[_STATE_IDX]
        if self._prev:
            z[6:9] = self._w_prev
        off = self._off
        off[0], off[1], off[4] = x[0], x[2], x[4]
        np.subtract(goal[:, _GOAL_COLS], off, out=self._zr)
        return z

    def step(self, x: ArrayLike, t: float, goal: ArrayLike) -> np.ndarray:
        t0 = time.perf_counter()
        x = np.asarray(x, np.float64)
        goal = np.asarray(goal, np.float64).reshape(self.H, 8)
        if self._w_prev is None:
            self._w_prev = initial_w_prev(x, self.model.params)
        z = self.inputs(x, goal)
        if self.net is not None:
            self._fn(self._zp, self._yp)
            w = self._y
        else:
            w = self.policy.predict_dense(z[None])[0]
        if not (math.isfinite(w[0]) and math.isfinite(w[1]) and math.isfinite(w[2])):
            w = self._w_prev
        # the MPC's bounds: |(Fx, Fy)| <= F_max, |tau| <= tau_max
        wx, wy, wt = float(w[0]), float(w[1]), float(w[2])
        r = math.hypot(wx, wy)
        if r > 1.0:
            wx, wy, r = wx / r, wy / r, 1.0
        wt = -1.0 if wt < -1.0 else (1.0 if wt > 1.0 else wt)
        self._w_prev = np.array([wx, wy, wt])
        self.last_w = self._w_prev
        u = np.array([r * F_MAX, math.atan2(wy, wx) % (2 * math.pi), wt * TAU_MAX])
        self.last_solve_time = time.perf_counter() - t0
        self.last_status = "policy"
        return u
