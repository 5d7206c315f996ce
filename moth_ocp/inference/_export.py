"""C source of one compacted network, generated from its nonzeros: the "code" single-query kernel
of :class:`moth_ocp.inference.SparseNetwork` and the dependency-free C99 export (``moth-ocp
export-c``, ``_export_file.py``).

:func:`network_c_source` writes ``int NAME(const double in[d_in], double out[d_out])``: physical
inputs to physical outputs (the min-max scalers baked in), returning 0, or 1 + the index of the
first non-finite input (the outputs are then NaN).  The preprocessor picks one implementation:

* with GCC/Clang and AVX-512 (unless ``MOTH_PORTABLE`` is defined): windowed permutes (the
  layout of :func:`moth_ocp.inference._blocked.window_layout`: output neurons in blocks of one
  vector, inputs in windows of two, one two-register permute and one FMA per step, no gathers),
  and a vectorised tanh (exp-based in double, |error| < 1e-15; a rational in float); with AVX2:
  straight-line SELL-C code (the layout of :func:`moth_ocp.inference._blocked.sell_layout`, one
  32-byte vector per group: the inputs gathered from known offsets, one FMA per step; CSR loops
  when a layer is longer than ``straight_line_max_steps``) and the vectorised tanh.
* otherwise (any C99 compiler, e.g. a microcontroller): CSR loops over the nonzeros (four partial
  sums) and libm's tanh/atan.

Both compute in ``real`` (double by default).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["network_c_source", "network_c_header", "affine_maps"]


def affine_maps(x_scaler, y_scaler, d_in: int, d_out: int) -> tuple[np.ndarray, np.ndarray]:
    """(2 d_in,) scale/shift taking physical inputs to scaled, (2 d_out,) scaled outputs to physical."""

    def aff(s, d, inverse):
        if s is None:
            return np.concatenate([np.ones(d), np.zeros(d)])
        lo, hi = np.asarray(s.lo, np.float64), np.asarray(s.hi, np.float64)
        span = np.where(hi > lo, hi - lo, 1.0)
        return (
            np.concatenate([span, 0.5 * span + lo])
            if inverse
            else np.concatenate([1.0 / span, -lo / span - 0.5])
        )

    return aff(x_scaler, d_in, False), aff(y_scaler, d_out, True)


def _num(v: float, real: str) -> str:
    s = repr(float(v))
    if s in ("inf", "-inf", "nan"):
        raise ValueError(f"non-finite constant {s} in the network")
    return s + ("f" if real == "float" else "")


def _arr(vals, real: str, per_line: int = 6) -> str:
    vals = [_num(v, real) for v in np.ravel(vals)]
    if not vals:
        vals = ["0"]
    return ",\n  ".join(", ".join(vals[i : i + per_line]) for i in range(0, len(vals), per_line))


_VEC_TANH = {
    "double": r"""
#if defined(__AVX512F__) && MOTH_TILE == 8
/* tanh(x) = sign(x) (1 - 2 / (exp(2|x|) + 1)), a = min(|x|, 19.5): exp(2a) = 2^u exp(2r),
   u = round(32 a / ln2) / 16 (t = 2a/ln2 + 1.5 * 2^48: its last 4 mantissa bits are j = 16 u mod 16),
   r = a - u ln2/2; 2^u = 2^(j/16) (a 16-entry table, vpermt2pd) 2^floor(u) (vscalefpd); exp(2r) by
   its Taylor polynomial of degree 6; one division; |error| < 5e-16 */
static mv m_tanh(mv x) {
  const __m512d sgn = _mm512_castsi512_pd(_mm512_set1_epi64((long long)0x8000000000000000ULL));
  const __m512d t0 = _mm512_setr_pd(1.0, 1.0442737824274138, 1.0905077326652577, 1.1387886347566916,
                                    1.1892071150027210, 1.2418578120734840, 1.2968395546510096,
                                    1.3542555469368927);
  const __m512d t1 = _mm512_setr_pd(1.4142135623730951, 1.4768261459394993, 1.5422108254079407,
                                    1.6104903319492543, 1.6817928305074290, 1.7562521603732995,
                                    1.8340080864093424, 1.9152065613971474);
  const __m512d magic = _mm512_set1_pd(422212465065984.0);
  const __m512d one = _mm512_set1_pd(1.0), two = _mm512_set1_pd(2.0);
  __m512d a, t, u, r, p, tj, d;
  __m512i j;
  a = _mm512_min_pd((__m512d)((mi)x & ~(mi)sgn), _mm512_set1_pd(19.5)); /* bit ops: AVX512F only */
  t = _mm512_fmadd_pd(a, _mm512_set1_pd(2.8853900817779268), magic);
  u = _mm512_sub_pd(t, magic);
  r = _mm512_fnmadd_pd(u, _mm512_set1_pd(0.6931471803691238 / 2), a);
  r = _mm512_fnmadd_pd(u, _mm512_set1_pd(1.9082149292705877e-10 / 2), r);
  p = _mm512_set1_pd(64.0 / 720.0);
  p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(32.0 / 120.0));
  p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(16.0 / 24.0));
  p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(8.0 / 6.0));
  p = _mm512_fmadd_pd(p, r, two);
  p = _mm512_fmadd_pd(p, r, two);
  p = _mm512_fmadd_pd(p, r, one);
  j = _mm512_and_si512(_mm512_castpd_si512(t), _mm512_set1_epi64(15));
  tj = _mm512_scalef_pd(_mm512_permutex2var_pd(t0, j, t1), u);
  d = _mm512_fmadd_pd(p, tj, one);
  return (mv)((mi)_mm512_sub_pd(one, _mm512_div_pd(two, d)) | ((mi)x & (mi)sgn));
}
#else
static mv m_recip(mv d) {
#if defined(__AVX512VL__) && MOTH_TILE == 4
  mv r = (mv)_mm256_rcp14_pd((__m256d)d);
  r = r * (2 - d * r);
  return r * (2 - d * r);
#elif defined(__AVX512F__) && MOTH_TILE == 8
  mv r = (mv)_mm512_rcp14_pd((__m512d)d);
  r = r * (2 - d * r);
  return r * (2 - d * r);
#else
  return 1 / d;
#endif
}
/* tanh(x) = sign(x) (1 - 2 / (exp(2|x|) + 1)), exp(y) = 2^n p(r), |r| <= ln2 / 2 */
static mv m_tanh(mv x) {
  const mi sgn = (mi){0} + (long long)0x8000000000000000ULL;
  const mi xs = (mi)x & sgn;
  mv ax = (mv)((mi)x ^ xs);
  const mi lt = ax < 19.5;
  ax = (mv)(((mi)ax & lt) | ((mi)((mv){0} + 19.5) & ~lt));
  {
    const mv y = ax + ax;
    const mv t = y * 1.4426950408889634 + 6755399441055744.0;
    const mv nf = t - 6755399441055744.0;
    const mv r = y - nf * 0.6931471803691238 - nf * 1.9082149292705877e-10;
    mv p = (mv){0} + 1.0 / 479001600.0;
    mv e;
    p = p * r + 1.0 / 39916800.0; p = p * r + 1.0 / 3628800.0; p = p * r + 1.0 / 362880.0;
    p = p * r + 1.0 / 40320.0; p = p * r + 1.0 / 5040.0; p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0; p = p * r + 1.0 / 24.0; p = p * r + 1.0 / 6.0;
    p = p * r + 0.5; p = p * r + 1.0; p = p * r + 1.0;
    /* 2^n from t's bits (t = 1.5 * 2^52 + n exactly; the shift drops the rest): no double-to-int64
       conversion, which AVX2 lacks */
    e = p * (mv)(((mi)t + 1023) << 52);
    return (mv)((mi)(1 - 2 * m_recip(e + 1)) | xs);
  }
}
#endif
""",
    "float": r"""
static mv m_recip(mv d) {
#if defined(__AVX512VL__) && MOTH_TILE == 8
  mv r = (mv)_mm256_rcp14_ps((__m256)d);
  return r * (2 - d * r);
#elif defined(__AVX512F__) && MOTH_TILE == 16
  mv r = (mv)_mm512_rcp14_ps((__m512)d);
  return r * (2 - d * r);
#else
  return 1 / d;
#endif
}
/* Eigen's rational tanh (degree 13 / 6) on [-7.99881, 7.99881], |error| < 4e-7 in float */
static mv m_tanh(mv x) {
  const mi lo = x < -7.99881172180175781f, hi = x > 7.99881172180175781f;
  mv x2, p, q;
  x = (mv)(((mi)x & ~(lo | hi)) | ((mi)((mv){0} - 7.99881172180175781f) & lo)
           | ((mi)((mv){0} + 7.99881172180175781f) & hi));
  x2 = x * x;
  p = (mv){0} - 2.76076847742355e-16f;
  p = p * x2 + 2.00018790482477e-13f; p = p * x2 - 8.60467152213735e-11f;
  p = p * x2 + 5.12229709037114e-08f; p = p * x2 + 1.48572235717979e-05f;
  p = p * x2 + 6.37261928875436e-04f; p = p * x2 + 4.89352455891786e-03f;
  p = p * x;
  q = (mv){0} + 1.19825839466702e-06f;
  q = q * x2 + 1.18534705686654e-04f; q = q * x2 + 2.26843463243900e-03f;
  q = q * x2 + 4.89352518554385e-03f;
  return p * m_recip(q);
}
""",
}


def network_c_header(name: str, d_in: int, d_out: int, guard: str, comment: str) -> str:
    return (
        f'{comment}\n#ifndef {guard}\n#define {guard}\n\n#ifdef __cplusplus\nextern "C" {{\n#endif\n\n'
        f"/* physical inputs in[{d_in}] -> physical outputs out[{d_out}]; returns 0, or 1 + the index of\n"
        f"   the first non-finite input (out is then all NaN) */\n"
        f"int {name}(const double in[{d_in}], double out[{d_out}]);\n\n"
        f"#ifdef __cplusplus\n}}\n#endif\n\n#endif /* {guard} */\n"
    )


def network_c_source(
    weights: Sequence[ArrayLike],
    biases: Sequence[ArrayLike],
    activation: str,
    xs: ArrayLike,
    ys: ArrayLike,
    *,
    name: str = "predict",
    real: str = "double",
    header: str | None = None,
    comment: str = "",
    straight_line_max_steps: int | None = None,
    order_swaps: int | None = None,
) -> str:
    """C source for one (compacted) network; see the module docstring.

    weights (n_in, n_out) / biases per layer (zeros = pruned); xs/ys from :func:`affine_maps`;
    straight_line_max_steps: an AVX-512 layer of at most this many windowed steps is straight-line
    code, a larger one a loop; AVX2 builds use the straight-line SELL-C code when no layer has more
    SELL steps than this, else CSR loops (default :data:`STRAIGHT_LINE_MAX_STEPS`);
    real: "double" or "float" arithmetic; header: a file name to #include (the export);
    order_swaps: swaps the search for the AVX-512 layout's neuron order tries (``window_order``;
    default :func:`thorough_swaps`: the export runs once, so it searches 60x longer than a
    :class:`SparseNetwork` does on construction - on the 93 % paper network 1 204 float steps
    instead of 1 317, in about a second).
    """
    if activation not in ("tanh", "arctan"):
        raise ValueError(f"activation must be 'tanh' or 'arctan', got {activation!r}")
    if real not in ("double", "float"):
        raise ValueError(f"real must be 'double' or 'float', got {real!r}")
    tile = 8 if real == "double" else 16  # 64-byte vectors for the activation pass
    ws = [np.asarray(w, np.float64) for w in weights]
    bs = [np.asarray(b, np.float64).ravel() for b in biases]
    d_in, d_out, nl = ws[0].shape[0], ws[-1].shape[1], len(ws)
    widths = [d_in] + [w.shape[1] for w in ws]
    # activations: whole vectors, the inputs padded to a window of two, a layer's outputs plus one
    # vector (the windowed kernel's last window reads two)
    padin = 2 * tile * -(-d_in // (2 * tile))
    maxp = max([padin] + [tile * (-(-n // tile) + 1) for n in widths[1:]])
    sfx = "f" if real == "float" else ""
    isz = "long long" if real == "double" else "int"
    L = [comment, "#include <math.h>"]
    if header:
        L.append(f'#include "{header}"')
    L += [
        "",
        f"typedef {real} m_real;",
        "#if defined(__GNUC__) && !defined(MOTH_PORTABLE) && defined(__AVX512F__)",
        "#define MOTH_VEC 1",
        "#define MOTH_VB 64",
        "#include <immintrin.h>",
        "#elif defined(__GNUC__) && !defined(MOTH_PORTABLE) && defined(__AVX2__)",
        "#define MOTH_VEC 1",
        "#define MOTH_VB 32",
        "#else",
        "#define MOTH_VEC 0",
        "#define MOTH_VB 64",
        "#endif",
        f"#define MOTH_TILE (MOTH_VB / {8 if real == 'double' else 4})",
        "",
        f"static const double m_xs[{2 * d_in}] = {{\n  {_arr(xs, 'double')}}};",
        f"static const double m_ys[{2 * d_out}] = {{\n  {_arr(ys, 'double')}}};",
        "",
    ]
    L += [
        "#if MOTH_VEC",
        "__extension__ typedef m_real mv __attribute__((vector_size(MOTH_VB), aligned(MOTH_VB)));",
        f"__extension__ typedef {isz} mi __attribute__((vector_size(MOTH_VB)));",
        (
            _VEC_TANH[real]
            .replace("defined(__AVX512VL__) && MOTH_TILE == 4", "0")
            .replace("defined(__AVX512VL__) && MOTH_TILE == 8", "0")
        )
        if activation == "tanh"
        else "static mv m_tanh(mv x) { int j; for (j = 0; j < MOTH_TILE; ++j) x[j] = "
        f"atan{sfx}(x[j]); return x; }}",
        "/* the activation of n values, one vector at a time (g is padded to whole vectors) */",
        "__attribute__((unused)) static void m_act(m_real *g, int n) {",
        "  int q;",
        "  for (q = 0; q < n; q += MOTH_TILE) *(mv *)(g + q) = m_tanh(*(mv *)(g + q));",
        "}",
        "#else",
        "static void m_act(m_real *g, int n) {",
        "  int q;",
        f"  for (q = 0; q < n; ++q) g[q] = {'tanh' if activation == 'tanh' else 'atan'}{sfx}(g[q]);",
        "}",
        "#endif",
        "",
    ]
    from ._blocked import sell_layout, thorough_swaps, window_layout, window_order

    spb = 8 if real == "double" else 4  # permute steps per index vector (one byte each)
    pfun, vtype, sfun = (("_mm512_permutex2var_pd", "__m512d", "_mm512_srli_epi64") if real == "double"
                         else ("_mm512_permutex2var_ps", "__m512", "_mm512_srli_epi32"))
    L += [
        "#if MOTH_VEC && MOTH_VB == 64",
        "/* windowed permutes (no gathers): output neurons in blocks of one vector, inputs in windows",
        "   of two; per block and window, step k gives each output lane its k-th nonzero in the window",
        "   (weight 0 past its last) by a two-register permute and one FMA.  The permute indices are",
        f"   packed one byte per step, {spb} steps per lane of an index vector. */",
        f"#define M_PERM(a, i, b) ((mv){pfun}(({vtype})(a), (__m512i)(i), ({vtype})(b)))",
        f"#define M_SHR(i) ((mi){sfun}((__m512i)(i), 8))",
        "/* a pointer the compiler must treat as unknown: the straight-line layers then load weights and",
        "   permute indices from a register base (one-byte displacements) and shift the packed indices",
        "   at run time, instead of folding every step's shifted index into a constant of its own (two",
        "   64-byte loads per step instead of one) */",
        "#define M_OPAQUE(p) __asm__(\"\" : \"+r\"(p))",
    ]
    smax = STRAIGHT_LINE_MAX_STEPS if straight_line_max_steps is None else int(straight_line_max_steps)
    swaps = thorough_swaps(ws) if order_swaps is None else int(order_swaps)
    wws, wbs, _ = window_order(ws, bs, tile, iters=swaps)  # the same network, hidden neurons reordered
    for li, W in enumerate(window_layout(wws, wbs, tile)):
        nb = len(W["bcnt"])
        nvec = len(W["val"])
        vals = W["val"] if nvec else np.zeros((1, tile))
        L.append(
            f"static const mv m_wv{li}[{len(vals)}] = {{\n  "
            + ",\n  ".join("{" + ", ".join(_num(v, real) for v in r) + "}" for r in vals)
            + "};"
        )
        idx = W["idx"] if len(W["idx"]) else np.zeros((1, tile), np.uint64)
        L.append(
            f"static const mi m_wi{li}[{len(idx)}] = {{\n  "
            + ",\n  ".join("{" + ", ".join(f"{int(v)}" for v in r) + "}" for r in idx)
            + "};"
        )
        L.append(
            f"static const mv m_wb{li}[{nb}] = {{\n  "
            + ",\n  ".join(
                "{" + ", ".join(_num(v, real) for v in r) + "}" for r in W["bias"].reshape(nb, tile)
            )
            + "};"
        )
        act = li < nl - 1  # hidden layers: the activation m_tanh (atan for arctan networks); last: linear
        if len(W["val"]) <= smax:
            L += _window_straight(li, W, nb, spb, act)
        else:
            L += _window_loop(li, W, nb, spb, act)
    # AVX2: straight-line SELL-C (C = one 32-byte vector) when every layer is short enough
    sell_vl = 32 // (8 if real == "double" else 4)
    sell = sell_layout(ws, bs, sell_vl)
    if all(len(S["val"]) <= smax for S in sell):
        L += ["#elif MOTH_VEC && MOTH_VB == 32",
              "/* SELL-C straight-line (AVX2): each hidden layer's neurons sorted by their number of",
              "   nonzeros (the next layer's inputs follow), in groups of one vector; step k of a group",
              "   gives each lane its k-th nonzero: the inputs at known offsets gathered into one vector",
              "   (no index loads) and one FMA with the step's weight vector */"]
        for li, S in enumerate(sell):
            L += _sell_straight(li, S, sell_vl, real, li < nl - 1)
    L += ["#else /* CSR over the nonzeros */"]
    for li, (w, b) in enumerate(zip(ws, bs, strict=True)):
        wt = w.T
        r, c = np.nonzero(wt)
        rp = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=wt.shape[0]))])
        L.append(f"static const int m_rp{li}[{len(rp)}] = {{\n  {_ints(rp)}}};")
        L.append(f"static const int m_ci{li}[{max(1, len(c))}] = {{\n  {_ints(c) if len(c) else '0'}}};")
        L.append(f"static const m_real m_v{li}[{max(1, len(c))}] = {{\n  {_arr(wt[r, c], real)}}};")
        L.append(f"static const m_real m_b{li}[{len(b)}] = {{\n  {_arr(b, real)}}};")
        L += [
            f"static void m_layer{li}(const m_real *h, m_real *g) {{",
            "  int i, p, e;",
            f"  for (i = 0; i < {wt.shape[0]}; ++i) {{",
            f"    m_real a0 = m_b{li}[i], a1 = 0, a2 = 0, a3 = 0;",
            f"    p = m_rp{li}[i]; e = m_rp{li}[i + 1];",
            "    for (; p + 4 <= e; p += 4) {",
            f"      a0 += m_v{li}[p] * h[m_ci{li}[p]]; a1 += m_v{li}[p + 1] * h[m_ci{li}[p + 1]];",
            f"      a2 += m_v{li}[p + 2] * h[m_ci{li}[p + 2]]; a3 += m_v{li}[p + 3] * h[m_ci{li}[p + 3]];",
            "    }",
            f"    for (; p < e; ++p) a0 += m_v{li}[p] * h[m_ci{li}[p]];",
            "    g[i] = (a0 + a1) + (a2 + a3);",
            "  }",
        ]
        if li < nl - 1:
            L.append(f"  m_act(g, {wt.shape[0]});")
        L.append("}")
    L += ["#endif"]
    L += [
        "",
        f"int {name}(const double in[{d_in}], double out[{d_out}]) {{",
        "#if MOTH_VEC",
        f"  mv buf0[{maxp} / MOTH_TILE], buf1[{maxp} / MOTH_TILE];",
        "  m_real *h = (m_real *)buf0, *g = (m_real *)buf1;",
        "#else",
        f"  m_real buf0[{maxp}], buf1[{maxp}];",
        "  m_real *h = buf0, *g = buf1;",
        "#endif",
        "  int k, j;",
        f"  for (k = 0; k < {d_in}; ++k) {{",
        "    if (!(in[k] - in[k] == 0.0)) { /* NaN or infinite */",
        f"      for (j = 0; j < {d_out}; ++j) out[j] = (double)NAN;",
        "      return 1 + k;",
        "    }",
        "  }",
        f"  for (k = 0; k < {d_in}; ++k) h[k] = (m_real)(in[k] * m_xs[k] + m_xs[{d_in} + k]);",
        f"  for (k = {d_in}; k < {padin}; ++k) h[k] = 0;",
    ]
    for li in range(nl):
        L.append(f"  m_layer{li}(h, g); {{ m_real *t = h; h = g; g = t; }}")
    L += [
        f"  for (k = 0; k < {d_out}; ++k) out[k] = (double)h[k] * m_ys[k] + m_ys[{d_out} + k];",
        "  return 0;",
        "}",
        "",
    ]
    return "\n".join(L)


# A layer with more steps than this is a loop over its (block, window) pairs; fewer: straight-line
# code.  Measured on the paper network (Ice Lake, -O3 -march=native, per query): 93 % pruned
# (layers of at most ~700 steps) straight-line 1.44 / 3.10 us (float / double) against the loop's
# 2.42 / 4.71 (a loop over pairs of 1-5 steps mispredicts its exits); 50 % pruned (layers of
# thousands of steps) straight-line 46.6 / 115 us against 9.9 / 52.8: the code no longer fits the
# instruction caches.
STRAIGHT_LINE_MAX_STEPS = 4096


def _window_straight(li: int, W: dict, nb: int, spb: int, act: bool) -> list[str]:
    """One layer of the windowed kernel as straight-line code (the steps, windows and accumulators
    are known here: the kernel has no loop of its own).  The weight and index pointers are opaque
    to the compiler (``M_OPAQUE``) and moved on every ``_REBASE`` vectors, so that each load has a
    one-byte (vector-scaled) displacement from a register.  A block's activation is written halfway
    through the next block's steps (its tanh then runs beside independent work: float 1.04 -> 1.00 us,
    double 2.69 -> 2.53 us for the 93 % paper network, measured)."""
    L = [
        f"static void m_layer{li}(const m_real *hr, m_real *gr) {{",
        "  const mv *h = (const mv *)hr;",
        "  mv *g = (mv *)gr;",
        f"  const mv *w = m_wv{li};",
        f"  const mi *iv = m_wi{li};",
        "  mv a0, a1, a2, a3, xa, xb, s, s0, s1;",
        "  mi ix;",
        "  M_OPAQUE(w); M_OPAQUE(iv);",
    ]
    q = step = ivec = 0
    wbase = ibase = 0  # the vectors w and iv point at
    pending = None
    for blk in range(nb):
        L.append(f"  a0 = m_wb{li}[{blk}]; a1 = a2 = a3 = (mv){{0}};")
        k = 0  # the block's step: accumulator k % 4
        half = sum(W["pn"][q : q + W["bcnt"][blk]]) // 2
        for _ in range(W["bcnt"][blk]):
            wi, n = W["pwin"][q], W["pn"][q]
            L.append(f"  xa = h[{2 * wi}]; xb = h[{2 * wi + 1}];")
            for j in range(n):
                if pending is not None and k == half:
                    L.append(pending)
                    pending = None
                if j % spb == 0:
                    if ivec - ibase >= _REBASE:
                        L.append(f"  iv += {ivec - ibase}; M_OPAQUE(iv);")
                        ibase = ivec
                    L.append(f"  ix = iv[{ivec - ibase}];")
                    ivec += 1
                else:
                    L.append("  ix = M_SHR(ix);")
                if step - wbase >= _REBASE:
                    L.append(f"  w += {step - wbase}; M_OPAQUE(w);")
                    wbase = step
                L.append(f"  a{k % 4} += w[{step - wbase}] * M_PERM(xa, ix, xb);")
                k += 1
                step += 1
            q += 1
        if pending is not None:  # a block without steps
            L.append(pending)
        if act:  # block b's tanh is written amid block b + 1's steps
            sv = f"s{blk % 2}"
            L.append(f"  {sv} = (a0 + a1) + (a2 + a3);")
            pending = f"  g[{blk}] = m_tanh({sv});"
        else:
            L.append(f"  s = (a0 + a1) + (a2 + a3); g[{blk}] = s;")
            pending = None
    if pending is not None:
        L.append(pending)
    if nb % 2:
        L.append(f"  g[{nb}] = (mv){{0}}; /* the next layer's last window reads two vectors */")
    return L + ["  (void)w; (void)iv; (void)xa; (void)xb; (void)ix; (void)s; (void)s0; (void)s1;", "}"]


def _sell_straight(li: int, S: dict, vl: int, real: str, act: bool) -> list[str]:
    """One layer of the AVX2 SELL-C kernel as straight-line code (``sell_layout`` with C = vl):
    per group of vl output neurons, its steps as gathers from known offsets and FMAs into two
    accumulators, then the activation (hidden layers)."""
    ng = len(S["glen"])
    steps = len(S["val"])
    vals = S["val"] if steps else np.zeros((1, vl))
    L = [
        f"static const mv m_sv{li}[{len(vals)}] = {{\n  "
        + ",\n  ".join("{" + ", ".join(_num(v, real) for v in r) + "}" for r in vals)
        + "};",
        f"static const mv m_sb{li}[{ng}] = {{\n  "
        + ",\n  ".join("{" + ", ".join(_num(v, real) for v in r) + "}"
                        for r in np.asarray(S["bias"]).reshape(ng, vl))
        + "};",
        f"static void m_layer{li}(const m_real *h, m_real *gr) {{",
        "  mv *g = (mv *)gr;",
        "  mv a0, a1;",
    ]
    k = 0
    for grp, n in enumerate(S["glen"]):
        L.append(f"  a0 = m_sb{li}[{grp}]; a1 = (mv){{0}};")
        for j in range(n):
            lanes = ", ".join(f"h[{int(i)}]" for i in S["idx"][k])
            L.append(f"  a{j % 2} += m_sv{li}[{k}] * (mv){{{lanes}}};")
            k += 1
        L.append(f"  g[{grp}] = {'m_tanh(a0 + a1)' if act else 'a0 + a1'};")
    return L + ["}"]


# straight-line layers move their weight and index pointers on every this many vectors: AVX-512's
# compressed displacement reaches 127 vectors from the base
_REBASE = 127


def _window_loop(li: int, W: dict, nb: int, spb: int, act: bool) -> list[str]:
    """One layer of the windowed kernel as a loop over its (block, window) pairs."""
    npairs = len(W["pn"])
    L = [
        f"static const int m_wc{li}[{nb}] = {{\n  {_ints(W['bcnt'])}}};",
        f"static const int m_ww{li}[{max(1, npairs)}] = {{\n  {_ints(W['pwin']) if npairs else '0'}}};",
        f"static const int m_wn{li}[{max(1, npairs)}] = {{\n  {_ints(W['pn']) if npairs else '0'}}};",
        f"static void m_layer{li}(const m_real *hr, m_real *gr) {{",
        "  const mv *h = (const mv *)hr;",
        "  mv *g = (mv *)gr;",
        f"  const mv *w = m_wv{li};",
        f"  const mi *iv = m_wi{li};",
        "  int b, p, q = 0, n, k;",
        f"  for (b = 0; b < {nb}; ++b) {{",
        f"    mv a0 = m_wb{li}[b], a1 = {{0}}, a2 = {{0}}, a3 = {{0}}, s;",
        f"    for (p = 0; p < m_wc{li}[b]; ++p, ++q) {{",
        f"      const mv xa = h[2 * m_ww{li}[q]], xb = h[2 * m_ww{li}[q] + 1];",
        f"      for (n = m_wn{li}[q]; n >= {spb}; n -= {spb}, w += {spb}) {{",
        "        mi ix = *iv++;",
        f"        for (k = 0; k < {spb}; k += 4) {{",
        "          a0 += w[k] * M_PERM(xa, ix, xb); ix = M_SHR(ix);",
        "          a1 += w[k + 1] * M_PERM(xa, ix, xb); ix = M_SHR(ix);",
        "          a2 += w[k + 2] * M_PERM(xa, ix, xb); ix = M_SHR(ix);",
        "          a3 += w[k + 3] * M_PERM(xa, ix, xb); ix = M_SHR(ix);",
        "        }",
        "      }",
        "      if (n) { /* the last steps, rotating through the accumulators */",
        "        mi ix = *iv++;",
        "        for (k = 0; k < n; ++k) {",
        "          mv t = a0 + w[k] * M_PERM(xa, ix, xb);",
        "          ix = M_SHR(ix);",
        "          a0 = a1; a1 = a2; a2 = a3; a3 = t;",
        "        }",
        "        w += n;",
        "      }",
        "    }",
        "    s = (a0 + a1) + (a2 + a3);",
        f"    g[b] = {'m_tanh(s)' if act else 's'};",
        "  }",
    ]
    if nb % 2:
        L.append(f"  g[{nb}] = (mv){{0}}; /* the next layer's last window reads two vectors */")
    return L + ["}"]


def _ints(v, per_line: int = 16) -> str:
    v = [str(int(a)) for a in np.ravel(v)]
    return ",\n  ".join(", ".join(v[i : i + per_line]) for i in range(0, len(v), per_line))
