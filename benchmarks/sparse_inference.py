"""Sparse inference at the machine's rate (issue 13): batched FLOP rate against the best dense forward
pass, single-query latency from Python and in C (the exported C), agreement with JAX.

    .venv/bin/python -m benchmarks.sparse_inference [--sparsity S] [--quick] [--out FILE]

The paper architecture 10-400-400-400-16-7, randomly initialised (nets.init_stacked, seed 0) and
magnitude-pruned layer-wise to S (nets.magnitude_masks) - the construction of
benchmarks/network_vs_optimizer.py; timing does not depend on the weight values, the compaction
depends on where the zeros are.  Without --quick, also a sweep over S = 0.5 ... 0.98.

Figures (best of repeated timings; the machine may be shared, see machine.load_average_*):
  dense_flops_per_s_by_dtype    2 x 330,512 x queries/s of the best dense forward pass per dtype
                                (JAX jit - float64 in a subprocess with jax_enable_x64 -, torch,
                                numpy BLAS) at batch --batch (>= 10,000), the better of a
                                measurement before and one after the sparse ones; dense_flops_per_s
                                is the best of any dtype (float32)
  sparse_effective_flops_per_s  2 x nonzeros after compaction x queries/s (blocked kernel, float32
                                and float64, all cores) at the same batch; sparse_over_dense_flops
                                compares each dtype with the best dense pass of the same dtype
                                (best wall times); sparse_over_dense_flops_per_cpu_s the same per
                                CPU second (process time, all threads, median repeat), which
                                depends less on the share of a loaded machine a timing gets;
                                sparse_over_dense_flops_interleaved the same from --rounds rounds
                                that time the sparse kernel and the in-process dense passes (torch,
                                numpy BLAS) in alternation: the best of all rounds per side, and the
                                median of the rounds' ratios (interleaved: the same machine state)
  machine_floors                the 512-bit FMA rate with one 64-byte L1 load per FMA and the
                                batched kernel's tanh per vector, and the batched rate they bound
  sparse_queries_per_s, single_query_python_s (the faster dtype of
  SparseNetwork.predict_fast_one()(x, out): one vectorcall, no allocation; q(x) and predict_one
  recorded too, with the kernel's own time measured inside C, and python_call_overhead_s, the
  same callable bound to a C function that does nothing; the single-query kernel in use, and the
  SELL kernel's time beside it), single_query_c_s (the `moth-ocp export-c` source, -O3
  -march=native, timed in C by a harness compiled here, in its faster arithmetic, float or double,
  named by single_query_c_arithmetic: both take and return double; the double arithmetic's time
  as single_query_c_double_arithmetic_s; -O2 -march=native / plain -O2 recorded too),
  agreement_max_abs_scaled (against the JAX forward pass), compaction (nonzeros, hidden widths,
  per-layer density and the kernel chosen per layer), speedup over the optimizer per query (against
  the optimizer time committed in network_vs_optimizer.json, and, as speedup_vs_optimizer_in_run,
  against the optimizer timed in this run on --optimizer-single fresh problems solved one at a
  time and a batch of --optimizer-batch on all cores: optimizer_in_run), and
  gather_floor (the AVX-512 gather rate here x nonzeros: a lower bound of a gather-based single
  query, which the windowed-permute kernel avoids), and on AVX2-only CPUs avx2_step_floor (one
  8-lane SELL step in a hot loop, its inputs from scalar loads or by vgatherdps, x the network's
  SELL steps: a lower bound of the straight-line single query there).
Writes JSON (default benchmarks/results/sparse_inference.json).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
N_DENSE = 330_512
SWEEP = (0.5, 0.7, 0.8, 0.9, 0.93, 0.95, 0.98)

_HARNESS = r"""
#include <time.h>
/* best seconds per query over `reps` rounds of `n` queries (the rows of x cycled) */
double bench_predict(long n, int reps, const double *x, long rows, double *y) {
  double best = 1e30;
  for (int r = 0; r < reps; ++r) {
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long q = 0; q < n; ++q) predict(x + (q % rows) * 10, y + (q % rows) * 7);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double t = ((t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec)) / n;
    if (t < best) best = t;
  }
  return best;
}
"""


_GATHER = r"""
#include <immintrin.h>
#include <time.h>
#define GD(o) _mm512_i32gather_pd(_mm256_loadu_si256((const void *)(idx + 8 * j + (o))), h, 8)
#define GF(o) _mm512_i32gather_ps(_mm512_loadu_si512((const void *)(idx + 16 * j + (o))), hf, 4)
/* best seconds per gathered element (AVX-512 vgatherdpd, 8 doubles, or vgatherdps, 16 floats) from
   a 400-value buffer in L1 with random indices, four independent accumulators */
double gather_s(int is_double, int reps) {
  static double h[512] __attribute__((aligned(64)));
  static float hf[512] __attribute__((aligned(64)));
  static int idx[4096 * 16];
  unsigned s = 12345;
  for (int i = 0; i < 4096 * 16; ++i) { s = s * 1103515245u + 12345u; idx[i] = (int)((s >> 8) % 400); }
  for (int i = 0; i < 512; ++i) { h[i] = i * 1e-3; hf[i] = (float)(i * 1e-3); }
  double best = 1e30, sink = 0;
  for (int r = 0; r < reps; ++r) {
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    if (is_double) {
      __m512d a0 = _mm512_setzero_pd(), a1 = a0, a2 = a0, a3 = a0;
      for (int j = 0; j < 4096; j += 4) {
        a0 = _mm512_add_pd(a0, GD(0));
        a1 = _mm512_add_pd(a1, GD(8));
        a2 = _mm512_add_pd(a2, GD(16));
        a3 = _mm512_add_pd(a3, GD(24));
      }
      sink += _mm512_reduce_add_pd(_mm512_add_pd(_mm512_add_pd(a0, a1), _mm512_add_pd(a2, a3)));
    } else {
      __m512 a0 = _mm512_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
      for (int j = 0; j < 4096; j += 4) {
        a0 = _mm512_add_ps(a0, GF(0));
        a1 = _mm512_add_ps(a1, GF(16));
        a2 = _mm512_add_ps(a2, GF(32));
        a3 = _mm512_add_ps(a3, GF(48));
      }
      sink += _mm512_reduce_add_ps(_mm512_add_ps(_mm512_add_ps(a0, a1), _mm512_add_ps(a2, a3)));
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double t = ((t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec)) / (4096.0 * (is_double ? 8 : 16));
    if (t < best) best = t;
  }
  h[0] += sink * 1e-300;
  return best;
}
"""


def _cpu_has(flag: str) -> bool:
    """Whether /proc/cpuinfo lists ``flag`` (False where there is no /proc/cpuinfo)."""
    try:
        return flag in Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return False


def gather_floor(nnz: int) -> dict:
    """The AVX-512 gather's rate on this machine (seconds per gathered element, from L1) and the
    single-query time it implies for ``nnz`` nonzeros (each needs one gathered input); empty where
    the CPU or compiler has no AVX-512."""
    from moth_ocp._util import build_shared_library

    if not _cpu_has("avx512f"):
        return {"unavailable": "no AVX-512F"}
    try:
        lib = ctypes.CDLL(str(build_shared_library(_GATHER, "moth_gather_bench", ["-O2", "-march=native"],
                                                   link_flags=("-fPIC", "-shared"))))
    except (RuntimeError, OSError) as e:
        return {"unavailable": str(e)[-300:]}
    lib.gather_s.restype = ctypes.c_double
    lib.gather_s.argtypes = [ctypes.c_int, ctypes.c_int]
    out = {}
    for name, d in (("double", 1), ("float", 0)):
        t = float(lib.gather_s(d, 300))
        out[name] = {"per_element_s": t, "single_query_floor_s": t * nnz}
    return out


def _avx2_step_source(steps: int = 32, seed: int = 1) -> str:
    """C source timing the AVX2 SELL step in a hot loop (its body fits the micro-op cache):
    ``steps`` steps, each an 8-lane float input vector built from 8 scalar loads at fixed offsets
    (as the straight-line "code" kernel and the exported C build it) or by one ``vgatherdps`` of
    8 indices loaded from memory, times a weight vector, into two accumulators."""
    rng = np.random.default_rng(seed)
    idx = [sorted(rng.choice(400, 8, replace=False).tolist()) for _ in range(steps)]
    L = ["#include <immintrin.h>", "#include <time.h>",
         "typedef float mv __attribute__((vector_size(32)));",
         "static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); "
         "return t.tv_sec + 1e-9 * t.tv_nsec; }",
         "static float H[512] __attribute__((aligned(32)));",
         "static mv W[64] __attribute__((aligned(32)));",
         "static int IX[64 * 8] __attribute__((aligned(32)));",
         "__attribute__((noinline)) static mv scalar_build(const float *h, const mv *w, int reps) {",
         "  mv a0 = {0}, a1 = {0};",
         '  for (int r = 0; r < reps; ++r) { __asm__ volatile("" : "+r"(h));']
    for j, ix in enumerate(idx):
        L.append(f"    a{j % 2} += w[{j}] * (mv){{{', '.join(f'h[{i}]' for i in ix)}}};")
    L += ["  }", "  return a0 + a1;", "}",
          "#define GX(o) (mv)_mm256_i32gather_ps(h, _mm256_load_si256((const __m256i *)(ix + (o))), 4)",
          "__attribute__((noinline)) static mv gather(const float *h, const mv *w, const int *ix,",
          "                                           int reps) {",
          "  mv a0 = {0}, a1 = {0};",
          '  for (int r = 0; r < reps; ++r) { __asm__ volatile("" : "+r"(ix));',
          f"    for (int j = 0; j < {steps}; j += 2) {{",
          "      a0 += w[j] * GX(8 * j);",
          "      a1 += w[j + 1] * GX(8 * j + 8);",
          "    }", "  }", "  return a0 + a1;", "}",
          "/* best seconds per step over `rounds` rounds: mode 0 scalar build, 1 vgatherdps */",
          "double step_s(int mode, int rounds) {",
          "  for (int i = 0; i < 512; ++i) H[i] = 1e-3f * (i % 97);",
          "  for (int i = 0; i < 64; ++i) W[i] = (mv){0} + 1e-4f * i;",
          f"  static const int idx[{steps * 8}] = {{{', '.join(str(i) for ix in idx for i in ix)}}};",
          f"  for (int i = 0; i < {steps * 8}; ++i) IX[i] = idx[i];",
          "  double best = 1e30; float sink = 0;",
          "  for (int k = 0; k < rounds; ++k) {",
          "    double t = now();",
          "    mv s = mode ? gather(H, W, IX, 2000) : scalar_build(H, W, 2000);",
          f"    t = (now() - t) / (2000.0 * {steps});",
          "    sink += s[0];",
          "    if (t < best) best = t;",
          "  }",
          "  H[0] += sink * 1e-30f;",
          "  return best;", "}"]
    return "\n".join(L)


def avx2_step_floor(steps: int) -> dict:
    """Where there is AVX2 and no AVX-512: seconds per 8-lane float SELL step in a hot loop, its
    input vector built from scalar loads (the "code" kernel's way) or by ``vgatherdps``, and the
    single-query time that implies for ``steps`` steps (the network's SELL layout) before any
    tanh or front-end cost: a lower bound of the straight-line single query on this machine."""
    from moth_ocp._util import build_shared_library

    if _cpu_has("avx512f") or not _cpu_has("avx2"):
        return {"unavailable": "not an AVX2-only CPU"}
    try:
        path = build_shared_library(_avx2_step_source(), "moth_avx2_step_bench", ["-O2", "-march=native"],
                                    link_flags=("-fPIC", "-shared"))
        lib = ctypes.CDLL(str(path))
    except (RuntimeError, OSError) as e:
        return {"unavailable": str(e)[-300:]}
    lib.step_s.restype = ctypes.c_double
    lib.step_s.argtypes = [ctypes.c_int, ctypes.c_int]
    out: dict = {"steps": int(steps)}
    for name, mode in (("scalar_build", 0), ("vgatherdps", 1)):
        t = float(lib.step_s(mode, 200))
        out[name] = {"per_step_s": t, "single_query_floor_s": t * steps}
    return out


_FLOORS = r"""
#include <immintrin.h>
#include <time.h>
static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}
static float fbuf[4096] __attribute__((aligned(64))); /* 16 KB: in L1 */
/* best seconds per 512-bit float FMA, 8 independent accumulators: operands in registers (mode 0),
   or one operand a 64-byte load from L1 (mode 1, the vectors of a 16 KB buffer in turn: the
   batched kernel's FMA stream, one load per FMA) */
#define F8(X) X(0) X(1) X(2) X(3) X(4) X(5) X(6) X(7)
#define DECL(k) __m512 a##k = _mm512_set1_ps(1e-3f * k);
#define REG(k) a##k = _mm512_fmadd_ps(a##k, b, c);
#define MEM(k) a##k = _mm512_fmadd_ps(_mm512_load_ps(fbuf + 16 * (v + k)), b, a##k);
#define SUM(k) sink += _mm512_reduce_add_ps(a##k);
double fma_s(int mode, int reps) {
  for (int i = 0; i < 4096; ++i) fbuf[i] = 1e-3f * (i % 97);
  const __m512 b = _mm512_set1_ps(0.999f), c = _mm512_set1_ps(1e-3f);
  double best = 1e30;
  float sink = 0;
  for (int r = 0; r < reps; ++r) {
    F8(DECL)
    double t0 = now();
    long n = 0;
    if (mode == 0) {
      for (int j = 0; j < 40000; ++j) { F8(REG) n += 8; }
    } else {
      for (int j = 0; j < 1250; ++j)
        for (int v = 0; v < 256; v += 8) { F8(MEM) n += 8; }
    }
    double t = (now() - t0) / n;
    F8(SUM)
    if (t < best) best = t;
  }
  fbuf[0] += sink * 1e-30f;
  return best;
}
/* best seconds per vector (16 floats) of the batched kernel's own tanh (vtanh of _kernels.c),
   400 vectors in L1, as its deferred pass runs it */
double tanh_s(int reps) {
  static V o[400], src[400];
  for (int q = 0; q < 400; ++q)
    for (int j = 0; j < VL; ++j) src[q][j] = ((q * VL + j) % 1000) * 0.004f - 2.0f;
  double best = 1e30;
  for (int r = 0; r < reps; ++r) {
    for (int q = 0; q < 400; ++q) o[q] = src[q];
    double t0 = now();
    for (int q = 0; q < 400; ++q) o[q] = vtanh(o[q]);
    double t = (now() - t0) / 400;
    if (t < best) best = t;
  }
  src[0][0] += o[7][3] * 1e-30f;
  return best;
}
"""


def machine_floors(nnz: int, hidden: int, cores: int) -> dict:
    """What bounds the batched float32 kernel here, measured: the 512-bit FMA rate with register
    operands and with one 64-byte load per FMA (the kernel's stream: every nonzero is one FMA per
    vector of 16 queries, reading that vector of the input neuron's activations), and the cost of
    the kernel's own tanh per vector.  ``queries_per_s_bound``: the rate if the kernel did nothing
    but its loaded FMAs and its tanh (one per hidden neuron per query), unoverlapped, on all
    cores; ``fma_only_queries_per_s_bound`` without the tanh.  Empty where there is no AVX-512."""
    from moth_ocp._util import build_shared_library

    if not _cpu_has("avx512f"):
        return {"unavailable": "no AVX-512F"}
    try:
        kern = (ROOT / "moth_ocp" / "inference" / "_kernels.c").read_text()
        src = "#define REAL float\n#define REAL_IS_DOUBLE 0\n#define NV 4\n" + kern + _FLOORS
        flags = ["-O3", "-march=native", "-fno-math-errno", "-ffp-contract=fast", "-pthread"]  # as the kernel
        path = build_shared_library(src, "moth_floor_bench", flags, link_flags=("-fPIC", "-shared"))
        lib = ctypes.CDLL(str(path))
    except (RuntimeError, OSError) as e:
        return {"unavailable": str(e)[-300:]}
    lib.fma_s.restype = lib.tanh_s.restype = ctypes.c_double
    lib.fma_s.argtypes = [ctypes.c_int, ctypes.c_int]
    lib.tanh_s.argtypes = [ctypes.c_int]
    reg, load = float(lib.fma_s(0, 200)), float(lib.fma_s(1, 200))
    th = float(lib.tanh_s(3000))
    fma_q, tanh_q = nnz / 16 * load, hidden / 16 * th  # seconds per query on one core
    return {"fma_register_s": reg, "fma_from_l1_s": load, "tanh_per_vector_s": th,
            "tanh_vector_in_fmas_from_l1": th / load, "cores": cores,
            "fma_only_queries_per_s_bound": cores / fma_q,
            "queries_per_s_bound": cores / (fma_q + tanh_q),
            "tanh_share_of_bound": tanh_q / (fma_q + tanh_q)}


def python_call_overhead(x, y, min_time: float) -> dict:
    """Seconds per call of the single-query callable's machinery alone: a ``moth_one_ext.Query``
    (the object predict_fast_one returns) bound to a C function that does nothing, q(x, out)."""
    from moth_ocp._util import build_shared_library
    from moth_ocp.inference._blocked import _one_ext

    mod = _one_ext()
    if mod is None:
        return {"unavailable": "the CPython extension could not be built"}
    lib = ctypes.CDLL(str(build_shared_library(
        "int moth_noop(void *h, const double *x, double *y) { (void)h; (void)x; (void)y; return 0; }",
        "moth_noop_bench", ["-O2"], link_flags=("-fPIC", "-shared"))))
    fn = ctypes.cast(lib.moth_noop, ctypes.c_void_p).value
    q = mod.Query(fn, 1, len(x), len(y), lib, np.empty)
    return best_per_call(lambda: q(x, y), min_time=min_time)


def best_time(fn, *, min_time: float, min_repeats: int = 5, max_repeats: int = 100_000) -> dict:
    """Best and median wall time of fn() over repeats lasting at least min_time seconds, and the
    process CPU time (all threads) of the median-CPU repeat (cpu_s: robust to a shared machine,
    where wall time depends on the share of the cores the run gets)."""
    fn()
    ts, cs = [], []
    t_end = time.perf_counter() + min_time
    while len(ts) < max_repeats and (len(ts) < min_repeats or time.perf_counter() < t_end):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return {"best_s": float(min(ts)), "median_s": float(np.median(ts)), "repeats": len(ts),
            "cpu_s": float(np.median(cs))}


def best_per_call(fn, *, min_time: float, calls: int = 50, min_rounds: int = 200) -> dict:
    """Seconds per call of a fast fn(): the best and median over rounds of ``calls`` back-to-back
    calls (the timer's own cost spread over the round), rounds lasting at least min_time."""
    fn()
    ts = []
    t_end = time.perf_counter() + min_time
    while len(ts) < min_rounds or time.perf_counter() < t_end:
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        ts.append((time.perf_counter() - t0) / calls)
    return {"best_s": float(min(ts)), "median_s": float(np.median(ts)), "rounds": len(ts), "calls": calls}


def pruned_paper_network(sparsity: float):
    import jax

    from nets import MLPConfig, init_stacked, magnitude_masks, network_keys

    mlp = MLPConfig()
    params = init_stacked(network_keys(0, [0]), mlp)
    masks = magnitude_masks(params, None, sparsity)
    params = jax.tree_util.tree_map(lambda p, m: p * m, params, masks)
    return mlp, jax.device_get(params), jax.device_get(masks)


def jax_forward(mlp, params, masks):
    import jax
    import jax.numpy as jnp

    from nets import apply

    p = type(params)(
        tuple(jnp.asarray(w[0]) for w in params.weights), tuple(jnp.asarray(b[0]) for b in params.biases)
    )
    m = (
        None
        if masks is None
        else type(masks)(
            tuple(jnp.asarray(w[0]) for w in masks.weights), tuple(jnp.asarray(b[0]) for b in masks.biases)
        )
    )
    f = jax.jit(lambda x: apply(p, x, mlp.activation, m))
    return lambda X: f(jnp.asarray(X, jnp.float32)).block_until_ready()


_JAX_X64 = r"""
import json, sys, time
import numpy as np
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
d = np.load(sys.argv[1])
n = len(d.files) // 2
ws = [jnp.asarray(d[f"w{i}"], jnp.float64) for i in range(n)]
bs = [jnp.asarray(d[f"b{i}"], jnp.float64) for i in range(n)]
X = jnp.asarray(d["X"], jnp.float64)

@jax.jit
def f(x):
    for i in range(n):
        x = x @ ws[i] + bs[i]
        if i < n - 1:
            x = jnp.tanh(x)
    return x

f(X).block_until_ready()
ts, cs = [], []
t_end = time.perf_counter() + float(sys.argv[2])
while len(ts) < 5 or time.perf_counter() < t_end:
    t0, c0 = time.perf_counter(), time.process_time()
    f(X).block_until_ready()
    ts.append(time.perf_counter() - t0)
    cs.append(time.process_time() - c0)
print(json.dumps({"best_s": min(ts), "median_s": float(np.median(ts)), "repeats": len(ts),
                  "cpu_s": float(np.median(cs))}))
"""


def _jax_float64(params, X, min_time: float) -> dict:
    """The JAX dense forward pass in float64 (jax_enable_x64 in a subprocess: the flag is global)."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "net.npz"
        arrs = {f"w{i}": np.asarray(w[0], np.float64) for i, w in enumerate(params.weights)}
        arrs.update({f"b{i}": np.asarray(b[0], np.float64) for i, b in enumerate(params.biases)})
        np.savez(f, X=np.asarray(X, np.float64), **arrs)
        r = subprocess.run([sys.executable, "-c", _JAX_X64, str(f), str(min_time)], capture_output=True,
                           text=True, timeout=600)
    if r.returncode != 0:
        return {"unavailable": r.stderr.strip()[-500:]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def dense_forwards(params, Xj: np.ndarray) -> dict:
    """The in-process dense forward passes of the paper network at batch Xj (its dtype): "numpy_blas"
    and, where torch is installed, "torch" (zero-argument callables; "torch_threads"), else
    "torch_unavailable"."""
    dt = Xj.dtype
    ws = [np.asarray(w[0], dt) for w in params.weights]
    bs = [np.asarray(b[0], dt) for b in params.biases]

    def np_forward():
        h = Xj
        for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
            h = h @ w
            h += b
            if i < len(ws) - 1:
                np.tanh(h, out=h)
        return h

    out: dict = {"numpy_blas": np_forward}
    try:
        import torch

        torch.set_grad_enabled(False)
        tw = [torch.as_tensor(w.copy()) for w in ws]
        tb = [torch.as_tensor(b.copy()) for b in bs]
        tX = torch.as_tensor(Xj.copy())

        def t_forward():
            h = tX
            for i, (w, b) in enumerate(zip(tw, tb, strict=True)):
                h = torch.addmm(b, h, w)
                if i < len(tw) - 1:
                    h = torch.tanh(h)
            return h

        out["torch"] = t_forward
        out["torch_threads"] = torch.get_num_threads()
    except ImportError as e:
        out["torch_unavailable"] = str(e)
    return out


def interleaved(mp, X, nets: dict, rounds: int, min_time: float, log) -> dict:
    """The sparse kernel and the in-process dense passes timed in alternation, ``rounds`` rounds of
    best-of-``min_time`` each: the ratio under the same machine state (this VM's clock moves by up
    to 2x within minutes, so rates from separate windows compare states as much as kernels).  Per
    dtype: each round's sparse and best dense FLOP/s, their ratio; the ratio of the best of all
    rounds and the median of the rounds' ratios."""
    nnz = next(iter(nets.values())).nnz
    out = {}
    for dt, net in nets.items():
        Xd = np.ascontiguousarray(X, dt)
        fwd = {k: v for k, v in dense_forwards(mp[1], Xd).items() if k in ("numpy_blas", "torch")}
        per = []
        for _ in range(rounds):
            d = {k: best_time(f, min_time=min_time)["best_s"] for k, f in fwd.items()}
            sp = best_time(lambda net=net, Xd=Xd: net.predict(Xd), min_time=min_time)["best_s"]
            dk = min(d, key=d.get)
            per.append({"dense": dk, "dense_flops_per_s": 2 * N_DENSE * len(X) / d[dk],
                        "sparse_flops_per_s": 2 * nnz * len(X) / sp})
            per[-1]["ratio"] = per[-1]["sparse_flops_per_s"] / per[-1]["dense_flops_per_s"]
        best_d = max(r["dense_flops_per_s"] for r in per)
        best_s = max(r["sparse_flops_per_s"] for r in per)
        out[dt] = {"rounds": per, "best_dense_flops_per_s": best_d, "best_sparse_flops_per_s": best_s,
                   "ratio_of_bests": best_s / best_d,
                   "median_ratio": float(np.median([r["ratio"] for r in per]))}
        log(f"  interleaved {dt}: {rounds} rounds, best sparse {best_s / 1e9:.1f} / best dense "
            f"{best_d / 1e9:.1f} GFLOP/s = {best_s / best_d:.2f}x; median of the rounds "
            f"{out[dt]['median_ratio']:.2f}x")
    return out


def dense_rates(mlp, params, X, min_time: float, log, dtype: str = "float32") -> dict:
    """The dense forward passes available in ``dtype`` (JAX jit, numpy BLAS, torch), best and median
    seconds per batch, queries/s and FLOP/s (2 x 330,512 per query) at batch len(X)."""
    out = {}
    dt = np.dtype(dtype)
    Xj = np.asarray(X, dt)
    if dt == np.float32:
        f = jax_forward(mlp, params, None)
        out["jax_jit"] = best_time(lambda: f(Xj), min_time=min_time)
    else:
        out["jax_jit"] = _jax_float64(params, Xj, min_time)
    fwd = dense_forwards(params, Xj)
    out["numpy_blas"] = best_time(fwd["numpy_blas"], min_time=min_time)
    if "torch" in fwd:
        out["torch"] = best_time(fwd["torch"], min_time=min_time)
        out["torch"]["threads"] = fwd["torch_threads"]
    else:
        out["torch"] = {"unavailable": fwd["torch_unavailable"]}
    for k, v in out.items():
        if "best_s" in v:
            v["queries_per_s"] = len(X) / v["best_s"]
            v["flops_per_s"] = 2 * N_DENSE * v["queries_per_s"]
            v["flops_per_cpu_s"] = 2 * N_DENSE * len(X) / v["cpu_s"]
            log(f"  dense {k} {dtype}: {v['queries_per_s']:.3g} queries/s, "
                f"{v['flops_per_s'] / 1e9:.1f} GFLOP/s")
    best = max((k for k in out if "flops_per_s" in out[k]), key=lambda k: out[k]["flops_per_s"])
    out["best"] = best
    out["best_flops_per_s"] = out[best]["flops_per_s"]
    out["best_queries_per_s"] = out[best]["queries_per_s"]
    out["best_flops_per_cpu_s"] = max(v["flops_per_cpu_s"] for v in out.values()
                                      if isinstance(v, dict) and "flops_per_cpu_s" in v)
    return out


EXPORT_FLAGS = {  # compiler flags of the exported C measured (the first: the README's recommendation)
    "O3_march_native": ["-O3", "-march=native"],
    "O2_march_native": ["-O2", "-march=native"],
    "O2_portable": ["-O2"],  # baseline x86-64: the scalar CSR loops and libm's tanh
}


def exported_c(ws, bs, activation, X, reps: int = 400, n: int = 200, real: str = "double",
               flags: tuple[str, ...] = ("-O3", "-march=native")):
    """single_query_c_s of the exported C source (identity scalers) compiled with ``flags``, timed
    in C (best of ``reps`` rounds of ``n`` queries); and its outputs."""
    from moth_ocp._util import build_shared_library
    from moth_ocp.inference import compact_layers, network_c_source
    from moth_ocp.inference._export import affine_maps

    cw, cb, _ = compact_layers(ws, bs, activation)
    xs, ys = affine_maps(None, None, cw[0].shape[0], cw[-1].shape[1])
    src = network_c_source(cw, cb, activation, xs, ys, real=real) + _HARNESS
    t0 = time.perf_counter()
    lib = ctypes.CDLL(
        str(
            build_shared_library(
                src,
                "moth_export_bench",
                [*flags, "-std=gnu99"],
                link_flags=("-fPIC", "-shared"),
            )
        )
    )
    compile_s = time.perf_counter() - t0
    dp = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    lib.bench_predict.restype = ctypes.c_double
    lib.bench_predict.argtypes = [ctypes.c_long, ctypes.c_int, dp, ctypes.c_long, dp]
    Xc = np.ascontiguousarray(X, np.float64)
    Y = np.zeros((len(Xc), 7))
    lib.bench_predict(len(Xc), 1, Xc, len(Xc), Y)  # every row once: the outputs
    best = lib.bench_predict(n, reps, Xc, len(Xc), np.zeros((len(Xc), 7)))
    return float(best), Y, compile_s


def measure(
    sparsity: float,
    batch: int,
    min_time: float,
    threads: int | None,
    log,
    dense: dict | None = None,
    mlp_params=None,
    export_flags: tuple[str, ...] = tuple(EXPORT_FLAGS),
) -> dict:
    from moth_ocp.inference import SparseConfig, SparseNetwork, layers_from_params

    mlp, params, masks = mlp_params or pruned_paper_network(sparsity)
    ws, bs = layers_from_params(params, masks, 0)
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.5, 0.5, (batch, 10))
    ref = np.asarray(jax_forward(mlp, params, masks)(X[:2000]), np.float64)
    res: dict = {"sparsity": sparsity, "batch": batch}
    nets = {}
    for dt in ("float32", "float64"):
        t0 = time.perf_counter()
        nets[dt] = SparseNetwork(ws, bs, mlp.activation, config=SparseConfig(dtype=dt, threads=threads))
        res[f"load_s_{dt}"] = time.perf_counter() - t0
    sp = nets["float64"]
    res["compaction"] = {
        "n_dense": sp.n_dense,
        "nnz_pruned": sp.nnz_pruned,
        "nnz_after": sp.nnz,
        "hidden_widths": sp.info["hidden_widths"],
        "reduction_vs_dense": sp.n_dense / max(1, sp.nnz),
        "layers": {dt: n._blk.layer_times for dt, n in nets.items()},
    }
    agree = {}
    batched = {}
    for dt, net in nets.items():
        Xd = np.ascontiguousarray(X, dt)
        agree[dt] = float(np.abs(net.predict(Xd[:2000]) - ref).max())
        r = best_time(lambda net=net, Xd=Xd: net.predict(Xd), min_time=min_time)
        r["queries_per_s"] = batch / r["best_s"]
        r["effective_flops_per_s"] = 2 * sp.nnz * r["queries_per_s"]
        r["effective_flops_per_cpu_s"] = 2 * sp.nnz * batch / r["cpu_s"]
        batched[dt] = r
        log(
            f"  sparse {sparsity} {dt}: {r['queries_per_s']:.3g} queries/s, "
            f"{r['effective_flops_per_s'] / 1e9:.1f} effective GFLOP/s (batch {batch})"
        )
    res["batched"] = batched
    # single query from Python (one C call per query), in either dtype (float64 in and out)
    single: dict = {}
    x1 = X[0].copy()
    y1 = np.empty(7)
    single["python_call_overhead_s"] = python_call_overhead(x1, y1, min_time)
    for dt, net in nets.items():
        q = net.predict_fast_one()
        r0 = best_per_call(lambda q=q: q(x1, y1), min_time=min_time)
        r1 = best_per_call(lambda q=q: q(x1), min_time=min_time)
        r2 = best_per_call(lambda net=net: net.predict_one(x1), min_time=min_time)
        r3 = best_time(lambda net=net: net.predict_serial(X[:200], path="c"), min_time=min_time)
        agree[f"single_query_{dt}"] = float(np.abs(net.predict_serial(X[:200], path="c") - ref[:200]).max())
        k_s = r3["best_s"] / 200
        # the other single-query kernel (SELL with gathers), same dtype, for the record
        sell = SparseNetwork(ws, bs, mlp.activation, config=SparseConfig(dtype=dt, threads=threads,
                                                                           single_kernel="sell"))
        qs = sell.predict_fast_one()
        r4 = best_per_call(lambda q=qs: q(x1, y1), min_time=min_time)
        agree[f"single_query_sell_{dt}"] = float(np.abs(sell.predict_serial(X[:200], path="c")
                                                        - ref[:200]).max())
        single[dt] = {
            "kernel": net.single_query_kernel,  # "window" (AVX-512 permutes), "sell" (gathers) or "code"
            "kernel_choice_times_s": getattr(net._one_kernel(), "single_times", {}),
            "python_predict_fast_one_into": r0,  # q(x, out): the headline single_query_python_s
            "python_predict_fast_one": r1,
            "python_predict_one": r2,
            "kernel_serial_in_c_per_query_s": k_s,
            "python_overhead_s": r0["best_s"] - k_s,  # two timings' difference: noisy under load
            "python_predict_fast_one_into_sell_kernel": r4,
        }
        log(
            f"  single query {sparsity} {dt} ({net.single_query_kernel} kernel): python q(x, out) "
            f"{r0['best_s'] * 1e6:.2f} us, q(x) {r1['best_s'] * 1e6:.2f} us, predict_one "
            f"{r2['best_s'] * 1e6:.2f} us; kernel in C {k_s * 1e6:.2f} us; the SELL kernel from "
            f"python {r4['best_s'] * 1e6:.2f} us"
        )
    for real in ("double", "float"):
        for fk in export_flags:
            fl = EXPORT_FLAGS[fk]
            t_c, Yc, comp = exported_c(ws, bs, mlp.activation, X[:200], real=real, flags=tuple(fl))
            key = f"exported_c_{real}" + ("" if fk == "O3_march_native" else f"_{fk}")
            agree[key] = float(np.abs(Yc - ref[:200]).max())
            single[f"exported_c_{real}_arithmetic" + ("" if fk == "O3_march_native" else f"_{fk}")] = {
                "in_c_per_query_s": t_c, "compile_s": comp, "flags": fl}
            log(f"  exported C ({real} arithmetic, {' '.join(fl)}), timed in C: {t_c * 1e6:.2f} us")
    single["gather_floor"] = gather_floor(sp.nnz)
    from moth_ocp.inference import compact_layers
    from moth_ocp.inference._blocked import sell_layout

    sell_steps = sum(len(S["val"]) for S in sell_layout(*compact_layers(ws, bs, mlp.activation)[:2], 8))
    single["avx2_step_floor"] = af = avx2_step_floor(sell_steps)
    if "scalar_build" in af:
        log(f"  AVX2 SELL step in a hot loop: {af['scalar_build']['per_step_s'] * 1e9:.2f} ns built from "
            f"scalar loads, {af['vgatherdps']['per_step_s'] * 1e9:.2f} ns by vgatherdps; x {sell_steps} "
            f"steps: {af['scalar_build']['single_query_floor_s'] * 1e6:.2f} us before tanh and front end")
    hidden = int(sum(sp.info["hidden_widths"]))
    res["machine_floors"] = fl = machine_floors(sp.nnz, hidden, threads or len(os.sched_getaffinity(0)))
    if "queries_per_s_bound" in fl:
        fl["measured_float32_over_bound"] = batched["float32"]["queries_per_s"] / fl["queries_per_s_bound"]
        log(f"  floors: FMA from L1 {fl['fma_from_l1_s'] * 1e9:.3f} ns, tanh "
            f"{fl['tanh_per_vector_s'] * 1e9:.2f} ns per vector ({fl['tanh_share_of_bound']:.0%} of "
            f"the bound); bound {fl['queries_per_s_bound'] / 1e6:.2f} M queries/s, measured "
            f"{fl['measured_float32_over_bound']:.0%} of it")
    res["single_query"] = single
    best_py = min(nets, key=lambda dt: single[dt]["python_predict_fast_one_into"]["best_s"])
    r1 = single[best_py]["python_predict_fast_one_into"]
    # the exported C's best arithmetic (both take and return double; float is the JAX network's own
    # precision): single_query_c_s, with the double arithmetic's time beside it
    c_real = min(("double", "float"), key=lambda r: single[f"exported_c_{r}_arithmetic"]["in_c_per_query_s"])
    t_c = single[f"exported_c_{c_real}_arithmetic"]["in_c_per_query_s"]
    res["single_query_c_arithmetic"] = c_real
    res["single_query_c_double_arithmetic_s"] = single["exported_c_double_arithmetic"]["in_c_per_query_s"]
    res["single_query_python_dtype"] = best_py
    res["agreement_max_abs_scaled"] = agree
    best_dt = max(batched, key=lambda k: batched[k]["queries_per_s"])
    res["sparse_queries_per_s"] = batched[best_dt]["queries_per_s"]
    res["sparse_effective_flops_per_s"] = batched[best_dt]["effective_flops_per_s"]
    res["sparse_best_dtype"] = best_dt
    res["single_query_python_s"] = r1["best_s"]
    res["single_query_c_s"] = t_c
    if dense is not None:  # {"float32": dense_rates(...), "float64": ...}
        compare(res, dense)
    return res


def compare(res: dict, dense: dict) -> None:
    """Each dtype's sparse rate against the best dense pass of the same dtype (and, for the record,
    against the best dense pass of any dtype)."""
    batched = res["batched"]
    best_any = max(d["best_flops_per_s"] for d in dense.values())
    res["dense_flops_per_s"] = best_any
    res["dense_flops_per_s_by_dtype"] = {dt: dense[dt]["best_flops_per_s"] for dt in dense}
    res["dense_best_by_dtype"] = {dt: dense[dt]["best"] for dt in dense}
    res["sparse_over_dense_flops"] = {
        dt: batched[dt]["effective_flops_per_s"] / dense[dt]["best_flops_per_s"] for dt in batched
    }
    res["sparse_over_dense_flops_vs_best_any_dtype"] = {
        dt: batched[dt]["effective_flops_per_s"] / best_any for dt in batched
    }
    res["sparse_over_dense_flops_per_cpu_s"] = {  # per CPU second (median repeats): load-robust
        dt: batched[dt]["effective_flops_per_cpu_s"] / dense[dt]["best_flops_per_cpu_s"] for dt in batched
    }
    res["sparse_over_dense_queries"] = {
        dt: batched[dt]["queries_per_s"] / dense[dt]["best_queries_per_s"] for dt in batched
    }


def optimizer_latency() -> dict:
    """The optimizer's single-problem latency from the committed results."""
    out = {}
    try:
        d = json.loads((ROOT / "benchmarks/results/network_vs_optimizer.json").read_text())
        out["network_vs_optimizer_mean_s"] = float(d["trained"]["optimizer"]["solve_time"]["mean_abs"])
    except (OSError, KeyError, ValueError):
        pass
    try:
        d = json.loads((ROOT / "benchmarks/results/inverse_mpc.json").read_text())
        out["inverse_mpc_p50_s"] = float(d["inverse"]["solve_time_ms"]["p50"]) / 1e3
    except (OSError, KeyError, ValueError):
        pass
    return out


def optimizer_in_run(n_single: int, n_batch: int, seed: int, workers: int, log) -> dict:
    """The optimizer (``solve_inverse``, default settings) timed in this run on this machine, on
    fresh exact-target problems (``benchmarks.inverse_mpc.inverse_problems``: uniform in the sampling
    box, reference-integrator targets): ``n_single`` solved one at a time (a query's latency) and
    ``n_batch`` in one call on all cores (the amortised cost per problem)."""
    from benchmarks.inverse_mpc import inverse_problems
    from moth_ocp.model import POSITION_INDEX
    from moth_ocp.ocp import solve_inverse

    x0, _, xf = inverse_problems(max(n_single, n_batch), seed)
    tg = xf[:, list(POSITION_INDEX)]
    solve_inverse(x0[0], tg[0], workers=1)  # compile outside the timing
    single = []
    for i in range(min(n_single, len(x0))):
        t = time.perf_counter()
        solve_inverse(x0[i], tg[i], workers=1)
        single.append(time.perf_counter() - t)
    nb = min(n_batch, len(x0))
    t = time.perf_counter()
    res = solve_inverse(x0[:nb], tg[:nb], workers=workers)
    wall = time.perf_counter() - t
    single = np.array(single)
    out = {"seed": seed, "n_single": int(single.size), "n_batch": nb, "workers": workers,
           "one_at_a_time_p50_s": float(np.median(single)), "one_at_a_time_mean_s": float(single.mean()),
           "one_at_a_time_p99_s": float(np.percentile(single, 99)),
           "amortised_s": wall / nb, "batch_success_rate": float(np.mean(res.success))}
    log(f"optimizer in this run: one at a time p50 {out['one_at_a_time_p50_s'] * 1e3:.2f} ms "
        f"(mean {out['one_at_a_time_mean_s'] * 1e3:.2f}), amortised {out['amortised_s'] * 1e3:.3f} ms "
        f"per problem ({nb} problems, {workers} workers)")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sparsity", type=float, default=0.93, help="sparsity of the main measurement (0.93)")
    ap.add_argument("--quick", action="store_true", help="only --sparsity, no sweep")
    ap.add_argument("--batch", type=int, default=10_000, help="batch of the rate measurements (>= 10000)")
    ap.add_argument("--min-time", type=float, default=1.0, help="seconds per timing (1.0)")
    ap.add_argument("--threads", type=int, default=None, help="threads of the sparse kernel (all cores)")
    ap.add_argument("--optimizer-single", type=int, default=100,
                    help="problems the optimizer solves one at a time in this run (100)")
    ap.add_argument("--optimizer-batch", type=int, default=1000,
                    help="problems of the optimizer's batch in this run (1000)")
    ap.add_argument("--optimizer-seed", type=int, default=600,
                    help="seed of those fresh problems (600: never used for data, tuning or selection)")
    ap.add_argument("--rounds", type=int, default=8,
                    help="rounds of the interleaved sparse/dense comparison (each pass --min-time / 4)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "sparse_inference.json"))
    args = ap.parse_args(argv)
    if args.batch < 10_000:
        ap.error("--batch must be >= 10000 (the issue's rate measurements)")
    if not 0.0 <= args.sparsity < 1.0:
        ap.error("--sparsity must be in [0, 1)")
    log = print
    out: dict = {
        "command": "python -m benchmarks.sparse_inference "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "load_average_at_start": os.getloadavg(),
        },
    }
    t0 = time.perf_counter()
    mp = pruned_paper_network(args.sparsity)
    X = np.random.default_rng(0).uniform(-0.5, 0.5, (args.batch, 10))
    log(f"dense 10-400-400-400-16-7, batch {args.batch}")
    dense = {dt: dense_rates(mp[0], mp[1], X, args.min_time, log, dt) for dt in ("float32", "float64")}
    out["dense"] = dense
    log(f"sparse at {args.sparsity}")
    main_res = measure(args.sparsity, args.batch, args.min_time, args.threads, log, None, mp)
    # the dense rates again after the sparse measurement (load changes during the run): the best of
    # the two measurements per dtype is the comparison
    d2 = {dt: dense_rates(mp[0], mp[1], X, args.min_time, log, dt) for dt in ("float32", "float64")}
    out["dense_after"] = d2
    dense_best = {
        dt: {**max((dense[dt], d2[dt]), key=lambda d: d["best_flops_per_s"]),
             "best_flops_per_cpu_s": max(dense[dt]["best_flops_per_cpu_s"], d2[dt]["best_flops_per_cpu_s"])}
        for dt in dense
    }
    compare(main_res, dense_best)
    log("interleaved: the sparse kernel and the dense passes in alternation")
    from moth_ocp.inference import SparseConfig, SparseNetwork, layers_from_params

    ws, bs = layers_from_params(mp[1], mp[2], 0)
    nets = {dt: SparseNetwork(ws, bs, mp[0].activation, config=SparseConfig(dtype=dt, threads=args.threads))
            for dt in ("float32", "float64")}
    out["interleaved"] = inter = interleaved(mp, X, nets, args.rounds, args.min_time / 4, log)
    out["dense_flops_per_s"] = main_res["dense_flops_per_s"]
    out["dense_flops_per_s_by_dtype"] = main_res["dense_flops_per_s_by_dtype"]
    out["main"] = main_res
    opt = optimizer_latency()
    t_opt = opt.get("network_vs_optimizer_mean_s")
    out["optimizer"] = {
        **opt,
        "compared_to": "network_vs_optimizer_mean_s (the optimizer's mean solve time of "
        "one inverse problem in benchmarks/results/network_vs_optimizer.json)",
    }
    for k in (
        "sparse_effective_flops_per_s",
        "sparse_queries_per_s",
        "single_query_python_s",
        "single_query_c_s",
        "agreement_max_abs_scaled",
        "compaction",
    ):
        out[k] = main_res[k]
    agree = main_res["agreement_max_abs_scaled"]
    out["sparse_over_dense_flops"] = main_res["sparse_over_dense_flops"]
    out["sparse_over_dense_flops_per_cpu_s"] = main_res["sparse_over_dense_flops_per_cpu_s"]
    out["sparse_over_dense_flops_interleaved"] = {
        dt: {k: inter[dt][k] for k in ("ratio_of_bests", "median_ratio")} for dt in inter
    }
    targets = {
        "sparse_effective_flops_per_s >= 0.5 x dense_flops_per_s (float32 vs best float32 dense)":
        main_res["sparse_over_dense_flops"]["float32"] >= 0.5,
        "float64: sparse >= 0.5 x the best float64 dense pass": main_res["sparse_over_dense_flops"]["float64"]
        >= 0.5,
        "single_query_python_s <= 2e-6": out["single_query_python_s"] <= 2e-6,
        "single_query_c_s <= 1e-6": out["single_query_c_s"] <= 1e-6,
        "agreement float32 and float64 <= 1e-5": max(agree.values()) <= 1e-5,
        "interleaved, float32: best sparse >= 0.5 x best dense of the same rounds":
        inter["float32"]["ratio_of_bests"] >= 0.5,
        "interleaved, float64: best sparse >= 0.5 x best dense of the same rounds":
        inter["float64"]["ratio_of_bests"] >= 0.5,
    }
    # the optimizer on this machine in this run: a single query against one problem solved alone,
    # the batched kernel's rate against the amortised cost of a batch on all cores
    oir = out["optimizer_in_run"] = optimizer_in_run(args.optimizer_single, args.optimizer_batch,
                                                     args.optimizer_seed, os.cpu_count() or 1, log)
    out["speedup_vs_optimizer_in_run"] = {
        "single_query_python_vs_one_at_a_time_p50": oir["one_at_a_time_p50_s"] / out["single_query_python_s"],
        "single_query_c_vs_one_at_a_time_p50": oir["one_at_a_time_p50_s"] / out["single_query_c_s"],
        "batched_vs_amortised": oir["amortised_s"] * out["sparse_queries_per_s"],
        "single_query_python_vs_amortised": oir["amortised_s"] / out["single_query_python_s"],
    }
    targets["in this run: single query (Python) >= 1000 x faster than one problem solved alone (p50)"] = (
        out["speedup_vs_optimizer_in_run"]["single_query_python_vs_one_at_a_time_p50"] >= 1000
    )
    if t_opt:
        out["speedup_vs_optimizer_single_query_python"] = t_opt / out["single_query_python_s"]
        out["speedup_vs_optimizer_single_query_c"] = t_opt / out["single_query_c_s"]
        out["speedup_vs_optimizer_batched"] = t_opt * out["sparse_queries_per_s"]
        targets["speedup over the optimizer per query (Python) >= 1000"] = (
            out["speedup_vs_optimizer_single_query_python"] >= 1000
        )
    out["targets_met"] = targets
    if not args.quick:
        out["sweep"] = []
        for s in SWEEP:
            log(f"sweep: sparsity {s}")
            out["sweep"].append(
                main_res
                if s == args.sparsity
                else measure(s, args.batch, args.min_time, args.threads, log, dense_best,
                             export_flags=("O3_march_native",))
            )
    out["machine"]["load_average_at_end"] = os.getloadavg()
    out["seconds"] = time.perf_counter() - t0
    p = Path(args.out)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(out, indent=1, default=float))
    summary = {
        k: out[k]
        for k in (
            "dense_flops_per_s",
            "dense_flops_per_s_by_dtype",
            "sparse_over_dense_flops",
            "sparse_over_dense_flops_per_cpu_s",
            "sparse_over_dense_flops_interleaved",
            "sparse_effective_flops_per_s",
            "sparse_queries_per_s",
            "single_query_python_s",
            "single_query_c_s",
            "agreement_max_abs_scaled",
        )
    }
    print(json.dumps(summary, indent=1, default=float))
    print(json.dumps(targets, indent=1))
    print(f"-> {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
