"""Sparse inference for pruned networks: pruned weights are skipped, not multiplied by zero.

A pruned network (per-layer weights ``W_i`` (n_in, n_out) with zeros where pruned, biases ``b_i``)
is first simplified exactly (:func:`compact_layers`): a hidden neuron without incoming weights
outputs the constant act(b) and is folded into the next layer's bias; a hidden neuron without
outgoing weights is removed.  Then the compiled paths (the default ones first):

* ``blocked`` (batches; ``_blocked.py`` + ``_kernels.c``): batch as the inner, contiguous
  dimension, blocks of queries in vector registers, one broadcast-FMA per nonzero and vector, the
  tanh applied to the registers, per layer the sparse or the dense kernel (timed at load), blocks
  split over pthreads.
* ``c`` (single query): one C call for the whole network, called through a tiny CPython
  extension (ctypes where Python's headers are missing).  Three kernels (``single_kernel``):
  windowed permutes (AVX-512: output neurons in blocks of one vector, inputs in windows of two
  vectors, a two-register permute and an FMA per step, no gathers), SELL-C-sigma (neurons sorted
  by their nonzeros, one vector of neurons per group, gathered inputs: the fallback without
  AVX-512) and the network's own straight-line C (``_export.py``'s source: the steps of those
  layouts with the weights, offsets and windows known to the compiler), compiled on first use.

* ``sx``: the network as a CasADi SX expression (:func:`network_function`): pruned weights are
  structural zeros of the weight matrices, so they never enter the graph.  CasADi's own code
  generator turns it into scalar straight-line C for the single query (``predict_one``); the
  lane-parallel translator :func:`moth_ocp.integrate.sx_to_lane_c` (the fast integrator's) turns
  it into block-of-lanes C for batches of small networks (:class:`LaneKernel`; gcc needs minutes
  for graphs of tens of thousands of instructions, so large networks use the CSR kernel).
* ``csr``: a compressed-sparse-row kernel (C, weights as data) vectorised over a block of
  ``lanes`` queries (structure of arrays): one broadcast-FMA per remaining weight and lane
  vector.  Batches are split over threads (the C code runs without the GIL).

Everything is compiled with gcc (``-O2``/``-O3 -march=native``) and cached on disk like the fast
integrator (``$MOTH_OCP_CACHE`` or ``~/.cache/moth_ocp``); loaded with ctypes.  Inputs and outputs
are physical (network input/output units) when scalers are given, else scaled.
"""

from __future__ import annotations

import ctypes
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._util import as_batch, build_shared_library
from ..integrate import sx_to_lane_c
from ._blocked import BlockedKernel
from ._export import network_c_source

if TYPE_CHECKING:
    from ..data import MinMaxScaler

__all__ = ["SparseConfig", "SparseNetwork", "LaneKernel", "compact_layers", "network_function",
           "dense_forward", "layers_from_params"]

_ACTS = {"tanh": 1, "arctan": 2}
_LOCK = threading.Lock()
_LIBS: dict[str, ctypes.CDLL] = {}


def _compile(src: str, stem: str, flags: list[str]) -> ctypes.CDLL:
    """Compile C source to a cached shared library and load it (libmvec when it links)."""
    with _LOCK:
        lib = build_shared_library(
            src, stem, flags, link_flags=("-fPIC", "-shared"),
            note="compiling a sparse network kernel (once, ~1 s; then cached) ...",
            no_compiler="sparse inference needs a C compiler (gcc or cc on PATH, or $CC)")
        if str(lib) not in _LIBS:
            _LIBS[str(lib)] = ctypes.CDLL(str(lib))
        return _LIBS[str(lib)]


# ------------------------------------------------------------------------------------- structure
def layers_from_params(params, masks=None, index: int | None = None):
    """Effective (masked) float64 weights [(n_in, n_out)] and biases [(n_out,)] of one network.

    params/masks: ``nets.MLPParams`` (stacked (P, ...) with ``index``, or one network with None).
    """
    def pick(a):
        a = np.asarray(a, np.float64)
        return a if index is None else a[index]

    ws = [pick(w) for w in params.weights]
    bs = [pick(b) for b in params.biases]
    if masks is not None:
        ws = [w * (pick(m) > 0) for w, m in zip(ws, masks.weights, strict=True)]
        bs = [b * (pick(m) > 0) for b, m in zip(bs, masks.biases, strict=True)]
    return ws, bs


def _act_np(name: str):
    if name not in _ACTS:
        raise ValueError(f"activation must be one of {sorted(_ACTS)}, got {name!r}")
    return np.tanh if name == "tanh" else np.arctan


def dense_forward(weights: Sequence[np.ndarray], biases: Sequence[np.ndarray], X: ArrayLike,
                  activation: str = "tanh") -> np.ndarray:
    """Plain float64 numpy forward pass: X (n, d_in) scaled -> (n, d_out) scaled (reference)."""
    act = _act_np(activation)
    h = np.asarray(X, np.float64)
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        h = h @ w + b
        if i < len(weights) - 1:
            h = act(h)
    return h


def compact_layers(weights: Sequence[np.ndarray], biases: Sequence[np.ndarray], activation: str = "tanh"):
    """Exact structural simplification of a pruned MLP.

    weights: list of (n_in, n_out) arrays (zeros = pruned); biases: list of (n_out,).
    Returns (weights, biases, info) computing the same function: hidden neurons without incoming
    weights become constants folded into the next bias; hidden neurons without outgoing weights
    are removed.  Input and output widths are kept.  info: nonzero weights before/after and the
    kept hidden widths.
    """
    act = _act_np(activation)
    ws = [np.array(w, np.float64) for w in weights]
    bs = [np.array(b, np.float64) for b in biases]
    if len(ws) != len(bs) or not ws:
        raise ValueError("compact_layers: need as many bias vectors as weight matrices (>= 1)")
    nnz0 = int(sum(np.count_nonzero(w) for w in ws))
    changed = True
    while changed:
        changed = False
        for i in range(len(ws) - 1):  # hidden layer i = output of ws[i]
            dead_in = ~np.any(ws[i] != 0, axis=0)  # no incoming weight: constant act(b)
            if dead_in.any():
                c = act(bs[i][dead_in])
                bs[i + 1] = bs[i + 1] + c @ ws[i + 1][dead_in]
            dead_out = ~np.any(ws[i + 1] != 0, axis=1)  # no outgoing weight: unused
            drop = dead_in | dead_out
            if drop.any() and not drop.all():
                keep = ~drop
                ws[i], bs[i] = ws[i][:, keep], bs[i][keep]
                ws[i + 1] = ws[i + 1][keep]
                changed = True
            elif drop.all() and ws[i].shape[1] > 1:  # a constant or unused layer: one zero neuron
                ws[i] = np.zeros((ws[i].shape[0], 1))
                bs[i] = np.zeros(1)
                ws[i + 1] = np.zeros((1, ws[i + 1].shape[1]))
    info = {"nnz_before": nnz0, "nnz_after": int(sum(np.count_nonzero(w) for w in ws)),
            "hidden_widths": [int(w.shape[1]) for w in ws[:-1]],
            "n_dense": int(sum(w.size for w in weights))}
    return ws, bs, info


def network_function(weights: Sequence[np.ndarray], biases: Sequence[np.ndarray], activation: str = "tanh", *,
                     x_scaler: MinMaxScaler | None = None, y_scaler: MinMaxScaler | None = None,
                     name: str = "moth_net") -> ca.Function:
    """The network as a CasADi SX Function ``name(x[d_in]) -> y[d_out]``.

    Weights enter as sparse constant matrices: pruned entries are structural zeros and never
    appear in the expression graph.  With scalers, x and y are physical (the scaling is part of
    the graph), else scaled.
    """
    if activation not in _ACTS:
        raise ValueError(f"activation must be one of {sorted(_ACTS)}, got {activation!r}")
    d_in = int(np.shape(weights[0])[0])
    x = ca.SX.sym("x", d_in)
    h = x
    if x_scaler is not None:
        span = np.where(x_scaler.hi > x_scaler.lo, x_scaler.hi - x_scaler.lo, 1.0)
        h = (h - ca.DM(x_scaler.lo)) / ca.DM(span) - 0.5
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        wt = np.asarray(w, np.float64).T  # (n_out, n_in)
        c, r = np.nonzero(wt.T)  # column-major order: the order of CasADi's nonzeros
        sp = ca.Sparsity.triplet(wt.shape[0], wt.shape[1], r.tolist(), c.tolist())
        W = ca.DM(sp, wt[r, c].tolist()) if len(r) else ca.DM(wt.shape[0], wt.shape[1])
        h = ca.mtimes(W, h) + ca.DM(np.asarray(b, np.float64))
        if i < len(weights) - 1:
            h = ca.tanh(h) if activation == "tanh" else ca.atan(h)
    if y_scaler is not None:
        span = np.where(y_scaler.hi > y_scaler.lo, y_scaler.hi - y_scaler.lo, 1.0)
        h = (h + 0.5) * ca.DM(span) + ca.DM(y_scaler.lo)
    return ca.Function(name, [x], [ca.densify(h)], ["x"], ["y"])


# ------------------------------------------------------------------------------------- C kernels
_MVEC = """#if defined(MOTH_USE_MVEC)
__attribute__((simd("notinbranch"))) double tanh(double);
__attribute__((simd("notinbranch"))) double atan(double);
__attribute__((simd("notinbranch"))) float tanhf(float);
__attribute__((simd("notinbranch"))) float atanf(float);
#endif"""

_CSR_KERNEL = r"""
#include <math.h>
%(mvec)s
typedef %(real)s real;
#define LB %(lanes)d
#define TANH %(tanh)s
#define ATAN %(atan)s
static void activate(real *restrict g, long n, int a) {
  if (a == 1) { for (long q = 0; q < n; ++q) g[q] = TANH(g[q]); }
  else if (a == 2) { for (long q = 0; q < n; ++q) g[q] = ATAN(g[q]); }
}
/* one query, four partial sums per neuron (hides the FMA latency) */
void csr_one(const real *restrict x, real *restrict y, int nl, const int *restrict meta,
             const int *restrict rowptr, const int *restrict col, const real *restrict val,
             const real *restrict bias, const real *restrict xs, const real *restrict ys,
             int maxw, real *restrict work) {
  int d_in = meta[0], d_out = meta[6 * (nl - 1) + 1];
  real *h = work, *g = work + maxw;
  for (int k = 0; k < d_in; ++k) h[k] = x[k] * xs[k] + xs[d_in + k];
  for (int l = 0; l < nl; ++l) {
    const int *mt = meta + 6 * l;
    const int *rp = rowptr + mt[2];
    const int *ci = col + mt[3];
    const real *v = val + mt[3];
    const real *bb = bias + mt[4];
    for (int i = 0; i < mt[1]; ++i) {
      real a0 = bb[i], a1 = 0, a2 = 0, a3 = 0;
      int p = rp[i], e = rp[i + 1];
      for (; p + 4 <= e; p += 4) {
        a0 += v[p] * h[ci[p]]; a1 += v[p + 1] * h[ci[p + 1]];
        a2 += v[p + 2] * h[ci[p + 2]]; a3 += v[p + 3] * h[ci[p + 3]];
      }
      for (; p < e; ++p) a0 += v[p] * h[ci[p]];
      g[i] = (a0 + a1) + (a2 + a3);
    }
    activate(g, mt[1], mt[5]);
    real *t = h; h = g; g = t;
  }
  for (int k = 0; k < d_out; ++k) y[k] = h[k] * ys[k] + ys[d_out + k];
}
/* meta, 6 ints per layer: n_in, n_out, rowptr offset, nnz offset, bias offset, activation
   (0 linear, 1 tanh, 2 arctan).  Row i of layer l holds the weights into output neuron i. */
void csr_forward(long n, const real *restrict x, real *restrict y, int nl, const int *restrict meta,
                 const int *restrict rowptr, const int *restrict col, const real *restrict val,
                 const real *restrict bias, const real *restrict xs, const real *restrict ys,
                 int maxw, real *restrict work) {
  int d_in = meta[0], d_out = meta[6 * (nl - 1) + 1];
  real *h0 = work, *h1 = work + (long)maxw * LB;
  for (long b = 0; b < n; b += LB) {
    int m = (n - b) < LB ? (int)(n - b) : LB;
    real *h = h0, *g = h1;
    for (int k = 0; k < d_in; ++k) {
      for (int j = 0; j < m; ++j) h[k * LB + j] = x[(b + j) * d_in + k] * xs[k] + xs[d_in + k];
      for (int j = m; j < LB; ++j) h[k * LB + j] = 0;
    }
    for (int l = 0; l < nl; ++l) {
      const int *mt = meta + 6 * l;
      int no = mt[1], a = mt[5];
      const int *rp = rowptr + mt[2];
      const int *ci = col + mt[3];
      const real *v = val + mt[3];
      const real *bb = bias + mt[4];
      for (int i = 0; i < no; ++i) {
        real acc[LB];
        for (int j = 0; j < LB; ++j) acc[j] = bb[i];
        for (int p = rp[i]; p < rp[i + 1]; ++p) {
          const real w = v[p];
          const real *restrict hc = h + (long)ci[p] * LB;
          for (int j = 0; j < LB; ++j) acc[j] += w * hc[j];
        }
        real *restrict o = g + (long)i * LB;
        for (int j = 0; j < LB; ++j) o[j] = acc[j];
      }
      activate(g, (long)no * LB, a);
      real *t = h; h = g; g = t;
    }
    for (int j = 0; j < m; ++j)
      for (int k = 0; k < d_out; ++k) y[(b + j) * d_out + k] = h[k * LB + j] * ys[k] + ys[d_out + k];
  }
}
/* one query at a time over n rows (the single-query latency of this kernel) */
void csr_serial(long n, const real *restrict x, real *restrict y, int nl, const int *restrict meta,
                const int *restrict rowptr, const int *restrict col, const real *restrict val,
                const real *restrict bias, const real *restrict xs, const real *restrict ys,
                int maxw, real *restrict work) {
  int d_in = meta[0], d_out = meta[6 * (nl - 1) + 1];
  for (long r = 0; r < n; ++r)
    csr_one(x + r * d_in, y + r * d_out, nl, meta, rowptr, col, val, bias, xs, ys, maxw, work);
}
"""

_CSR_FLAGS = ["-O3", "-march=native", "-ffp-contract=fast", "-fno-math-errno"]
_SX_FLAGS = ["-O2", "-march=native", "-ffp-contract=fast", "-fno-math-errno"]


def _csr_lib(real: str, lanes: int) -> ctypes.CDLL:
    src = _CSR_KERNEL % {"mvec": _MVEC, "real": real, "lanes": lanes,
                         "tanh": "tanh" if real == "double" else "tanhf",
                         "atan": "atan" if real == "double" else "atanf"}
    lib = _compile(src, f"moth_csr_{real}_{lanes}", _CSR_FLAGS)
    dt = np.float64 if real == "double" else np.float32
    rp = np.ctypeslib.ndpointer(dt, flags="C_CONTIGUOUS")
    ip = np.ctypeslib.ndpointer(np.int32, flags="C_CONTIGUOUS")
    lib.csr_one.restype = None
    lib.csr_one.argtypes = [rp, rp, ctypes.c_int, ip, ip, ip, rp, rp, rp, rp, ctypes.c_int, rp]
    for fn in (lib.csr_forward, lib.csr_serial):
        fn.restype = None
        fn.argtypes = [ctypes.c_long, rp, rp, ctypes.c_int, ip, ip, ip, rp, rp, rp, rp, ctypes.c_int, rp]
    return lib


@dataclass(frozen=True)
class SparseConfig:
    """dtype: "float64" or "float32" (the batched kernels' arithmetic); threads: batch threads
    (None: all cores); compact: apply :func:`compact_layers`; min_rows_per_thread: smaller batches
    run on one thread.

    kernel: "blocked" (``_kernels.c``: batch as the inner dimension, blocks of ``vectors`` vector
    registers of queries (64 bytes each with AVX-512, 32 with AVX2), per layer sparse or dense as
    ``layer_modes`` says: "auto" times both at load time, or "sparse"/"dense") or "csr" (the
    earlier kernel, ``lanes`` queries per block).
    single_query: "c" (one C call for the whole network, in ``dtype``), "sx" (CasADi codegen,
    compiled -O2) or "csr" (the CSR kernel with one lane).  single_kernel: the "c" path's kernel:
    "window" (windowed two-register permutes, no gathers; AVX-512 builds only), "sell"
    (SELL-C-sigma with vector gathers), "code" (the network's own straight-line C, the source of
    ``moth-ocp export-c``, compiled on first use and cached: about 2 s for the 93 % paper network)
    or "auto" (makes those this build has, times them on first use, keeps the fastest)."""

    dtype: str = "float64"
    lanes: int = 16
    threads: int | None = None
    compact: bool = True
    single_query: str = "c"
    min_rows_per_thread: int = 4096
    kernel: str = "blocked"
    vectors: int = 4
    layer_modes: str = "auto"
    single_kernel: str = "auto"

    def __post_init__(self) -> None:
        if self.dtype not in ("float64", "float32"):
            raise ValueError(f"SparseConfig.dtype must be 'float64' or 'float32', got {self.dtype!r}")
        if not isinstance(self.lanes, int) or not 1 <= self.lanes <= 256:
            raise ValueError(f"SparseConfig.lanes must be an integer in [1, 256], got {self.lanes!r}")
        if self.threads is not None and (not isinstance(self.threads, int) or self.threads < 1):
            raise ValueError(f"SparseConfig.threads must be None or an integer >= 1, got {self.threads!r}")
        if self.single_query not in ("c", "sx", "csr"):
            raise ValueError("SparseConfig.single_query must be 'c', 'sx' or 'csr', "
                             f"got {self.single_query!r}")
        if self.kernel not in ("blocked", "csr"):
            raise ValueError(f"SparseConfig.kernel must be 'blocked' or 'csr', got {self.kernel!r}")
        if not isinstance(self.vectors, int) or not 1 <= self.vectors <= 8:
            raise ValueError(f"SparseConfig.vectors must be an integer in [1, 8], got {self.vectors!r}")
        if self.single_kernel not in ("auto", "window", "sell", "code"):
            raise ValueError("SparseConfig.single_kernel must be 'auto', 'window', 'sell' or 'code', "
                             f"got {self.single_kernel!r}")
        if self.layer_modes not in ("auto", "sparse", "dense"):
            raise ValueError("SparseConfig.layer_modes must be 'auto', 'sparse' or 'dense', "
                             f"got {self.layer_modes!r}")
        if not isinstance(self.min_rows_per_thread, int) or self.min_rows_per_thread < 1:
            raise ValueError("SparseConfig.min_rows_per_thread must be an integer >= 1, "
                             f"got {self.min_rows_per_thread!r}")


def _affine(scaler, d: int, inverse: bool) -> np.ndarray:
    """(2 d,) scale then shift: forward x_s = x * a + c; inverse y = y_s * a + c."""
    if scaler is None:
        return np.concatenate([np.ones(d), np.zeros(d)])
    lo, hi = np.asarray(scaler.lo, np.float64), np.asarray(scaler.hi, np.float64)
    span = np.where(hi > lo, hi - lo, 1.0)
    if inverse:
        return np.concatenate([span, 0.5 * span + lo])
    return np.concatenate([1.0 / span, -lo / span - 0.5])


class SparseNetwork:
    """A pruned network compiled for sparse inference (see the module docstring).

    weights: list of (n_in, n_out) arrays with zeros where pruned; biases: list of (n_out,);
    activation: "tanh" or "arctan".  x_scaler/y_scaler (``MinMaxScaler``): when given, ``predict``
    takes physical inputs (n, 10) and returns physical outputs (n, 7); otherwise scaled.
    """

    def __init__(self, weights: Sequence[np.ndarray], biases: Sequence[np.ndarray], activation: str = "tanh",
                 *, x_scaler: MinMaxScaler | None = None, y_scaler: MinMaxScaler | None = None,
                 config: SparseConfig | None = None):
        self.config = SparseConfig() if config is None else config
        if not isinstance(self.config, SparseConfig):
            raise TypeError(f"config must be a SparseConfig, got {type(self.config).__name__}")
        _act_np(activation)
        self.activation = activation
        ws = [np.asarray(w, np.float64) for w in weights]
        bs = [np.asarray(b, np.float64).ravel() for b in biases]
        for i in range(len(ws)):
            if ws[i].ndim != 2 or bs[i].shape != (ws[i].shape[1],):
                raise ValueError(f"layer {i}: weight {ws[i].shape} and bias {bs[i].shape} do not match")
            if i and ws[i].shape[0] != ws[i - 1].shape[1]:
                raise ValueError(f"layer {i}: {ws[i].shape[0]} inputs but layer {i - 1} has "
                                 f"{ws[i - 1].shape[1]} outputs")
            if not (np.all(np.isfinite(ws[i])) and np.all(np.isfinite(bs[i]))):
                raise ValueError(f"layer {i}: non-finite weights or biases")
        self.n_dense = int(sum(w.size for w in ws))
        self.nnz_pruned = int(sum(np.count_nonzero(w) for w in ws))
        if self.config.compact:
            ws, bs, info = compact_layers(ws, bs, activation)
        else:
            info = {"nnz_before": self.nnz_pruned, "nnz_after": self.nnz_pruned,
                    "hidden_widths": [int(w.shape[1]) for w in ws[:-1]], "n_dense": self.n_dense}
        self.weights, self.biases, self.info = ws, bs, info
        self.d_in, self.d_out = ws[0].shape[0], ws[-1].shape[1]
        self.x_scaler, self.y_scaler = x_scaler, y_scaler
        self._dt = np.float64 if self.config.dtype == "float64" else np.float32
        self._pack()
        self._lib = _csr_lib("double" if self._dt == np.float64 else "float", self.config.lanes)
        self._blk: BlockedKernel | None = None
        if self.config.kernel == "blocked":
            self._blk = BlockedKernel(self.weights, self.biases, activation, self._xs, self._ys, self._dt,
                                      self.config.vectors, self.config.layer_modes,
                                      single=self.config.single_kernel, code_source=network_c_source)
        self._one: BlockedKernel | None = None
        self._query: Callable[..., np.ndarray] | None = None  # predict_one_into's bound callable
        self._sx_lib: ctypes.CDLL | None = None
        self._lazy_lock = threading.RLock()  # the lazily built single-query kernels: built once
        self.compile_seconds: dict[str, float] = {}

    @classmethod
    def from_params(cls, params, masks, mlp, index: int | None = 0, **kw) -> SparseNetwork:
        """From ``nets`` stacked parameters and masks (network ``index``) and an ``MLPConfig``."""
        ws, bs = layers_from_params(params, masks, index)
        return cls(ws, bs, mlp.activation, **kw)

    @property
    def nnz(self) -> int:
        """Weights the kernels multiply (after compaction)."""
        return int(self.info["nnz_after"])

    def _pack(self) -> None:
        meta, rowptr, col, val, bias = [], [], [], [], []
        roff = noff = boff = 0
        n_layers = len(self.weights)
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            wt = w.T  # (n_out, n_in): CSR rows = output neurons
            r, c = np.nonzero(wt)
            counts = np.bincount(r, minlength=wt.shape[0])
            rp = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
            a = 0 if i == n_layers - 1 else _ACTS[self.activation]
            meta += [wt.shape[1], wt.shape[0], roff, noff, boff, a]
            rowptr.append(rp)
            col.append(c.astype(np.int32))
            val.append(wt[r, c])
            bias.append(b)
            roff += len(rp)
            noff += len(c)
            boff += len(b)
        self._meta = np.asarray(meta, np.int32)
        self._rowptr = np.ascontiguousarray(np.concatenate(rowptr), np.int32)
        self._col = np.ascontiguousarray(np.concatenate(col) if noff else np.zeros(1), np.int32)
        self._val = np.ascontiguousarray(np.concatenate(val) if noff else np.zeros(1), self._dt)
        self._bias = np.ascontiguousarray(np.concatenate(bias), self._dt)
        self._xs = np.ascontiguousarray(_affine(self.x_scaler, self.d_in, False), self._dt)
        self._ys = np.ascontiguousarray(_affine(self.y_scaler, self.d_out, True), self._dt)
        self._maxw = int(max([self.d_in] + [w.shape[1] for w in self.weights]))

    def _args(self, lanes: int):
        work = np.zeros(2 * self._maxw * lanes, self._dt)
        return (len(self.weights), self._meta, self._rowptr, self._col, self._val, self._bias,
                self._xs, self._ys, self._maxw, work)

    @property
    def layer_modes(self) -> list[str]:
        """The batched kernel's choice per layer ("sparse"/"dense"; all "csr" for kernel="csr")."""
        return list(self._blk.modes) if self._blk is not None else ["csr"] * len(self.weights)

    def _check(self, X: ArrayLike) -> np.ndarray:
        X = np.asarray(X)
        if X.ndim != 2 or X.shape[1] != self.d_in or not np.all(np.isfinite(X)):
            as_batch(X, "inputs", self.d_in)  # raises, naming the row and column
        return np.ascontiguousarray(X, self._dt)

    def predict(self, X: ArrayLike, threads: int | None = None) -> np.ndarray:
        """Batched CSR kernel: X (n, d_in) -> (n, d_out), in the kernel's dtype."""
        X = self._check(X)
        n = len(X)
        Y = np.empty((n, self.d_out), self._dt)
        if n == 0:
            return Y
        t = threads or self.config.threads or os.cpu_count() or 1
        t = max(1, min(t, n // self.config.min_rows_per_thread))
        if self._blk is not None:
            return self._blk(X, t)
        if t == 1:
            self._lib.csr_forward(n, X, Y, *self._args(self.config.lanes))
            return Y
        bounds = np.linspace(0, n, t + 1).astype(int)
        bounds[1:-1] = (bounds[1:-1] // self.config.lanes) * self.config.lanes

        def part(k):
            s, e = bounds[k], bounds[k + 1]
            if e > s:
                xs, ys = X[s:e], np.empty((e - s, self.d_out), self._dt)
                self._lib.csr_forward(e - s, xs, ys, *self._args(self.config.lanes))
                Y[s:e] = ys

        with ThreadPoolExecutor(t) as ex:
            list(ex.map(part, range(t)))
        return Y

    # --------------------------------------------------------------- single query paths
    def sx_function(self) -> ca.Function:
        """The compacted network as an SX Function (physical in/out when scalers were given)."""
        return network_function(self.weights, self.biases, self.activation, x_scaler=self.x_scaler,
                                y_scaler=self.y_scaler)

    def _sx(self) -> ctypes.CDLL:
        if self._sx_lib is not None:
            return self._sx_lib
        with self._lazy_lock:
            return self._build_sx()

    def _build_sx(self) -> ctypes.CDLL:
        if self._sx_lib is None:
            f = self.sx_function()
            cg = ca.CodeGenerator("moth_net", {"with_header": False, "casadi_real": "double",
                                               "casadi_int": "long long int"})
            cg.add(f)
            sz_w, sz_iw = max(1, f.sz_w()), max(1, f.sz_iw())
            nin, nout = max(1, f.sz_arg()), max(1, f.sz_res())
            src = cg.dump() + f"""
int net_one(const double *x, double *y) {{
  const double *arg[{nin}] = {{x}}; double *res[{nout}] = {{y}};
  long long int iw[{sz_iw}]; double w[{sz_w}];
  return moth_net(arg, res, iw, w, 0);
}}
void net_serial(long n, const double *x, double *y) {{
  for (long r = 0; r < n; ++r) net_one(x + r * {self.d_in}, y + r * {self.d_out});
}}
"""
            t0 = time.perf_counter()
            lib = _compile(src, "moth_net_sx", _SX_FLAGS)
            self.compile_seconds["sx"] = time.perf_counter() - t0
            dp = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
            lib.net_one.restype = ctypes.c_int
            lib.net_one.argtypes = [dp, dp]
            lib.net_serial.restype = None
            lib.net_serial.argtypes = [ctypes.c_long, dp, dp]
            self._sx_lib = lib
        return self._sx_lib

    def raw_single_query(self):
        """The compiled SX single query as a ctypes function ``fn(x_ptr, y_ptr) -> int`` of two raw
        float64 pointers (d_in and d_out values, physical units when scalers were given), for
        callers that keep their own buffers (no per-call array checks: the caller owns them)."""
        lib = self._sx()
        proto = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p)
        return proto(ctypes.cast(lib.net_one, ctypes.c_void_p).value)

    def predict_one(self, x: ArrayLike) -> np.ndarray:
        """One query x (d_in,) -> (d_out,) float64 with the configured single-query path."""
        if self.config.single_query == "c":
            return self._one_kernel().one(x)
        x = np.asarray(x, np.float64).ravel()
        if x.shape != (self.d_in,):
            raise ValueError(f"a single query has {self.d_in} values, got {x.shape}")
        if self.config.single_query == "sx":
            y = np.empty(self.d_out)
            self._sx().net_one(np.ascontiguousarray(x), y)
            return y
        return self.predict_serial(x[None], path="csr")[0].astype(np.float64)

    def _one_kernel(self) -> BlockedKernel:
        """The single-query kernel (one C call per query: ``wp_forward`` or ``one_forward``, as
        ``config.single_kernel`` says) in the configured dtype (float64 in and out either way)."""
        if self._one is None:
            with self._lazy_lock:
                if self._one is None:
                    self._one = self._blk if self._blk is not None else BlockedKernel(
                        self.weights, self.biases, self.activation, self._xs, self._ys, self._dt, 1,
                        "sparse", single=self.config.single_kernel, code_source=network_c_source)
        return self._one

    def predict_fast_one(self):
        """A bare callable ``q(x[, out])``: one query x (d_in,) float64 -> (d_out,) float64 (physical
        units when scalers were given), the "c" single-query path without the dispatch of
        :meth:`predict_one`: one vectorcall into C.  With ``out`` (a preallocated C-contiguous float64
        array of d_out values) it writes there and returns it, allocating nothing; x must be a
        float64 buffer of d_in values (TypeError otherwise; ValueError naming a NaN/inf input)."""
        return self._one_kernel().query()

    def single_query_handle(self) -> tuple[int, int, object]:
        """For C callers: ``(fn, handle, owner)``, the address of the compiled single-query function
        ``int fn(void *handle, const double *x, double *y)`` (the "c" path: x d_in float64 in, y d_out
        float64 out, physical units when scalers were given; returns 0, or 1 + the index of a
        non-finite input, or -1 when out of memory), the address of its handle, and the object that
        owns both: keep it alive while the addresses are in use."""
        k = self._one_kernel()
        h = k._one_handle()
        return int(k._fnp), int(h), k

    @property
    def single_query_kernel(self) -> str:
        """The "c" single-query path's kernel: "window", "sell" or "code" (built, and with "auto" chosen by
        timing, on first use)."""
        k = self._one_kernel()
        k._one_handle()
        return k.single_kernel

    def predict_one_into(self, x: ArrayLike, out: np.ndarray) -> np.ndarray:
        """One query x (d_in,) float64 -> ``out`` (d_out,) float64, preallocated by the caller and
        returned (the "c" path; no array is created per call).  Raises TypeError for an x or out
        that is not d_in / d_out C-contiguous float64 values, ValueError naming a NaN/inf input."""
        q = self._query
        if q is None:
            with self._lazy_lock:
                if self._query is None:
                    self._query = self._one_kernel().query()
                q = self._query
        return q(x, out)

    def predict_serial(self, X: ArrayLike, path: str | None = None) -> np.ndarray:
        """Rows evaluated one query at a time inside C (for single-query latency): X (n, d_in)."""
        path = path or self.config.single_query
        if path == "c":
            X = np.asarray(X, np.float64)
            if X.ndim != 2 or X.shape[1] != self.d_in:
                raise ValueError(f"inputs must have shape (n, {self.d_in}), got {X.shape}")
            return self._one_kernel().serial(X)
        if path == "sx":
            X = np.ascontiguousarray(np.asarray(X, np.float64))
            if X.ndim != 2 or X.shape[1] != self.d_in:
                raise ValueError(f"inputs must have shape (n, {self.d_in}), got {X.shape}")
            Y = np.empty((len(X), self.d_out))
            self._sx().net_serial(len(X), X, Y)
            return Y
        if path != "csr":
            raise ValueError(f"path must be 'c', 'sx' or 'csr', got {path!r}")
        X = self._check(X)
        Y = np.empty((len(X), self.d_out), self._dt)
        self._lib.csr_serial(len(X), X, Y, *self._args(1))
        return Y


# ------------------------------------------------------------------------------- lane translator
_LANE_DRIVER = r"""
void lane_batch(long n, const double *restrict x, double *restrict y) {
  double in[%(din)d * LANES], out[%(dout)d * LANES];
  for (long b = 0; b < n; b += LANES) {
    int m = (n - b) < LANES ? (int)(n - b) : LANES;
    for (int j = 0; j < LANES; ++j)
      for (int k = 0; k < %(din)d; ++k) in[k * LANES + j] = j < m ? x[(b + j) * %(din)d + k] : 0.0;
    %(name)s(in, out);
    for (int j = 0; j < m; ++j)
      for (int k = 0; k < %(dout)d; ++k) y[(b + j) * %(dout)d + k] = out[k * LANES + j];
  }
}
"""


class LaneKernel:
    """An SX Function of one vector input and output compiled with :func:`sx_to_lane_c` (the fast
    integrator's lane-parallel translator), evaluated over batches.  Meant for small graphs:
    ``max_instructions`` guards against graphs whose C takes gcc minutes to compile."""

    def __init__(self, f: ca.Function, lanes: int = 8, max_instructions: int = 20000):
        if f.n_in() != 1 or f.n_out() != 1:
            raise ValueError("LaneKernel: the function needs exactly one input and one output")
        if f.n_instructions() > max_instructions:
            raise ValueError(f"LaneKernel: {f.n_instructions()} SX instructions exceed max_instructions="
                             f"{max_instructions}; use SparseNetwork.predict (CSR kernel) instead")
        self.d_in, self.d_out = int(f.size1_in(0)), int(f.size1_out(0))
        name = "lane_" + f.name()
        src = "\n".join(["#include <math.h>", _MVEC, f"#define LANES {int(lanes)}",
                         sx_to_lane_c(f, name),
                         _LANE_DRIVER % {"din": self.d_in, "dout": self.d_out, "name": name}])
        t0 = time.perf_counter()
        self._lib = _compile(src, "moth_lane", _SX_FLAGS)
        self.compile_seconds = time.perf_counter() - t0
        dp = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
        self._lib.lane_batch.restype = None
        self._lib.lane_batch.argtypes = [ctypes.c_long, dp, dp]

    def __call__(self, X: ArrayLike) -> np.ndarray:
        X = np.ascontiguousarray(np.asarray(X, np.float64))
        if X.ndim != 2 or X.shape[1] != self.d_in:
            raise ValueError(f"inputs must have shape (n, {self.d_in}), got {X.shape}")
        Y = np.empty((len(X), self.d_out))
        self._lib.lane_batch(len(X), X, Y)
        return Y
