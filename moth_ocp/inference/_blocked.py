"""The batched kernel of ``_kernels.c`` (batch as the inner, contiguous dimension): packing of a
compacted network, the per-layer choice between the sparse (CSR) and the dense kernel, and the
ctypes binding.  Used by :class:`moth_ocp.inference.SparseNetwork`."""

from __future__ import annotations

import ctypes
import os
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from .._util import build_extension, build_shared_library

__all__ = ["BlockedKernel", "blocked_lib", "sell_layout", "window_layout", "window_order"]

_SRC = Path(__file__).with_name("_kernels.c")
_FLAGS = ["-O3", "-march=native", "-fno-math-errno", "-ffp-contract=fast", "-pthread"]
_LOCK = threading.Lock()
_LIBS: dict[tuple[str, int], ctypes.CDLL] = {}
_ACT = {"tanh": 1, "arctan": 2}


_EXT: list = []


def _one_ext():
    """The CPython extension module ``_one_ext.c`` (``call`` and ``Query``), or None when Python's
    headers or a compiler are missing."""
    with _LOCK:
        if not _EXT:
            try:
                src = _SRC.with_name("_one_ext.c").read_text()
                _EXT.append(build_extension(src, "moth_one_ext", what="the single-query extension"))
            except (OSError, RuntimeError, ImportError, KeyError):
                _EXT.append(None)
        return _EXT[0]


def blocked_lib(real: str, nv: int) -> ctypes.CDLL:
    """The compiled kernel for ``real`` ("double"/"float") with ``nv`` 64-byte vectors per block."""
    key = (real, int(nv))
    with _LOCK:
        if key not in _LIBS:
            flags = [
                *_FLAGS,
                f"-DREAL={real}",
                f"-DREAL_IS_DOUBLE={int(real == 'double')}",
                f"-DNV={int(nv)}",
            ]
            path = build_shared_library(
                _SRC.read_text(),
                f"moth_blocked_{real}_{nv}",
                flags,
                link_flags=("-fPIC", "-shared"),
                what="the batched sparse kernel",
                no_compiler="sparse inference needs a C compiler (gcc or cc on PATH, or $CC)",
            )
            lib = ctypes.CDLL(str(path))
            dt = np.float64 if real == "double" else np.float32
            rp = np.ctypeslib.ndpointer(dt, flags="C_CONTIGUOUS")
            ip = np.ctypeslib.ndpointer(np.int32, flags="C_CONTIGUOUS")
            lib.blk_forward.restype = ctypes.c_int
            vp = ctypes.c_void_p
            lib.blk_forward.argtypes = [
                ctypes.c_long,
                vp,
                vp,
                ctypes.c_int,
                vp,
                vp,
                vp,
                vp,
                vp,
                vp,
                vp,
                vp,
                ctypes.c_int,
                ctypes.c_int,
            ]
            lib.blk_time_layer.restype = ctypes.c_double
            lib.blk_time_layer.argtypes = [
                ctypes.c_int,
                ctypes.c_int,
                ctypes.c_int,
                ctypes.c_int,
                ip,
                ip,
                ip,
                rp,
                rp,
                rp,
                ctypes.c_int,
            ]
            lib.blk_lanes.restype = ctypes.c_int
            lib.blk_vbytes.restype = ctypes.c_int
            lib.one_make.restype = vp
            dp = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
            lib.one_make.argtypes = [ctypes.c_int, ip, ip, ip, ip, rp, rp, dp, dp, ctypes.c_int]
            lib.one_free.restype = None
            lib.one_free.argtypes = [vp]
            lib.one_forward.restype = ctypes.c_int
            lib.one_forward.argtypes = [vp, vp, vp]
            lib.one_serial.restype = ctypes.c_int
            lib.one_serial.argtypes = [vp, ctypes.c_long, vp, vp]
            lib.wp_available.restype = ctypes.c_int
            lib.wp_make.restype = vp
            lib.wp_make.argtypes = [ctypes.c_int, ip, ip, ip, ip, rp, vp, rp, dp, dp, ctypes.c_int]
            lib.wp_free.restype = None
            lib.wp_free.argtypes = [vp]
            lib.wp_forward.restype = ctypes.c_int
            lib.wp_forward.argtypes = [vp, vp, vp]
            lib.wp_serial.restype = ctypes.c_int
            lib.wp_serial.argtypes = [vp, ctypes.c_long, vp, vp]
            u8 = np.ctypeslib.ndpointer(np.uint8, flags="C_CONTIGUOUS")
            lib.wp_order.restype = ctypes.c_long
            lib.wp_order.argtypes = [ctypes.c_int, ctypes.c_int, ip, u8, ip, ctypes.c_long,
                                     ctypes.c_ulonglong]
            _LIBS[key] = lib
        return _LIBS[key]


# "auto" tries the "code" single-query kernel up to this many nonzeros (its source and compile time
# grow with them: about 2 s at -O3 for the 93 % paper network's 11 592)
CODE_AUTO_MAX_NNZ = 50_000

# the calling convention of the single-query kernels around the generated network function
_CODE_WRAPPER = r"""
int code_forward(void *h, const double *x, double *y) {
  (void)h;
  return moth_code_predict(x, y);
}

int code_serial(void *h, long n, const double *x, double *y) {
  long r;
  (void)h;
  for (r = 0; r < n; ++r) {
    int rc = moth_code_predict(x + r * D_IN, y + r * D_OUT);
    if (rc) return rc;
  }
  return 0;
}

void code_free(void *h) { (void)h; }
"""


def sell_layout(weights: Sequence[ArrayLike], biases: Sequence[ArrayLike], vl: int) -> list[dict]:
    """SELL-C-sigma of a network, C = vl: per layer the output neurons sorted by their number of
    nonzeros (hidden layers only; the next layer's column indices follow the new order), in groups
    of vl; a group's steps (its longest row) hold vl column indices and vl weights each (padding:
    index 0, weight 0).  Returns per layer n_in, n_out, order, glen (steps per group), idx
    (steps, vl) int32, val (steps, vl), bias (groups * vl,)."""
    out = []
    nl = len(weights)
    inpos = np.arange(np.shape(weights[0])[0])  # position of each input of the current layer in h
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        w = np.asarray(w, np.float64)
        n_in, n_out = w.shape
        nnz = np.count_nonzero(w, axis=0)
        order = np.arange(n_out) if i == nl - 1 else np.argsort(-nnz, kind="stable")
        ng = -(-n_out // vl)
        bp = np.zeros(ng * vl)
        bp[:n_out] = np.asarray(b, np.float64)[order]
        glen, idx, val = [], [], []
        for g in range(ng):
            rows = order[g * vl : (g + 1) * vl]
            cols = [np.flatnonzero(w[:, r]) for r in rows]
            n = max([len(c) for c in cols] + [0])
            ix = np.zeros((n, vl), np.int32)
            vv = np.zeros((n, vl))
            for c, (r, ks) in enumerate(zip(rows, cols, strict=True)):
                ix[: len(ks), c] = inpos[ks]
                vv[: len(ks), c] = w[ks, r]
            glen.append(n)
            idx.append(ix)
            val.append(vv)
        out.append(
            {
                "n_in": n_in,
                "n_out": n_out,
                "order": order,
                "glen": glen,
                "idx": np.concatenate(idx) if idx else np.zeros((0, vl), np.int32),
                "val": np.concatenate(val) if val else np.zeros((0, vl)),
                "bias": bp,
            }
        )
        inpos = np.empty(n_out, np.int64)
        inpos[order] = np.arange(n_out)
    return out


def _aligned(a: ArrayLike, dtype: DTypeLike) -> np.ndarray:
    """A 64-byte aligned copy of a, flattened (the kernels load whole vectors)."""
    a = np.asarray(a, dtype).ravel()
    size = np.dtype(dtype).itemsize
    raw = np.zeros(a.size + 64 // size, dtype)
    off = (-raw.ctypes.data % 64) // size
    out = raw[off: off + a.size]
    out[:] = a
    return out


# a search done once (an export, a policy build) rather than on every construction: swaps per
# hidden neuron, and at most this many swaps (about 1 s per million)
THOROUGH_SWAPS_PER_NEURON = 3000
THOROUGH_SWAPS_MAX = 8_000_000


def thorough_swaps(weights: Sequence[ArrayLike]) -> int:
    """The swaps of a thorough :func:`window_order` search for a network of these weights
    (:data:`THOROUGH_SWAPS_PER_NEURON` per hidden neuron, at most :data:`THOROUGH_SWAPS_MAX`; the
    construction's default is 50 per neuron, at most 100 000)."""
    hidden = sum(int(np.shape(w)[1]) for w in list(weights)[:-1])
    return min(THOROUGH_SWAPS_MAX, THOROUGH_SWAPS_PER_NEURON * hidden)


def _construction_swaps(weights: Sequence[ArrayLike]) -> int:
    """The swaps of :func:`window_order`'s default search: 50 per hidden neuron, at most 100 000."""
    hidden = sum(int(np.shape(w)[1]) for w in list(weights)[:-1])
    return min(100_000, 50 * hidden)


def window_order(weights: Sequence[ArrayLike], biases: Sequence[ArrayLike], vl: int,
                 iters: int | None = None, seed: int = 1, lib: ctypes.CDLL | None = None
                 ) -> tuple[list[np.ndarray], list[np.ndarray], dict]:
    """The same network with its hidden neurons reordered for the windowed kernel (``wp_order`` of
    ``_kernels.c``: greedy swaps that lower the kernel's steps; deterministic).  iters: swaps tried
    (default 50 per hidden neuron, at most 100 000; 0: no reordering).  Returns (weights, biases,
    info) with info = {"steps_before", "steps_after", "perm"}: perm[l] the old index of the neuron
    now at each position of hidden layer l.  lib: a compiled kernel (:func:`blocked_lib`; any
    variant has ``wp_order``), else one is built.  Without a C compiler the order is kept."""
    ws = [np.asarray(w, np.float64) for w in weights]
    bs = [np.asarray(b, np.float64).ravel() for b in biases]
    hidden = sum(w.shape[1] for w in ws[:-1])
    iters = _construction_swaps(ws) if iters is None else int(iters)
    masks = np.concatenate([(w != 0).astype(np.uint8).ravel() for w in ws]) if ws else np.zeros(0, np.uint8)
    dims = np.asarray([d for w in ws for d in w.shape], np.int32)
    perm = np.zeros(max(1, hidden), np.int32)
    if lib is None:
        try:
            lib = blocked_lib("double", 4)
        except (RuntimeError, OSError):
            lib = None
    if lib is None or iters <= 0 or len(ws) < 2:
        return ws, bs, {"steps_before": None, "steps_after": None, "perm": None}
    steps0 = int(lib.wp_order(vl, len(ws), dims, masks.copy(), perm, 0, seed))
    steps1 = int(lib.wp_order(vl, len(ws), dims, masks, perm, iters, seed))
    if steps0 < 0 or steps1 < 0:
        raise MemoryError("wp_order could not allocate its counts")
    perms, off = [], 0
    for w in ws[:-1]:
        perms.append(perm[off: off + w.shape[1]].copy())
        off += w.shape[1]
    for i, pl in enumerate(perms):  # hidden layer i: outputs of ws[i], inputs of ws[i + 1]
        ws[i], bs[i] = ws[i][:, pl], bs[i][pl]
        ws[i + 1] = ws[i + 1][pl]
    return ws, bs, {"steps_before": steps0, "steps_after": steps1, "perm": perms}


def window_layout(weights: Sequence[ArrayLike], biases: Sequence[ArrayLike], vl: int) -> list[dict]:
    """The windowed-permute layout of ``wp_forward`` (``_kernels.c``): per layer the output
    neurons in blocks of vl and the inputs in windows of 2 vl; for each block and each window with
    nonzeros, steps = the block's longest row within the window, and step k holds, per output lane,
    the window position and weight of the row's k-th nonzero there (position 0, weight 0 past its
    last).  Positions are packed one byte per step, sizeof(real) = 64 / vl steps per lane of an
    index vector.  Returns per layer n_in, n_out, bcnt (pairs per block), pwin, pn (window and steps
    per pair), val (steps, vl), idx (index vectors, vl) uint32 (vl 16) or uint64 (vl 8), bias
    (blocks * vl,)."""
    spb = 64 // vl
    win = 2 * vl
    ut = np.uint32 if vl == 16 else np.uint64
    out = []
    for w, b in zip(weights, biases, strict=True):
        w = np.asarray(w, np.float64)
        n_in, n_out = w.shape
        nb = -(-n_out // vl)
        bp = np.zeros(nb * vl)
        bp[:n_out] = np.asarray(b, np.float64)
        bcnt, pwin, pn, vals, idxs = [], [], [], [], []
        for blk in range(nb):
            rows = range(blk * vl, min(n_out, (blk + 1) * vl))
            pairs = 0
            for wi in range(-(-n_in // win)):
                sub = w[wi * win:(wi + 1) * win]
                cols = [np.flatnonzero(sub[:, r]) for r in rows]
                m = max(len(c) for c in cols)
                if m == 0:
                    continue
                pos = np.zeros((m, vl), np.uint64)
                val = np.zeros((m, vl))
                for lane, (r, ks) in enumerate(zip(rows, cols, strict=True)):
                    pos[: len(ks), lane] = ks
                    val[: len(ks), lane] = sub[ks, r]
                ng = -(-m // spb)
                packed = np.zeros((ng * spb, vl), np.uint64)
                packed[:m] = pos
                shifts = (8 * np.arange(spb, dtype=np.uint64))[None, :, None]
                idxs.append((packed.reshape(ng, spb, vl) << shifts).sum(axis=1).astype(ut))
                vals.append(val)
                pwin.append(wi)
                pn.append(m)
                pairs += 1
            bcnt.append(pairs)
        out.append({"n_in": n_in, "n_out": n_out, "bcnt": bcnt, "pwin": pwin, "pn": pn,
                    "val": np.concatenate(vals) if vals else np.zeros((0, vl)),
                    "idx": np.concatenate(idxs) if idxs else np.zeros((0, vl), ut), "bias": bp})
    return out


class BlockedKernel:
    """A compacted network packed for ``blk_forward``.

    weights: (n_in, n_out) float64 per layer (zeros = pruned); biases (n_out,); activation of the
    hidden layers; xs/ys: (2 d,) affine maps (scale, shift) of inputs and outputs.  dtype: float64
    or float32; nv: vector registers per query block (64 bytes each with AVX-512, 32 with AVX2:
    a block is nv * 8 float64 or nv * 16 float32 queries with AVX-512, half that with AVX2).
    modes: per layer "sparse", "dense" or "auto" (time both on one block at load time and keep the
    faster; a layer denser than ``dense_above`` is dense without timing).
    single: the single-query kernel: "window" (windowed permutes, ``wp_forward``; AVX-512 builds
    only), "sell" (SELL-C-sigma with gathers, ``one_forward``), "code" (the network's straight-line
    C from ``code_source``, :func:`moth_ocp.inference.network_c_source`, compiled on first use) or
    "auto" (on first use, make those available - "code" up to :data:`CODE_AUTO_MAX_NNZ` nonzeros -,
    time them and keep the fastest; ``single_kernel``, ``single_times`` and ``single_skipped`` (a
    kernel that failed to build, with the error) say which and why).
    """

    def __init__(
        self,
        weights: Sequence[np.ndarray],
        biases: Sequence[np.ndarray],
        activation: str,
        xs: ArrayLike,
        ys: ArrayLike,
        dtype: DTypeLike = np.float64,
        nv: int = 4,
        modes: str | Sequence[str] = "auto",
        dense_above: float = 0.6,
        single: str = "auto",
        code_source: Callable[..., str] | None = None,
    ) -> None:
        if single not in ("auto", "sell", "window", "code"):
            raise ValueError(f"single must be 'auto', 'sell', 'window' or 'code', got {single!r}")
        self._single = single
        # network_c_source (``_export.py``, given by SparseNetwork): the "code" single-query kernel's
        # source; None: that kernel is not offered
        self._code_source = code_source
        if activation not in _ACT:
            raise ValueError(f"activation must be one of {sorted(_ACT)}, got {activation!r}")
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float64, np.float32):
            raise ValueError(f"dtype must be float64 or float32, got {self.dtype}")
        self.nv = int(nv)
        if not 1 <= self.nv <= 8:
            raise ValueError(f"nv (vectors per block) must be in [1, 8], got {nv!r}")
        self._lib = blocked_lib("double" if self.dtype == np.float64 else "float", self.nv)
        self._one_lock = threading.Lock()  # the single-query handle is made once, by one thread
        self.lanes = int(self._lib.blk_lanes())
        nl = len(weights)
        if isinstance(modes, str):
            modes = [modes] * nl
        if len(modes) != nl or any(m not in ("sparse", "dense", "auto") for m in modes):
            raise ValueError(f"modes: one of 'sparse', 'dense', 'auto' per layer ({nl}), got {modes!r}")
        meta, rowptr, col, val, bias, dense = [], [], [], [], [], []
        roff = noff = boff = doff = 0
        for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
            wt = np.asarray(w, np.float64).T  # (n_out, n_in)
            r, c = np.nonzero(wt)
            rp = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=wt.shape[0]))]).astype(np.int32)
            a = 0 if i == nl - 1 else _ACT[activation]
            meta += [wt.shape[1], wt.shape[0], roff, noff, boff, a, 0, doff]
            rowptr.append(rp)
            col.append((c * self.lanes).astype(np.int32))  # element offsets of the inputs' blocks
            val.append(wt[r, c])
            bias.append(np.asarray(b, np.float64))
            dense.append(wt.ravel())
            roff, noff, boff, doff = roff + len(rp), noff + len(c), boff + wt.shape[0], doff + wt.size
        self._weights = [np.asarray(w, np.float64) for w in weights]
        self._biases = [np.asarray(b, np.float64) for b in biases]
        self._activation = activation
        # the affine maps in float64, as the single-query kernels take them
        self._xs64 = np.ascontiguousarray(xs, np.float64)
        self._ys64 = np.ascontiguousarray(ys, np.float64)
        self._meta = np.asarray(meta, np.int32)
        self._rowptr = np.ascontiguousarray(np.concatenate(rowptr), np.int32)
        self._col = np.ascontiguousarray(np.concatenate(col + [np.zeros(1, np.int32)]), np.int32)
        self._val = np.ascontiguousarray(np.concatenate(val + [np.zeros(1)]), self.dtype)
        self._bias = np.ascontiguousarray(np.concatenate(bias), self.dtype)
        self._dense = np.ascontiguousarray(np.concatenate(dense), self.dtype)
        self._xs = np.ascontiguousarray(xs, self.dtype)
        self._ys = np.ascontiguousarray(ys, self.dtype)
        self.d_in, self.d_out = int(weights[0].shape[0]), int(weights[-1].shape[1])
        self._maxw = int(max([self.d_in] + [np.shape(w)[1] for w in weights]))
        self.layer_times: list[dict] = []
        self._ptrs: tuple[int, ...] | None = None
        chosen = []
        for i, (w, m) in enumerate(zip(weights, modes, strict=True)):
            density = np.count_nonzero(w) / max(1, np.size(w))
            t = {}
            if m == "auto" and density <= dense_above:
                reps = max(3, int(2e5 / max(1, self.lanes * max(int(np.count_nonzero(w)), 1))))
                t = {
                    mode: min(self._time_layer(i, k, reps) for _ in range(3))
                    for k, mode in ((0, "sparse"), (1, "dense"))
                }
                m = "dense" if t["dense"] < t["sparse"] else "sparse"
            elif m == "auto":
                m = "dense"
            self.layer_times.append(
                {"density": float(density), "mode": m, **{f"{k}_s": v for k, v in t.items()}}
            )
            chosen.append(m)
            self._meta[8 * i + 6] = 1 if m == "dense" else 0
        self.modes = chosen

    # ------------------------------------------------------------ single query
    def _pack_sell(self) -> None:
        """The single query's layout (SELL-C-sigma, C = one vector of the build; see ``one_forward``)."""
        vl = int(self._lib.blk_vbytes()) // self.dtype.itemsize
        layers = sell_layout(self._weights, self._biases, vl)
        smeta, off_g, off_s = [], 0, 0
        glen, goff = [], []
        for i, L in enumerate(layers):
            a = 0 if i == len(layers) - 1 else _ACT[self._activation]
            smeta += [L["n_in"], L["n_out"], len(L["glen"]), off_g, a]
            for n in L["glen"]:
                glen.append(n)
                goff.append(off_s)
                off_s += n
            off_g += len(L["glen"])
        self._smeta = np.asarray(smeta, np.int32)
        self._glen = np.asarray(glen, np.int32)
        self._goff = np.asarray(goff, np.int32)
        self._sidx = np.ascontiguousarray(
            np.concatenate([L["idx"] for L in layers] + [np.zeros((1, vl), np.int32)]), np.int32
        )

        self._sval = _aligned(np.concatenate([L["val"] for L in layers] + [np.zeros((1, vl))]), self.dtype)
        self._sbias = _aligned(np.concatenate([L["bias"] for L in layers]), self.dtype)

    def _one_handle(self):
        h = getattr(self, "_one", None)
        if h is not None:
            return h
        with self._one_lock:  # first use from several threads: one packs, the others wait
            return self._make_one_handle()

    def _pack_window(self) -> None:
        """The single query's windowed-permute layout (see ``wp_forward``)."""
        vl = 64 // self.dtype.itemsize
        ws, bs, self.window_order_info = window_order(self._weights, self._biases, vl, lib=self._lib)
        layers = window_layout(ws, bs, vl)
        wmeta = []
        for i, L in enumerate(layers):
            wmeta += [L["n_in"], L["n_out"], 0 if i == len(layers) - 1 else _ACT[self._activation]]
        self._wmeta = np.asarray(wmeta, np.int32)
        self._wbcnt = np.asarray(sum((L["bcnt"] for L in layers), []) + [0], np.int32)
        self._wpwin = np.asarray(sum((L["pwin"] for L in layers), []) + [0], np.int32)
        self._wpn = np.asarray(sum((L["pn"] for L in layers), []) + [0], np.int32)
        self._wval = _aligned(np.concatenate([L["val"] for L in layers] + [np.zeros((1, vl))]), self.dtype)
        it = layers[0]["idx"].dtype
        self._widx = _aligned(np.concatenate([L["idx"] for L in layers] + [np.zeros((1, vl), it)]), it)
        self._wbias = _aligned(np.concatenate([L["bias"] for L in layers]), self.dtype)
        win_in = 2 * -(-self.d_in // (2 * vl))
        self._wmaxb = int(max([win_in] + [-(-L["n_out"] // vl) for L in layers]))

    def _make_sell(self) -> int:
        self._pack_sell()
        h = self._lib.one_make(len(self._smeta) // 5, self._smeta, self._glen, self._goff, self._sidx,
                               self._sval, self._sbias, self._xs64, self._ys64, self._maxw)
        if not h:
            raise MemoryError("the single-query kernel could not allocate its buffers")
        return h

    def _make_window(self) -> int:
        self._pack_window()
        h = self._lib.wp_make(len(self._wmeta) // 3, self._wmeta, self._wbcnt, self._wpwin, self._wpn,
                              self._wval, self._widx.ctypes.data, self._wbias, self._xs64, self._ys64,
                              self._wmaxb)
        if not h:
            raise MemoryError("the single-query kernel could not allocate its buffers")
        return h

    def _make_code(self) -> int:
        """The single query as straight-line C generated from this network's nonzeros: the source of
        ``moth-ocp export-c`` (windowed permutes with AVX-512, SELL-C with AVX2, CSR loops
        otherwise), compiled for this host once and cached.  Its functions ignore the handle."""
        real = "double" if self.dtype == np.float64 else "float"
        # the AVX-512 neuron order only where that path is compiled, with the construction's search
        swaps = _construction_swaps(self._weights) if self._lib.wp_available() else 0
        assert self._code_source is not None
        src = self._code_source(self._weights, self._biases, self._activation, self._xs64, self._ys64,
                               name="moth_code_predict", real=real, order_swaps=swaps)
        src += _CODE_WRAPPER.replace("D_IN", str(self.d_in)).replace("D_OUT", str(self.d_out))
        # the export's recommended flags (with the batched kernel's, -pthread and the fp flags, the
        # same source ran at 5.0 instead of 3.9 us per float query on a Zen 1: measured, not explained)
        path = build_shared_library(src, f"moth_code_{real}", ["-O3", "-march=native", "-std=gnu99"],
                                    link_flags=("-fPIC", "-shared"),
                                    what="this network's straight-line single-query code")
        lib = ctypes.CDLL(str(path))
        vp = ctypes.c_void_p
        lib.code_forward.restype = ctypes.c_int
        lib.code_forward.argtypes = [vp, vp, vp]
        lib.code_serial.restype = ctypes.c_int
        lib.code_serial.argtypes = [vp, ctypes.c_long, vp, vp]
        lib.code_free.restype = None
        lib.code_free.argtypes = [vp]
        self._code_lib = lib  # kept: the functions live as long as this kernel
        return 1  # a handle that is never dereferenced

    def _make_one_handle(self):
        h = getattr(self, "_one", None)
        if h is None:
            lib = self._lib
            auto = ["window", "sell"] if lib.wp_available() else ["sell"]
            nnz = sum(int(np.count_nonzero(w)) for w in self._weights)
            if self._code_source is not None and nnz <= CODE_AUTO_MAX_NNZ:
                auto.append("code")
            kinds = {"sell": ["sell"], "window": ["window"], "code": ["code"], "auto": auto}[self._single]
            if kinds == ["code"] and self._code_source is None:
                raise ValueError("single='code' needs the network's C source generator (code_source)")
            if kinds == ["window"] and not lib.wp_available():
                raise ValueError("single='window' needs an AVX-512 build of the kernel (this CPU or "
                                 "compiler has none); use 'sell', 'code' or 'auto'")
            make = {"window": self._make_window, "sell": self._make_sell, "code": self._make_code}
            made = {}
            self.single_skipped: dict[str, str] = {}
            for k in kinds:
                try:
                    made[k] = make[k]()
                except (RuntimeError, OSError) as e:  # the generated code did not compile or load
                    if k != "code" or len(kinds) == 1:
                        raise
                    self.single_skipped[k] = str(e)  # "auto" goes on with the other kernels
            fns = {"window": (lib.wp_forward, lib.wp_serial, lib.wp_free),
                   "sell": (lib.one_forward, lib.one_serial, lib.one_free)}
            if "code" in made:
                c = self._code_lib
                fns["code"] = (c.code_forward, c.code_serial, c.code_free)
            self.single_times = {}
            if len(made) > 1:  # time them on the same queries, best of 5 runs of 64, keep the fastest
                X = np.zeros((64, self.d_in))
                Y = np.empty((64, self.d_out))
                for k, hk in made.items():
                    best = float("inf")
                    for _ in range(5):
                        t0 = time.perf_counter()
                        fns[k][1](hk, 64, X.ctypes.data, Y.ctypes.data)
                        best = min(best, (time.perf_counter() - t0) / 64)
                    self.single_times[k] = best
                kind = min(self.single_times, key=self.single_times.__getitem__)
            else:
                kind = kinds[0]
            for k, hk in made.items():
                if k != kind:
                    fns[k][2](hk)
            h = made[kind]
            self.single_kernel = kind
            self._fwd1, self._serial1, self._free1 = fns[kind]
            mod = _one_ext()
            self._ext = None if mod is None else mod.call
            self._query_type = None if mod is None else mod.Query
            self._fnp = ctypes.cast(self._fwd1, ctypes.c_void_p).value
            self._one = h  # published last: a thread that sees it finds everything above set
        return h

    def one(self, x: ArrayLike) -> np.ndarray:
        """One query x (d_in,) float64 -> (d_out,) float64 with one C call (x is validated in C).
        Thread-safe: concurrent calls on one kernel do not share buffers."""
        h = self._one_handle()
        if self._ext is not None:
            y = np.empty(self.d_out)
            try:
                self._ext(self._fnp, h, x, y, self.d_in, self.d_out)
                return y
            except (TypeError, BufferError):  # not a float64 buffer of d_in values: convert below
                pass
        x = np.ascontiguousarray(x, np.float64)
        if x.shape != (self.d_in,):
            raise ValueError(f"a single query has {self.d_in} values, got shape {x.shape}")
        y = np.empty(self.d_out)
        rc = self._fwd1(h, x.ctypes.data, y.ctypes.data)
        if rc < 0:
            raise MemoryError("the single-query kernel could not allocate its buffers")
        if rc:
            raise ValueError(f"input {rc - 1} is not finite ({x[rc - 1]!r})")
        return y

    def query(self):
        """A callable ``q(x[, out])``: one query x (d_in,) float64 -> (d_out,) float64 written into
        ``out`` (a preallocated C-contiguous float64 array of d_out values, returned) or into a new
        array.  With the CPython extension this is one vectorcall straight into the C kernel (no
        argument parsing, no allocation when ``out`` is given); x must then be a float64 buffer of
        d_in values (TypeError otherwise; ValueError naming the input for NaN/inf).  Thread-safe;
        keeps this kernel alive."""
        h = self._one_handle()
        if self._query_type is not None:
            return self._query_type(self._fnp, h, self.d_in, self.d_out, self, np.empty)
        fwd, d_in, d_out = self._fwd1, self.d_in, self.d_out

        def q(x: ArrayLike, out: np.ndarray | None = None) -> np.ndarray:
            x = np.ascontiguousarray(x, np.float64)
            if x.shape != (d_in,):
                raise TypeError(f"a single query must be {d_in} float64 values, got shape {x.shape}")
            y = np.empty(d_out) if out is None else out
            if not (isinstance(y, np.ndarray) and y.dtype == np.float64 and y.shape == (d_out,)
                    and y.flags.c_contiguous and y.flags.writeable):
                raise TypeError(f"the output must be {d_out} float64 values (a writable array)")
            rc = fwd(h, x.ctypes.data, y.ctypes.data)
            if rc < 0:
                raise MemoryError("the single-query kernel could not allocate its buffers")
            if rc:
                raise ValueError(f"input {rc - 1} is not finite ({x[rc - 1]!r})")
            return y

        q.owner = self
        return q

    def serial(self, X: ArrayLike) -> np.ndarray:
        """Rows X (n, d_in) float64 evaluated one query at a time inside C."""
        h = self._one_handle()
        X = np.ascontiguousarray(X, np.float64)
        Y = np.empty((len(X), self.d_out))
        rc = self._serial1(h, len(X), X.ctypes.data, Y.ctypes.data)
        if rc < 0:
            raise MemoryError("the single-query kernel could not allocate its buffers")
        if rc:
            raise ValueError(f"input {rc - 1} of a row is not finite")
        return Y

    def __del__(self) -> None:
        h = getattr(self, "_one", None)
        if h:
            self._free1(h)
            self._one = None

    def _time_layer(self, layer: int, mode: int, reps: int) -> float:
        m = self._meta.copy()
        return float(
            self._lib.blk_time_layer(
                layer,
                mode,
                reps,
                len(m) // 8,
                m,
                self._rowptr,
                self._col,
                self._val,
                self._bias,
                self._dense,
                self._maxw,
            )
        )

    def __call__(self, X: np.ndarray, threads: int = 1) -> np.ndarray:
        """X (n, d_in) C-contiguous in the kernel dtype -> (n, d_out)."""
        n = len(X)
        if n <= 4:  # a few queries: the single-query kernel (no block of padding lanes)
            return self.serial(X).astype(self.dtype, copy=False)
        X = np.ascontiguousarray(X, self.dtype)
        Y = np.empty((n, self.d_out), self.dtype)
        if n:
            if self._ptrs is None:  # the arrays never change: their addresses are bound once
                self._ptrs = tuple(
                    a.ctypes.data
                    for a in (
                        self._meta,
                        self._rowptr,
                        self._col,
                        self._val,
                        self._bias,
                        self._dense,
                        self._xs,
                        self._ys,
                    )
                )
            m, rp, ci, v, b, d, xs, ys = self._ptrs
            rc = self._lib.blk_forward(
                n,
                X.ctypes.data,
                Y.ctypes.data,
                len(self._meta) // 8,
                m,
                rp,
                ci,
                v,
                b,
                d,
                xs,
                ys,
                self._maxw,
                max(1, int(threads)),
            )
            if rc != 0:
                raise MemoryError("the batched sparse kernel could not allocate its work buffers")
        return Y


def default_threads() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
