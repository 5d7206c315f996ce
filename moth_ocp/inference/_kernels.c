/* Batched inference kernel for (compacted, pruned) MLPs: batch as the inner, contiguous dimension.
 *
 * Compiled by moth_ocp/inference/_blocked.py with -DREAL=double|float -DNV=<vectors per block>.
 * Activations are stored feature-major per block of B = NV * VL queries (VL = VBYTES / sizeof
 * REAL, VBYTES the build's vector register: 64 bytes with AVX-512, 32 with AVX/AVX2, else 16):
 * h[k * B + j] is feature k of query j.  A sparse layer walks its CSR rows (one row per output
 * neuron) and does, per nonzero, one broadcast-FMA on NV vectors held in registers; a dense
 * layer (chosen where it is faster) blocks 4 output neurons x NV vectors.  The activation is
 * applied to the accumulators before they are stored (tanh: exp-based, |error| < 1e-15 in double;
 * a rational in float, |error| < 5e-7; arctan: libm).  Query blocks are split over pthreads.
 *
 * col holds each nonzero's input feature times B (its element offset in a block's activations).
 * meta, 8 ints per layer: n_in, n_out, rowptr offset, nnz offset, bias offset, activation
 * (0 linear, 1 tanh, 2 arctan), mode (0 sparse CSR, 1 dense), dense offset (into dense[]).
 * Dense weights of a layer: (n_out, n_in) row-major.
 */
#define _POSIX_C_SOURCE 200809L
#define _ISOC11_SOURCE
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#if defined(__AVX512F__)
#include <immintrin.h>
#define VBYTES 64
#elif defined(__AVX__)
#include <immintrin.h>
#define VBYTES 32
#else
#define VBYTES 16
#endif

typedef REAL real;
/* one vector = one register of the build's widest SIMD (64 bytes with AVX-512, 32 with AVX/AVX2,
   16 otherwise): wider generic vectors are split by the compiler into register pairs, which with
   NV of them in flight spill to the stack (measured: an AVX2 build with 64-byte vectors ran the
   batched float kernel at 2.6 effective GFLOP/s per core) */
#define VL ((int)(VBYTES / sizeof(real)))
#define B (NV * VL)
#ifndef TANH_K /* vectors of one double tanh evaluation in lock step (vtanh_n, builds without
                  AVX-512), at most.  Measured, batched float64 kernel, effective GFLOP/s on two
                  cores, best of interleaved runs (six for 4 / 6 / 8, two or three for the others):
                  Zen 3, 2 / 4 / 6 / 8 / 12 / 16 side by side 21.5 / 23.2 / 25.4 / 26.2 / 21.9 / 21.2
                  (8: the Horner chains' latency hidden; more spill); Zen 1 (four then): 4 against 1
                  chain 1.5x in a microbenchmark, 8 not measured there */
#define TANH_K 8
#endif
#ifndef DEFER /* 1: the activation in a pass over the whole layer after its FMAs; 0: per row, beside
                 the next row's FMAs.  Measured: with AVX-512 (Ice Lake) the pass is faster in float
                 and double; with AVX2 (Zen 1) per row is faster in float (14.1 against 12.7
                 effective GFLOP/s per core), the pass in double with its lock-step tanh (4.2-4.5
                 against 3.2-4.4 over six interleaved pairs); the same on a Zen 3 (two cores, best
                 of five / six runs: float 70.6 against 61.8, double 26.2 against 24.7) */
#if defined(__AVX512F__)
#define DEFER 1
#else
#define DEFER REAL_IS_DOUBLE
#endif
#endif
typedef real V __attribute__((vector_size(VBYTES)));
#if REAL_IS_DOUBLE
typedef long long VI __attribute__((vector_size(VBYTES)));
#else
typedef int VI __attribute__((vector_size(VBYTES)));
#endif

static inline V splat(real a) { return a - (V){0}; }

static inline V vrecip(V d) {
#if defined(__AVX512F__)
#if REAL_IS_DOUBLE
  V r = (V)_mm512_rcp14_pd((__m512d)d);
  r = r * (2 - d * r);
  return r * (2 - d * r);
#else
  V r = (V)_mm512_rcp14_ps((__m512)d);
  return r * (2 - d * r);
#endif
#elif defined(__AVX__) && !REAL_IS_DOUBLE
  V r = (V)_mm256_rcp_ps((__m256)d); /* 12 bits; one Newton step: relative error < 2e-7 */
  return r * (2 - d * r);
#else
  return 1 / d;
#endif
}

#if !REAL_IS_DOUBLE
/* float: Eigen's rational minimax tanh (numerator degree 13, denominator 6) on [-7.99881, 7.99881];
   |error| < 4e-7 in float arithmetic */
static inline V vtanh(V x) {
#if defined(__AVX512DQ__) /* sign(x) min(|x|, c) in one vrangeps */
  x = (V)_mm512_range_ps((__m512)x, _mm512_set1_ps(7.99881172180175781f), 0x02);
#elif defined(__AVX512F__)
  x = (V)_mm512_min_ps(_mm512_max_ps((__m512)x, _mm512_set1_ps(-7.99881172180175781f)),
                       _mm512_set1_ps(7.99881172180175781f));
#elif defined(__AVX__)
  x = (V)_mm256_min_ps(_mm256_max_ps((__m256)x, _mm256_set1_ps(-7.99881172180175781f)),
                       _mm256_set1_ps(7.99881172180175781f));
#else
  const VI lo = x < (real)-7.99881172180175781f, hi = x > (real)7.99881172180175781f;
  x = (V)(((VI)x & ~(lo | hi)) | ((VI)splat(-7.99881172180175781f) & lo) | ((VI)splat(7.99881172180175781f) & hi));
#endif
  const V x2 = x * x;
  V p = splat(-2.76076847742355e-16f);
  p = p * x2 + 2.00018790482477e-13f;
  p = p * x2 + -8.60467152213735e-11f;
  p = p * x2 + 5.12229709037114e-08f;
  p = p * x2 + 1.48572235717979e-05f;
  p = p * x2 + 6.37261928875436e-04f;
  p = p * x2 + 4.89352455891786e-03f;
  p = p * x;
  V q = splat(1.19825839466702e-06f);
  q = q * x2 + 1.18534705686654e-04f;
  q = q * x2 + 2.26843463243900e-03f;
  q = q * x2 + 4.89352518554385e-03f;
  return p * vrecip(q);
}
#elif defined(__AVX512F__)
/* double, AVX-512 (19 vector operations and a division): tanh(x) = sign(x) (1 - 2 / (exp(2|x|) + 1)),
   a = min(|x|, 19.5) (one vrangepd with AVX512DQ); exp(2a) = 2^u exp(2r), u = round(32 a / ln2) / 16
   (read off t = 2a/ln2 + 1.5 * 2^48, whose last 4 mantissa bits are j = 16 u mod 16), r = a - u ln2/2,
   |r| <= ln2/64; 2^u = 2^(j/16) 2^floor(u): a 16-entry table in two registers (vpermt2pd) and
   vscalefpd; exp(2r) by its Taylor polynomial of degree 6 (relative error < 5e-16); one division
   (the divider runs beside the FMA unit); the sign put back by one vpternlogq.  |error| < 5e-16
   (measured on 3.6 M points in [-25, 25]: 4.2e-16) */
static inline V vtanh(V x) {
  const __m512d sgn = _mm512_castsi512_pd(_mm512_set1_epi64((long long)0x8000000000000000ULL));
  const __m512d t0 = _mm512_setr_pd(1.0, 1.0442737824274138, 1.0905077326652577, 1.1387886347566916,
                                    1.1892071150027210, 1.2418578120734840, 1.2968395546510096,
                                    1.3542555469368927);
  const __m512d t1 = _mm512_setr_pd(1.4142135623730951, 1.4768261459394993, 1.5422108254079407,
                                    1.6104903319492543, 1.6817928305074290, 1.7562521603732995,
                                    1.8340080864093424, 1.9152065613971474);
  const __m512d magic = _mm512_set1_pd(422212465065984.0); /* 1.5 * 2^48: t - magic in 1/16 steps */
  const __m512d xv = (__m512d)x;
#if defined(__AVX512DQ__)
  __m512d a = _mm512_range_pd(xv, _mm512_set1_pd(19.5), 0x0a); /* min(|x|, 19.5), sign cleared */
#else
  __m512d a = _mm512_min_pd((__m512d)((VI)x & ~(VI)sgn), _mm512_set1_pd(19.5)); /* AVX512F only */
#endif
  /* u = k / 16 = round(2 a / ln2 * 16) / 16; its low 4 mantissa bits in t are j = k mod 16 */
  __m512d t = _mm512_fmadd_pd(a, _mm512_set1_pd(2.8853900817779268), magic); /* 2 / ln2 */
  __m512d u = _mm512_sub_pd(t, magic);
  __m512d r = _mm512_fnmadd_pd(u, _mm512_set1_pd(0.6931471803691238 / 2), a);
  r = _mm512_fnmadd_pd(u, _mm512_set1_pd(1.9082149292705877e-10 / 2), r);
  /* exp(2r) = sum (2r)^i / i! */
  __m512d p = _mm512_set1_pd(64.0 / 720.0);
  p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(32.0 / 120.0));
  p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(16.0 / 24.0));
  p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(8.0 / 6.0));
  p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(2.0));
  p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(2.0));
  p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(1.0));
  const __m512i j = _mm512_and_si512(_mm512_castpd_si512(t), _mm512_set1_epi64(15));
  const __m512d tj = _mm512_scalef_pd(_mm512_permutex2var_pd(t0, j, t1), u); /* 2^(j/16) 2^floor(u) */
  const __m512d d = _mm512_fmadd_pd(p, tj, _mm512_set1_pd(1.0));
  const __m512d two = _mm512_set1_pd(2.0);
  const __m512d th = _mm512_sub_pd(_mm512_set1_pd(1.0), _mm512_div_pd(two, d));
  /* th | (x & sign) */
  return (V)_mm512_castsi512_pd(_mm512_ternarylogic_epi64(_mm512_castpd_si512(th), _mm512_castpd_si512(xv),
                                                          _mm512_castpd_si512(sgn), 0xf8));
}
#else
/* tanh(x) = sign(x) (1 - 2 / (exp(2|x|) + 1)); exp(y) = 2^n p(r), |r| <= ln2/2.  vtanh_n: n <= TANH_K
   vectors in lock step (n is a constant at every call: the loops unroll and the n chains of the
   degree-12 Horner polynomial, latency-bound one at a time, interleave; on a Zen 1, four side by
   side: 1.5x faster in a microbenchmark, the batched float64 kernel 3.4-4.0 -> 4.4 effective
   GFLOP/s per core; on a Zen 3, eight: 23.2 -> 26.2 GFLOP/s on two cores against four) */
static inline __attribute__((always_inline)) void vtanh_n(V *o, const V *a, const int n) {
  static const real c[13] = {1.0 / 479001600.0, 1.0 / 39916800.0, 1.0 / 3628800.0, 1.0 / 362880.0,
                             1.0 / 40320.0, 1.0 / 5040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0,
                             1.0 / 6.0, 0.5, 1.0, 1.0};
  const real clampv = 19.5, magic = 6755399441055744.0; /* 1.5 * 2^52 */
  const VI sgn = (VI){0} + (long long)0x8000000000000000ULL;
  VI xs[TANH_K];
  V t[TANH_K], r[TANH_K], p[TANH_K];
  int k, i;
  for (k = 0; k < n; ++k) {
    xs[k] = (VI)a[k] & sgn;
    V ax = (V)((VI)a[k] ^ xs[k]);
    const VI lt = ax < clampv;
    ax = (V)(((VI)ax & lt) | ((VI)splat(clampv) & ~lt));
    const V y = ax + ax;
    t[k] = y * (real)1.4426950408889634 + magic;
    const V nf = t[k] - magic;
    r[k] = y - nf * (real)0.6931471803691238 - nf * (real)1.9082149292705877e-10;
    p[k] = splat(c[0]);
  }
  for (i = 1; i < 13; ++i)
    for (k = 0; k < n; ++k) p[k] = p[k] * r[k] + c[i];
  for (k = 0; k < n; ++k) {
    /* 2^n from t's bits: t = magic + n exactly, so (bits(t) + 1023) << 52 = (n + 1023) << 52 (the
       shift drops magic's bits; no double-to-int64 conversion, which AVX2 lacks) */
    const V e = p[k] * (V)(((VI)t[k] + 1023) << 52);
    const V th = 1 - 2 * vrecip(e + 1);
    o[k] = (V)((VI)th | xs[k]);
  }
}

static inline __attribute__((always_inline)) V vtanh(V x) {
  V o;
  vtanh_n(&o, &x, 1);
  return o;
}
#endif

static inline V vact(V a, int act) {
  if (act == 1) return vtanh(a);
  if (act == 2) {
    for (int j = 0; j < VL; ++j) a[j] = atan(a[j]);
  }
  return a;
}

static inline void store_act(real *restrict g, V *a, int act) {
  V *o = (V *)g;
  if (act == 1) {
#if REAL_IS_DOUBLE && !defined(__AVX512F__) /* the row's vectors in lock step */
    for (int q = 0; q < NV; q += TANH_K) vtanh_n(o + q, a + q, NV - q < TANH_K ? NV - q : TANH_K);
#else /* float: lock step measured slower on a Zen 1 (10.6 against 12.1 GFLOP/s, 4 chains; 10.2 with 2) */
    for (int q = 0; q < NV; ++q) o[q] = vtanh(a[q]);
#endif
  } else if (act == 2) {
    for (int q = 0; q < NV; ++q) o[q] = vact(a[q], 2);
  } else {
    for (int q = 0; q < NV; ++q) o[q] = a[q];
  }
}

static void sparse_layer(const real *restrict h, real *restrict g, int no, int act,
                         const int *restrict rp, const int *restrict ci, const real *restrict v,
                         const real *restrict bb) {
  for (int i = 0; i < no; ++i) {
    V a[NV], c[NV];
    for (int q = 0; q < NV; ++q) { a[q] = splat(bb[i]); c[q] = splat(0); }
    int p = rp[i];
    const int e = rp[i + 1];
    for (; p + 2 <= e; p += 2) {
      const V w0 = splat(v[p]), w1 = splat(v[p + 1]);
      const V *h0 = (const V *)(h + ci[p]);
      const V *h1 = (const V *)(h + ci[p + 1]);
      for (int q = 0; q < NV; ++q) { a[q] += w0 * h0[q]; c[q] += w1 * h1[q]; }
    }
    if (p < e) {
      const V w0 = splat(v[p]);
      const V *h0 = (const V *)(h + ci[p]);
      for (int q = 0; q < NV; ++q) a[q] += w0 * h0[q];
    }
    for (int q = 0; q < NV; ++q) a[q] += c[q];
    store_act(g + (long)i * B, a, act == 1 && DEFER ? 0 : act);
  }
  if (act == 1 && DEFER) {
    V *o = (V *)g;
    long q = 0;
#if REAL_IS_DOUBLE && !defined(__AVX512F__)
    for (; q + TANH_K <= (long)no * NV; q += TANH_K) vtanh_n(o + q, o + q, TANH_K);
#endif
    for (; q < (long)no * NV; ++q) o[q] = vtanh(o[q]);
  }
}

#define RB 4
static void dense_layer(const real *restrict h, real *restrict g, int ni, int no, int act,
                        const real *restrict W, const real *restrict bb) {
  int i = 0;
  for (; i + RB <= no; i += RB) {
    V a[RB][NV];
    for (int r = 0; r < RB; ++r)
      for (int q = 0; q < NV; ++q) a[r][q] = splat(bb[i + r]);
    const real *w0 = W + (long)i * ni;
    for (int k = 0; k < ni; ++k) {
      const V *hk = (const V *)(h + (long)k * B);
      for (int r = 0; r < RB; ++r) {
        const V w = splat(w0[(long)r * ni + k]);
        for (int q = 0; q < NV; ++q) a[r][q] += w * hk[q];
      }
    }
    for (int r = 0; r < RB; ++r) store_act(g + (long)(i + r) * B, a[r], act);
  }
  for (; i < no; ++i) {
    V a[NV];
    for (int q = 0; q < NV; ++q) a[q] = splat(bb[i]);
    const real *wi = W + (long)i * ni;
    for (int k = 0; k < ni; ++k) {
      const V w = splat(wi[k]);
      const V *hk = (const V *)(h + (long)k * B);
      for (int q = 0; q < NV; ++q) a[q] += w * hk[q];
    }
    store_act(g + (long)i * B, a, act);
  }
}

typedef struct {
  int nl, maxw;
  const int *meta, *rowptr, *col;
  const real *val, *bias, *dense, *xs, *ys;
} Net;

static void layer(const Net *nt, int l, const real *h, real *g) {
  const int *mt = nt->meta + 8 * l;
  if (mt[6] == 1)
    dense_layer(h, g, mt[0], mt[1], mt[5], nt->dense + mt[7], nt->bias + mt[4]);
  else
    sparse_layer(h, g, mt[1], mt[5], nt->rowptr + mt[2], nt->col + mt[3], nt->val + mt[3],
                 nt->bias + mt[4]);
}

static void run_blocks(const Net *nt, long b0, long b1, long n, const real *x, real *y, real *work) {
  int d_in = nt->meta[0], d_out = nt->meta[8 * (nt->nl - 1) + 1];
  real *h0 = work, *h1 = work + (long)nt->maxw * B;
  for (long b = b0; b < b1; b += B) {
    int m = (n - b) < B ? (int)(n - b) : B;
    real *h = h0, *g = h1;
    for (int k = 0; k < d_in; ++k) {
      const real a = nt->xs[k], c = nt->xs[d_in + k];
      for (int j = 0; j < m; ++j) h[k * B + j] = x[(b + j) * d_in + k] * a + c;
      for (int j = m; j < B; ++j) h[k * B + j] = 0;
    }
    for (int l = 0; l < nt->nl; ++l) {
      layer(nt, l, h, g);
      real *t = h; h = g; g = t;
    }
    for (int j = 0; j < m; ++j)
      for (int k = 0; k < d_out; ++k) y[(b + j) * d_out + k] = h[k * B + j] * nt->ys[k] + nt->ys[d_out + k];
  }
}

typedef struct {
  const Net *nt;
  long b0, b1, n;
  const real *x;
  real *y;
  int rc;
} Job;

static void *worker(void *arg) {
  Job *jb = (Job *)arg;
  real *work = aligned_alloc(64, sizeof(real) * 2 * (size_t)jb->nt->maxw * B);
  if (!work) { jb->rc = -1; return NULL; }
  run_blocks(jb->nt, jb->b0, jb->b1, jb->n, jb->x, jb->y, work);
  free(work);
  jb->rc = 0;
  return NULL;
}

int blk_lanes(void) { return B; }

/* bytes per vector of this build (the SELL kernel's group width is VBYTES / sizeof(real)) */
int blk_vbytes(void) { return VBYTES; }

/* n queries x (n, d_in) row-major -> y (n, d_out); nthreads >= 1.  Returns 0, or -1 (memory). */
int blk_forward(long n, const real *x, real *y, int nl, const int *meta, const int *rowptr, const int *col,
                const real *val, const real *bias, const real *dense, const real *xs, const real *ys,
                int maxw, int nthreads) {
  Net nt = {nl, maxw, meta, rowptr, col, val, bias, dense, xs, ys};
  long nb = (n + B - 1) / B;
  if (nthreads < 1) nthreads = 1;
  if (nthreads > nb) nthreads = (int)(nb > 0 ? nb : 1);
  if (nthreads > 64) nthreads = 64;
  Job jobs[64];
  pthread_t th[64];
  for (int t = 0; t < nthreads; ++t) {
    jobs[t] = (Job){&nt, (nb * t / nthreads) * B, (nb * (t + 1) / nthreads) * B, n, x, y, 0};
    if (jobs[t].b1 > n) jobs[t].b1 = n;
  }
  int started[64] = {0};
  for (int t = 1; t < nthreads; ++t) started[t] = pthread_create(&th[t], NULL, worker, &jobs[t]) == 0;
  worker(&jobs[0]);
  int rc = jobs[0].rc;
  for (int t = 1; t < nthreads; ++t) {
    if (started[t]) pthread_join(th[t], NULL);
    else worker(&jobs[t]);
    rc |= jobs[t].rc;
  }
  return rc;
}

/* seconds per call of layer l on one block (reps calls), for choosing sparse or dense */
double blk_time_layer(int l, int mode, int reps, int nl, const int *meta, const int *rowptr, const int *col,
                      const real *val, const real *bias, const real *dense, int maxw) {
  int mt[8 * 64];
  if (nl > 64 || l < 0 || l >= nl) return -1;
  memcpy(mt, meta, sizeof(int) * 8 * (size_t)nl);
  mt[8 * l + 6] = mode;
  Net nt = {nl, maxw, mt, rowptr, col, val, bias, dense, NULL, NULL};
  real *work = aligned_alloc(64, sizeof(real) * 2 * (size_t)maxw * B);
  if (!work) return -1;
  for (long q = 0; q < 2L * maxw * B; ++q) work[q] = (real)((q * 7919 % 1000) / 1000.0 - 0.5);
  struct timespec t0, t1;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (int r = 0; r < reps; ++r) layer(&nt, l, work, work + (long)maxw * B);
  clock_gettime(CLOCK_MONOTONIC, &t1);
  free(work);
  return ((t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec)) / reps;
}

/* ---------------------------------------------------------------- single query: one C call
   SELL-C-sigma: the output neurons of a layer, sorted by their number of nonzeros (the packing
   renumbers each hidden layer, the next layer's column indices follow), in groups of C = VL
   neurons held in one vector; a group's nonzeros are padded to its longest row and stored
   column-wise (VL indices, VL weights per step): one gather of the inputs and one FMA per step.
   smeta, 5 ints per layer: n_in, n_out, groups, group offset (into glen/goff), activation.
   goff: a group's first step (steps x VL entries in sidx/sval); bias: groups x VL per layer. */
typedef struct {
  int nl, wpad;
  const int *smeta, *glen, *goff, *sidx;
  const V *sval, *bias;
  const double *xs, *ys;
  V *buf;
} One;

void *one_make(int nl, const int *smeta, const int *glen, const int *goff, const int *sidx, const real *sval,
               const real *bias, const double *xs, const double *ys, int maxw) {
  One *o = malloc(sizeof(One));
  if (!o) return NULL;
  int wpad = (maxw + VL - 1) / VL;
  V *buf = aligned_alloc(64, sizeof(V) * 2 * (size_t)wpad);
  if (!buf) { free(o); return NULL; }
  memset(buf, 0, sizeof(V) * 2 * (size_t)wpad);
  *o = (One){nl, wpad, smeta, glen, goff, sidx, (const V *)sval, (const V *)bias, xs, ys, buf};
  return o;
}

void one_free(void *p) {
  One *o = p;
  if (o) { free(o->buf); free(o); }
}

static inline V gather(const real *h, const int *ix) {
#if defined(__AVX512F__) && REAL_IS_DOUBLE
  return (V)_mm512_i32gather_pd(_mm256_loadu_si256((const __m256i *)ix), h, 8);
#elif defined(__AVX512F__)
  return (V)_mm512_i32gather_ps(_mm512_loadu_si512((const void *)ix), h, 4);
#else
  V r;
  for (int c = 0; c < VL; ++c) r[c] = h[ix[c]];
  return r;
#endif
}

/* x (d_in) physical -> y (d_out); returns 0, or 1 + index of the first non-finite input */
static int one_run(const One *o, const double *x, double *y, V *hv, V *gv);

/* thread-safe: the activations live on the stack (the heap for very wide layers) */
int one_forward(void *p, const double *x, double *y) {
  const One *o = p;
  if (o->wpad <= 1024) {
    V buf[2 * 1024 > 2 * o->wpad ? 2 * o->wpad : 2 * 1024];
    return one_run(o, x, y, buf, buf + o->wpad);
  }
  V *buf = aligned_alloc(64, sizeof(V) * 2 * (size_t)o->wpad);
  if (!buf) return -1;
  int rc = one_run(o, x, y, buf, buf + o->wpad);
  free(buf);
  return rc;
}

static int one_run(const One *o, const double *x, double *y, V *hv, V *gv) {
  int d_in = o->smeta[0], d_out = o->smeta[5 * (o->nl - 1) + 1];
  real *h = (real *)hv;
  const V *bias = o->bias;
  for (int k = 0; k < d_in; ++k) {
    if (!(x[k] - x[k] == 0.0)) return 1 + k;
    h[k] = (real)(x[k] * o->xs[k] + o->xs[d_in + k]);
  }
  for (int l = 0; l < o->nl; ++l) {
    const int *mt = o->smeta + 5 * l;
    const int ng = mt[2], act = mt[4];
    const int *gl = o->glen + mt[3], *go = o->goff + mt[3];
    h = (real *)hv;
    for (int g = 0; g < ng; ++g) {
      V a0 = bias[g], a1 = splat(0);
      const int *ix = o->sidx + (long)go[g] * VL;
      const V *vv = o->sval + go[g];
      const int n = gl[g];
      int j = 0;
      for (; j + 2 <= n; j += 2) {
        a0 += vv[j] * gather(h, ix + (long)j * VL);
        a1 += vv[j + 1] * gather(h, ix + (long)(j + 1) * VL);
      }
      if (j < n) a0 += vv[j] * gather(h, ix + (long)j * VL);
      a0 += a1;
      gv[g] = act == 1 ? vtanh(a0) : act == 2 ? vact(a0, 2) : a0;
    }
    bias += ng;
    V *tv = hv; hv = gv; gv = tv;
  }
  h = (real *)hv;
  for (int k = 0; k < d_out; ++k) y[k] = (double)h[k] * o->ys[k] + o->ys[d_out + k];
  return 0;
}

/* n single queries in a row (the single-query latency measured inside C) */
int one_serial(void *p, long n, const double *x, double *y) {
  const One *o = p;
  int d_in = o->smeta[0], d_out = o->smeta[5 * (o->nl - 1) + 1];
  for (long r = 0; r < n; ++r) {
    int rc = one_forward(p, x + r * d_in, y + r * d_out);
    if (rc) return rc;
  }
  return 0;
}

/* ---------------------------------------------------------------- single query: windowed permutes
   AVX-512 only (wp_available() says whether this build has it; the SELL kernel above is the
   fallback).  The gathers of the SELL kernel cost about 20 cycles per vector on the CPUs with
   the Gather Data Sampling microcode (Ice Lake ...); this kernel needs none.  A layer's output
   neurons are taken in blocks of VL (one vector of accumulators), its inputs in windows of 2 VL
   values (two vectors, loaded once per block and window).  For a block and a window with
   nonzeros, step k hands each output lane its k-th nonzero in the window (weight 0 where it has
   fewer) by a two-register permute of the window (vpermt2ps / vpermt2pd) and one FMA.  The permute
   indices are packed one byte per step: a lane of an index vector holds SPB = sizeof(real) steps
   (the permutes read only the low 5 (float) / 4 (double) bits; the vector is shifted right by 8
   bits between steps).
   wmeta, 3 ints per layer: n_in, n_out, activation.  bcnt: pairs (window, steps) per block, all
   layers in order; pwin, pn: window and steps per pair; wval: steps x VL weights; widx: per pair
   ceil(steps / SPB) index vectors; bias: blocks x VL per layer.  The activations live on the stack
   (at most 2 (maxb + 1) vectors). */
#if REAL_IS_DOUBLE
#define SPB 8
#else
#define SPB 4
#endif

typedef struct {
  int nl, maxb;
  const int *wmeta, *bcnt, *pwin, *pn;
  const V *wval, *bias;
  const VI *widx;
  const double *xs, *ys;
} Wp;

int wp_available(void) {
#if defined(__AVX512F__)
  return 1;
#else
  return 0;
#endif
}

void *wp_make(int nl, const int *wmeta, const int *bcnt, const int *pwin, const int *pn, const real *wval,
              const void *widx, const real *bias, const double *xs, const double *ys, int maxb) {
  if (!wp_available()) return NULL;
  Wp *o = malloc(sizeof(Wp));
  if (!o) return NULL;
  *o = (Wp){nl, maxb, wmeta, bcnt, pwin, pn, (const V *)wval, (const V *)bias, (const VI *)widx, xs, ys};
  return o;
}

void wp_free(void *p) { free(p); }

#if defined(__AVX512F__)
#if REAL_IS_DOUBLE
static inline V wperm(V a, VI i, V b) {
  return (V)_mm512_permutex2var_pd((__m512d)a, (__m512i)i, (__m512d)b);
}
static inline VI wshr(VI i) { return (VI)_mm512_srli_epi64((__m512i)i, 8); }
#else
static inline V wperm(V a, VI i, V b) {
  return (V)_mm512_permutex2var_ps((__m512)a, (__m512i)i, (__m512)b);
}
static inline VI wshr(VI i) { return (VI)_mm512_srli_epi32((__m512i)i, 8); }
#endif

static int wp_run(const Wp *o, const double *x, double *y, V *hv, V *gv) {
  const int d_in = o->wmeta[0], d_out = o->wmeta[3 * (o->nl - 1) + 1];
  real *h = (real *)hv;
  for (int k = 0; k < d_in; ++k) {
    if (!(x[k] - x[k] == 0.0)) return 1 + k;
    h[k] = (real)(x[k] * o->xs[k] + o->xs[d_in + k]);
  }
  for (int k = d_in; k < 2 * VL * ((d_in + 2 * VL - 1) / (2 * VL)); ++k) h[k] = 0;
  const V *w = o->wval, *bias = o->bias;
  const VI *iv = o->widx;
  const int *bc = o->bcnt, *pw = o->pwin, *pn = o->pn;
  for (int l = 0; l < o->nl; ++l) {
    const int nb = (o->wmeta[3 * l + 1] + VL - 1) / VL, act = o->wmeta[3 * l + 2];
    for (int b = 0; b < nb; ++b) {
      V a0 = bias[b], a1 = splat(0), a2 = splat(0), a3 = splat(0);
      for (int p = *bc++; p > 0; --p) {
        const V xa = hv[2 * *pw], xb = hv[2 * *pw + 1];
        ++pw;
        int n = *pn++;
        for (; n >= SPB; n -= SPB, w += SPB) {
          VI ix = *iv++;
          for (int k = 0; k < SPB; k += 4) {
            a0 += w[k] * wperm(xa, ix, xb); ix = wshr(ix);
            a1 += w[k + 1] * wperm(xa, ix, xb); ix = wshr(ix);
            a2 += w[k + 2] * wperm(xa, ix, xb); ix = wshr(ix);
            a3 += w[k + 3] * wperm(xa, ix, xb); ix = wshr(ix);
          }
        }
        if (n) {  /* the pair's last steps, rotating through the accumulators */
          VI ix = *iv++;
          for (int k = 0; k < n; ++k) {
            V t = a0 + w[k] * wperm(xa, ix, xb);
            ix = wshr(ix);
            a0 = a1; a1 = a2; a2 = a3; a3 = t;
          }
          w += n;
        }
      }
      a0 = (a0 + a1) + (a2 + a3);
      gv[b] = act == 1 ? vtanh(a0) : act == 2 ? vact(a0, 2) : a0;
    }
    if (nb & 1) gv[nb] = splat(0);  /* the next layer's last window reads two vectors */
    bias += nb;
    V *tv = hv; hv = gv; gv = tv;
  }
  h = (real *)hv;
  for (int k = 0; k < d_out; ++k) y[k] = (double)h[k] * o->ys[k] + o->ys[d_out + k];
  return 0;
}
#endif

/* x (d_in) physical -> y (d_out); returns 0, 1 + index of the first non-finite input, -1 (memory)
   or -2 (no AVX-512 in this build).  Thread-safe. */
int wp_forward(void *p, const double *x, double *y) {
#if defined(__AVX512F__)
  const Wp *o = p;
  if (o->maxb <= 1023) {
    V buf[2 * 1024 > 2 * (o->maxb + 1) ? 2 * (o->maxb + 1) : 2 * 1024];
    return wp_run(o, x, y, buf, buf + o->maxb + 1);
  }
  V *buf = aligned_alloc(64, sizeof(V) * 2 * (size_t)(o->maxb + 1));
  if (!buf) return -1;
  int rc = wp_run(o, x, y, buf, buf + o->maxb + 1);
  free(buf);
  return rc;
#else
  (void)p; (void)x; (void)y;
  return -2;
#endif
}

int wp_serial(void *p, long n, const double *x, double *y) {
  const Wp *o = p;
  int d_in = o->wmeta[0], d_out = o->wmeta[3 * (o->nl - 1) + 1];
  for (long r = 0; r < n; ++r) {
    int rc = wp_forward(p, x + r * d_in, y + r * d_out);
    if (rc) return rc;
  }
  return 0;
}

/* ---------------------------------------------------------------- the windowed kernel's neuron order
   An exact reordering of the hidden neurons (a hidden layer's outputs and the next layer's inputs
   permuted alike) that lowers the steps of the windowed kernel: the sum over (block, window) of
   the block's longest row within the window.  Greedy random swaps of two neurons of one hidden
   layer, kept when the steps of the two layers they touch do not grow (ties kept: the search
   drifts along plateaus); integer arithmetic and its own generator (xorshift64), so the order is
   the same on every machine.  vl: lanes per block (windows of 2 vl).  nl layers with dims n_in,
   n_out each; masks: per layer an (n_in, n_out) row-major byte matrix (1 = nonzero), all
   concatenated (changed in place).  perm: per hidden layer (0 .. nl - 2) its n_out ints, the old
   index of the neuron now at each position (filled).  Returns the steps after, or -1 (memory). */
typedef struct {
  int n_in, n_out, nw, nb;
  unsigned char *m;   /* (n_in, n_out) */
  short *c;           /* (nw, nb * vl): nonzeros of each output within each window */
  int *k;             /* (nw, nb): the block's longest row in the window */
} WoLayer;

static int wo_kmax(const short *c, int vl) {
  int m = 0;
  for (int j = 0; j < vl; ++j) m = c[j] > m ? c[j] : m;
  return m;
}

long wp_order(int vl, int nl, const int *dims, unsigned char *masks, int *perm, long iters,
              unsigned long long seed) {
  const int win = 2 * vl;
  WoLayer *L = calloc((size_t)nl, sizeof(WoLayer));
  if (!L) return -1;
  long rc = 0;
  size_t moff = 0;
  for (int l = 0; l < nl; ++l) {
    WoLayer *a = &L[l];
    a->n_in = dims[2 * l];
    a->n_out = dims[2 * l + 1];
    a->nw = (a->n_in + win - 1) / win;
    a->nb = (a->n_out + vl - 1) / vl;
    a->m = masks + moff;
    moff += (size_t)a->n_in * a->n_out;
    a->c = calloc((size_t)a->nw * a->nb * vl, sizeof(short));
    a->k = calloc((size_t)a->nw * a->nb, sizeof(int));
    if (!a->c || !a->k) { rc = -1; goto done; }
    for (int r = 0; r < a->n_in; ++r)
      for (int o = 0; o < a->n_out; ++o) a->c[(long)(r / win) * a->nb * vl + o] += a->m[(long)r * a->n_out + o];
    for (int w = 0; w < a->nw; ++w)
      for (int b = 0; b < a->nb; ++b) a->k[w * a->nb + b] = wo_kmax(a->c + (long)w * a->nb * vl + b * vl, vl);
  }
  {
    int *pp = perm;
    for (int l = 0; l + 1 < nl; ++l) {
      for (int i = 0; i < L[l].n_out; ++i) pp[i] = i;
      pp += L[l].n_out;
    }
  }
  unsigned long long s = seed ? seed : 0x9E3779B97F4A7C15ull;
  int hidden = 0;
  for (int l = 0; l + 1 < nl; ++l) hidden += L[l].n_out;
  for (long it = 0; it < iters && hidden > 1; ++it) {
    s ^= s << 13; s ^= s >> 7; s ^= s << 17;
    long pick = (long)(s % (unsigned long long)hidden);
    int l = 0, *pl = perm;
    while (pick >= L[l].n_out) { pick -= L[l].n_out; pl += L[l].n_out; ++l; }
    WoLayer *a = &L[l], *z = &L[l + 1];
    s ^= s << 13; s ^= s >> 7; s ^= s << 17;
    int i = (int)pick, j = (int)(s % (unsigned long long)a->n_out);
    int bi = i / vl, bj = j / vl, wi = i / win, wj = j / win;
    if (i == j || (bi == bj && wi == wj)) continue;
    long before = 0, after = 0;
    /* layer l: outputs i and j swap their columns (their counts in every window) */
    for (int w = 0; w < a->nw; ++w) {
      short *cw = a->c + (long)w * a->nb * vl;
      int *kw = a->k + w * a->nb;
      before += kw[bi] + (bi != bj ? kw[bj] : 0);
      short t = cw[i]; cw[i] = cw[j]; cw[j] = t;
      after += wo_kmax(cw + bi * vl, vl) + (bi != bj ? wo_kmax(cw + bj * vl, vl) : 0);
    }
    /* layer l + 1: inputs i and j swap their rows (their windows' counts change if they differ) */
    const unsigned char *ri = z->m + (long)i * z->n_out, *rj = z->m + (long)j * z->n_out;
    if (wi != wj) {
      short *ci = z->c + (long)wi * z->nb * vl, *cj = z->c + (long)wj * z->nb * vl;
      for (int o = 0; o < z->n_out; ++o) {
        int d = rj[o] - ri[o];
        ci[o] += d;
        cj[o] -= d;
      }
      for (int b = 0; b < z->nb; ++b) {
        before += z->k[wi * z->nb + b] + z->k[wj * z->nb + b];
        after += wo_kmax(ci + b * vl, vl) + wo_kmax(cj + b * vl, vl);
      }
    }
    if (after <= before) {  /* keep: swap the masks and the order, store the new maxima */
      for (int r = 0; r < a->n_in; ++r) {
        unsigned char *row = a->m + (long)r * a->n_out, t = row[i];
        row[i] = row[j]; row[j] = t;
      }
      unsigned char *mi = z->m + (long)i * z->n_out, *mj = z->m + (long)j * z->n_out;
      for (int o = 0; o < z->n_out; ++o) { unsigned char t = mi[o]; mi[o] = mj[o]; mj[o] = t; }
      int t = pl[i]; pl[i] = pl[j]; pl[j] = t;
      for (int w = 0; w < a->nw; ++w) {
        const short *cw = a->c + (long)w * a->nb * vl;
        a->k[w * a->nb + bi] = wo_kmax(cw + bi * vl, vl);
        a->k[w * a->nb + bj] = wo_kmax(cw + bj * vl, vl);
      }
      if (wi != wj)
        for (int b = 0; b < z->nb; ++b) {
          z->k[wi * z->nb + b] = wo_kmax(z->c + (long)wi * z->nb * vl + b * vl, vl);
          z->k[wj * z->nb + b] = wo_kmax(z->c + (long)wj * z->nb * vl + b * vl, vl);
        }
    } else {  /* undo the counts */
      for (int w = 0; w < a->nw; ++w) {
        short *cw = a->c + (long)w * a->nb * vl;
        short t = cw[i]; cw[i] = cw[j]; cw[j] = t;
      }
      if (wi != wj) {
        short *ci = z->c + (long)wi * z->nb * vl, *cj = z->c + (long)wj * z->nb * vl;
        for (int o = 0; o < z->n_out; ++o) {
          int d = rj[o] - ri[o];
          ci[o] -= d;
          cj[o] += d;
        }
      }
    }
  }
  for (int l = 0; l < nl; ++l)
    for (int x = 0; x < L[l].nw * L[l].nb; ++x) rc += L[l].k[x];
done:
  for (int l = 0; l < nl; ++l) { free(L[l].c); free(L[l].k); }
  free(L);
  return rc;
}
