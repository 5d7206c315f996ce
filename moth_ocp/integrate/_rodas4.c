/* Per-trajectory adaptive Rodas4 (Hairer & Wanner, Solving ODEs II, Sec. IV.7: stiffly accurate,
 * L-stable Rosenbrock method of order 4 with an embedded order-3 error estimate), for the moth
 * model.  The right-hand side and its Jacobian are generated from the CasADi graph (see
 * _codegen.py) and prepended to this file as moth_f and moth_fj, each with a moth_*_pre that
 * computes once per step what depends on the controls alone (MOTH_*_NPRE vectors).
 *
 * LANES trajectories advance side by side: every state component, Jacobian entry and LU factor
 * is one GCC vector ``vd`` of LANES doubles (8: a zmm register on AVX-512; 4: a ymm register
 * otherwise), so each operation below is one SIMD instruction; each lane has its own time, step
 * size and error control, and a lane that finishes is refilled with the next trajectory.  No
 * arithmetic mixes lanes, so each trajectory's result is bit-identical whatever the batch, lane or
 * thread it ran in (on one build: another CPU may contract other products into FMAs).
 *
 * W = I/(h gamma) - J is solved through its structure: with positions p and velocities v,
 * J = [[0, I], [Ap, Av]], so W k = r reduces to the 4x4 system
 *   (fac^2 I - fac Av - Ap) kv = fac rv + Ap rp,   kp = (rp + kv) / fac,   fac = 1/(h gamma),
 * factorised once per step (no pivoting: the matrix is dominated by fac^2 I and the
 * positive damping/stiffness terms; a tiny or non-finite pivot rejects the step).
 */
#include <math.h>
#include <string.h>

#define NX 8
#define NU 3

static const double GAM = 0.25;
static const double A21 = 1.544;
static const double A31 = 0.9466785280815826, A32 = 0.2557011698983284;
static const double A41 = 3.314825187068521, A42 = 2.896124015972201, A43 = 0.9986419139977817;
static const double A51 = 1.221224509226641, A52 = 6.019134481288629, A53 = 12.53708332932087,
                    A54 = -0.6878860361058950;
static const double C21 = -5.6688;
static const double C31 = -2.430093356833875, C32 = -0.2063599157091915;
static const double C41 = -0.1073529058151375, C42 = -9.594562251023355, C43 = -20.47028614809616;
static const double C51 = 7.496443313967647, C52 = -10.24680431464352, C53 = -33.99990352819905,
                    C54 = 11.70890893206160;
static const double C61 = 8.083246795921522, C62 = -7.981132988064893, C63 = -31.52159432874371,
                    C64 = 16.31930543123136, C65 = -6.058818238834054;

/* a > b ? a : b per lane (as the scalar code: NaN a gives b) */
static inline vd v_fmax2(vd a, vd b) {
  vl m = a > b;
  return (vd)(((vl)a & m) | ((vl)b & ~m));
}

/* status codes shared with _rosenbrock.py */
#define ST_RUNNING -1
#define ST_OK 0
#define ST_UNCERTIFIED 1

typedef struct {
  vd x[NX], u[NU];
  vd pf[MOTH_F_NPRE], pj[MOTH_FJ_NPRE]; /* the control-only parts of moth_f and moth_fj */
  vd f[NX], J[4 * NX];
  vd S[16];          /* LU factors of the 4x4 system, row-major, inverse pivots on the diagonal */
  vd k[6][NX];
  vd y[NX], r[NX];
  vd he, fac, hg, err, fct;
  vl singular;
} Work;

/* Ap[q][c] = d(accel q)/d(pos c) = J[(2c)*4 + q], Av[q][c] = J[(2c+1)*4 + q] (column-major 4x8) */
#define AP(q, c) J[(2 * (c)) * 4 + (q)]
#define AV(q, c) J[(2 * (c) + 1) * 4 + (q)]

static inline void factorise(Work *w) {
  int q, c, i;
  vd fac2 = w->fac * w->fac, tiny = 1e-12 * fac2;
  for (q = 0; q < 4; ++q)
    for (c = 0; c < 4; ++c)
      w->S[q * 4 + c] = (q == c ? fac2 : vb(0.0)) - w->fac * w->AV(q, c) - w->AP(q, c);
  w->singular = (vl){};
  for (i = 0; i < 4; ++i) {
    vd piv = w->S[i * 4 + i];
    w->singular |= ~(v_fabs(piv) > tiny); /* also true for a NaN pivot */
    w->S[i * 4 + i] = 1.0 / piv;
    for (q = i + 1; q < 4; ++q) {
      vd l = w->S[q * 4 + i] * w->S[i * 4 + i];
      w->S[q * 4 + i] = l;
      for (c = i + 1; c < 4; ++c) w->S[q * 4 + c] -= l * w->S[i * 4 + c];
    }
  }
}

/* k = W^{-1} r */
static inline void solve(const Work *w, const vd *r, vd *k) {
  vd b[4];
  int q, c;
  for (q = 0; q < 4; ++q) {
    vd s = w->fac * r[2 * q + 1];
    for (c = 0; c < 4; ++c) s += w->AP(q, c) * r[2 * c];
    b[q] = s;
  }
  for (q = 1; q < 4; ++q)
    for (c = 0; c < q; ++c) b[q] -= w->S[q * 4 + c] * b[c];
  for (q = 3; q >= 0; --q) {
    for (c = q + 1; c < 4; ++c) b[q] -= w->S[q * 4 + c] * b[c];
    b[q] *= w->S[q * 4 + q];
  }
  for (q = 0; q < 4; ++q) {
    k[2 * q + 1] = b[q];
    k[2 * q] = (r[2 * q] + b[q]) * w->hg;
  }
}

/* One Rodas4 step of size he on every lane: y = new state, err = scaled max-norm error. */
static void rodas_step(Work *w, const double *atol, double rtol) {
  int i;
  vd (*k)[NX] = w->k;
  vd cg;
  w->hg = w->he * GAM;
  w->fac = 1.0 / w->hg;
  cg = w->fac * GAM; /* c_ij / h = c_ij * fac * gamma */
  moth_f_pre(w->u, w->pf);
  moth_fj_pre(w->u, w->pj);
  moth_fj(w->x, w->pj, w->f, w->J);
  factorise(w);
  solve(w, w->f, k[0]);
#define STAGE(expr_y, expr_r, kk)                                  \
  for (i = 0; i < NX; ++i) w->y[i] = w->x[i] + (expr_y);           \
  moth_f(w->y, w->pf, w->r);                                       \
  for (i = 0; i < NX; ++i) w->r[i] += (expr_r) * cg;               \
  solve(w, w->r, k[kk]);
  STAGE(A21 * k[0][i], C21 * k[0][i], 1)
  STAGE(A31 * k[0][i] + A32 * k[1][i], C31 * k[0][i] + C32 * k[1][i], 2)
  STAGE(A41 * k[0][i] + A42 * k[1][i] + A43 * k[2][i],
        C41 * k[0][i] + C42 * k[1][i] + C43 * k[2][i], 3)
  STAGE(A51 * k[0][i] + A52 * k[1][i] + A53 * k[2][i] + A54 * k[3][i],
        C51 * k[0][i] + C52 * k[1][i] + C53 * k[2][i] + C54 * k[3][i], 4)
  STAGE(A51 * k[0][i] + A52 * k[1][i] + A53 * k[2][i] + A54 * k[3][i] + k[4][i],
        C61 * k[0][i] + C62 * k[1][i] + C63 * k[2][i] + C64 * k[3][i] + C65 * k[4][i], 5)
#undef STAGE
  /* y (the stage-6 point) + k6 is the order-4 solution; k6 is the error estimate */
  {
    vd err = vb(0.0);
    vl bad = w->singular;
    for (i = 0; i < NX; ++i) {
      vd ynew = w->y[i] + k[5][i];
      vd ax = v_fabs(w->x[i]), ay = v_fabs(ynew);
      vd sc = atol[i] + rtol * v_fmax2(ax, ay);
      vd e = v_fabs(k[5][i]) / sc;
      w->y[i] = ynew;
      err = v_fmax2(e, err);
      bad |= (e != e);
    }
    w->err = (vd)(((vl)err & ~bad) | ((vl)vb(INFINITY) & bad));
  }
}

/* Integrate trajectories [0, n): X0 (n, 8), U (n, 3), output grid tg (nt,) increasing, tg[nt-1] > 0.
 * Outputs: XS (n, nt, 8); ERRSUM/ERRMAX (n,) sum and max of accepted local error ratios;
 * NSTEPS/NREJ (n,); STATUS (n,) ST_OK or ST_UNCERTIFIED (step limit, step below hmin,
 * non-finite state).  Uncertified rows of XS are NaN.  Returns the number of uncertified rows. */
long moth_rodas4(long n, const double *X0, const double *U, int nt, const double *tg,
                 const double *atol, double rtol, double h0, double hmin, long max_steps,
                 double *XS, double *ERRSUM, double *ERRMAX, long *NSTEPS, long *NREJ, int *STATUS) {
  Work w;
  double t[LANES], h[LANES];
  long traj[LANES], nst[LANES], nrj[LANES];
  double esum[LANES], emax[LANES];
  int kout[LANES], active[LANES];
  long next = 0, nbad = 0;
  int i, j, nactive = 0;

  memset(&w, 0, sizeof w); /* lanes never loaded compute on a harmless zero state */
  for (j = 0; j < LANES; ++j) active[j] = 0;
#define LOAD(j)                                                                 \
  do {                                                                          \
    active[j] = 0;                                                              \
    while (next < n && !active[j]) {                                            \
      long tr = next++;                                                         \
      traj[j] = tr; t[j] = 0.0; h[j] = h0; nst[j] = 0; nrj[j] = 0;              \
      esum[j] = 0.0; emax[j] = 0.0; kout[j] = 0;                                \
      for (i = 0; i < NX; ++i) w.x[i][j] = X0[tr * NX + i];                     \
      for (i = 0; i < NU; ++i) w.u[i][j] = U[tr * NU + i];                      \
      while (kout[j] < nt && tg[kout[j]] <= 0.0) {                              \
        for (i = 0; i < NX; ++i) XS[(tr * nt + kout[j]) * NX + i] = w.x[i][j];  \
        kout[j]++;                                                              \
      }                                                                         \
      active[j] = 1;                                                            \
    }                                                                           \
  } while (0)
  for (j = 0; j < LANES; ++j) {
    LOAD(j);
    nactive += active[j];
  }
  while (nactive > 0) {
    int clipped[LANES];
    for (j = 0; j < LANES; ++j) {
      if (active[j]) {
        double rem = tg[kout[j]] - t[j];
        clipped[j] = h[j] >= rem;
        w.he[j] = clipped[j] ? rem : h[j];
      } else {
        w.he[j] = 1e-4; /* idle lane: computes on its last state, result unused */
        clipped[j] = 0;
      }
    }
    rodas_step(&w, atol, rtol);
    /* the step-size factor 0.9 e^(-1/4) of every lane at once (used only where e is finite, > 0) */
    w.fct = 0.9 / v_sqrt(v_sqrt(w.err));
    for (j = 0; j < LANES; ++j) {
      double e, fct;
      int accept, done = 0, bad = 0;
      if (!active[j]) continue;
      e = w.err[j];
      accept = e <= 1.0;
      nst[j]++;
      if (accept) {
        for (i = 0; i < NX; ++i) w.x[i][j] = w.y[i][j];
        esum[j] += e;
        if (e > emax[j]) emax[j] = e;
        if (clipped[j]) {
          long tr = traj[j];
          t[j] = tg[kout[j]];
          for (i = 0; i < NX; ++i) XS[(tr * nt + kout[j]) * NX + i] = w.x[i][j];
          kout[j]++;
          done = kout[j] >= nt;
        } else {
          t[j] += w.he[j];
        }
      } else {
        nrj[j]++;
      }
      /* step-size control, exponent 1/4 for the order-3 estimate */
      if (e == e && e < INFINITY) {
        fct = e > 0.0 ? w.fct[j] : 6.0; /* 0.9 e^(-1/4) */
        if (fct > (accept ? 6.0 : 1.0)) fct = accept ? 6.0 : 1.0;
        if (fct < 0.2) fct = 0.2;
      } else {
        fct = 0.2;
      }
      {
        double hn = w.he[j] * fct;
        if (accept && clipped[j] && hn < h[j]) hn = h[j];
        h[j] = hn;
      }
      if (!done && (h[j] < hmin || nst[j] >= max_steps)) bad = 1;
      if (done || bad) {
        long tr = traj[j];
        if (bad) {
          for (i = 0; i < nt * NX; ++i) XS[tr * nt * NX + i] = NAN;
          nbad++;
        }
        STATUS[tr] = bad ? ST_UNCERTIFIED : ST_OK;
        ERRSUM[tr] = esum[j];
        ERRMAX[tr] = emax[j];
        NSTEPS[tr] = nst[j];
        NREJ[tr] = nrj[j];
        LOAD(j);
        if (!active[j]) nactive--;
      }
    }
  }
#undef LOAD
  return nbad;
}
