/* One real-time iteration after the stroke Jacobians: lifted Newton step on the Radau stages,
 * condensing of the multiple-shooting QP onto the control increments, Gauss-Newton Hessian and
 * gradient, the linearised force disk and octagon, and the dense QP solved by DAQP.
 * Layouts are CasADi's (column-major); see _rti.py (RTIController._sqp_step_c) for the maths,
 * identical to the numpy path RTIController._sqp_step_py. */
#include <math.h>
#include <string.h>
#include "daqp/api.h"

#define NX 8
#define NZ 24
#define NU 3
#define NC 12 /* 1 + NX + NU columns of the stage sensitivities */
#define HMAX 8

static const double OCT[4][2] = {{0.70710678118654752, 0.70710678118654752},
                                 {0.70710678118654752, -0.70710678118654752},
                                 {-0.70710678118654752, 0.70710678118654752},
                                 {-0.70710678118654752, -0.70710678118654752}};

/* Solve A X = -B in place (A: n x n column-major, destroyed; B: n x nrhs column-major -> X). */
static int lu_solve_neg(double *A, double *B, int n, int nrhs) {
    int piv[NZ];
    for (int k = 0; k < n; k++) {
        int p = k;
        double mx = fabs(A[k + n * k]);
        for (int i = k + 1; i < n; i++) if (fabs(A[i + n * k]) > mx) { mx = fabs(A[i + n * k]); p = i; }
        if (mx == 0.0) return -1;
        piv[k] = p;
        if (p != k) {
            for (int j = 0; j < n; j++) { double t = A[k + n * j]; A[k + n * j] = A[p + n * j]; A[p + n * j] = t; }
            for (int j = 0; j < nrhs; j++) { double t = B[k + n * j]; B[k + n * j] = B[p + n * j]; B[p + n * j] = t; }
        }
        double inv = 1.0 / A[k + n * k];
        for (int i = k + 1; i < n; i++) {
            double l = A[i + n * k] * inv;
            A[i + n * k] = l;
            if (l != 0.0) {
                for (int j = k + 1; j < n; j++) A[i + n * j] -= l * A[k + n * j];
                for (int j = 0; j < nrhs; j++) B[i + n * j] -= l * B[k + n * j];
            }
        }
    }
    (void)piv;
    for (int j = 0; j < nrhs; j++) {
        double *b = B + n * j;
        for (int i = n - 1; i >= 0; i--) {
            double s = b[i];
            for (int l = i + 1; l < n; l++) s -= A[i + n * l] * b[l];
            b[i] = s / A[i + n * i];
        }
        for (int i = 0; i < n; i++) b[i] = -b[i];
    }
    return 0;
}

/* Returns the DAQP exit flag (1 optimal), -100 on a singular stage Jacobian.
 * in:  H, G (24,H), Gz (24,24H), Gs (24,8H), Gw (24,3H), S (8,H), K (24,H), W (3,H),
 *      goal (H,8 row-major), wprev (3), sq (H,8 row-major), xsc (8), rw (3), HE (nw,nw),
 *      lbw, ubw (nw), max_step
 * out: dW (nw), dS (8,H), dK (24,H), iters */
int moth_rti_step(int H, const double *G, double *Gz, const double *Gs, const double *Gw,
                  const double *S, const double *K, const double *W, const double *goal,
                  const double *wprev, const double *sq, const double *xsc, const double *rw,
                  const double *HE, const double *lbw, const double *ubw, double max_step,
                  double *dW, double *dS, double *dK, int *iters) {
    if (H > HMAX) return -101;
    const int nw = NU * H;
    double D[HMAX][NZ * NC];
    double cK[HMAX][NZ], MK[HMAX][NZ * NU * HMAX];
    double cS[HMAX][NX], MS[HMAX][NX * NU * HMAX];
    double cs[NX] = {0}, Ms[NX * NU * HMAX];
    memset(Ms, 0, sizeof(double) * NX * nw);
    for (int k = 0; k < H; k++) {
        double *Dk = D[k];
        for (int i = 0; i < NZ; i++) {
            Dk[i] = G[i + NZ * k];
            for (int j = 0; j < NX; j++) Dk[i + NZ * (1 + j)] = Gs[i + NZ * (NX * k + j)];
            for (int j = 0; j < NU; j++) Dk[i + NZ * (1 + NX + j)] = Gw[i + NZ * (NU * k + j)];
        }
        if (lu_solve_neg(Gz + NZ * NZ * k, Dk, NZ, NC)) return -100;
        /* stage increments dz = cz + Mz dW (Mz: NZ x nw, column-major) */
        double *cz = cK[k], *Mz = MK[k];
        for (int i = 0; i < NZ; i++) {
            double s = Dk[i];
            for (int j = 0; j < NX; j++) s += Dk[i + NZ * (1 + j)] * cs[j];
            cz[i] = s;
        }
        for (int c = 0; c < nw; c++)
            for (int i = 0; i < NZ; i++) {
                double s = 0.0;
                for (int j = 0; j < NX; j++) s += Dk[i + NZ * (1 + j)] * Ms[j + NX * c];
                if (c >= NU * k && c < NU * (k + 1)) s += Dk[i + NZ * (1 + NX + c - NU * k)];
                Mz[i + NZ * c] = s;
            }
        for (int j = 0; j < NX; j++) cs[j] = K[2 * NX + j + NZ * k] + cz[2 * NX + j] - S[j + NX * k];
        for (int c = 0; c < nw; c++)
            for (int j = 0; j < NX; j++) Ms[j + NX * c] = Mz[2 * NX + j + NZ * c];
        memcpy(cS[k], cs, sizeof cs);
        memcpy(MS[k], Ms, sizeof(double) * NX * nw);
    }
    /* Gauss-Newton Hessian and gradient */
    double Hq[NU * HMAX * NU * HMAX], g[NU * HMAX];
    memcpy(Hq, HE, sizeof(double) * nw * nw);
    memset(g, 0, sizeof(double) * nw);
    for (int k = 0; k < H; k++)
        for (int j = 0; j < NX; j++) {
            double a = sq[NX * k + j];
            if (a == 0.0) continue;
            double r0 = a * ((S[j + NX * k] + cS[k][j]) * xsc[j] - goal[NX * k + j]);
            double sc = a * xsc[j];
            double Rrow[NU * HMAX];
            for (int c = 0; c < nw; c++) Rrow[c] = sc * MS[k][j + NX * c];
            for (int c = 0; c < nw; c++) {
                g[c] += 2.0 * Rrow[c] * r0;
                for (int d = 0; d < nw; d++) Hq[c + nw * d] += 2.0 * Rrow[c] * Rrow[d];
            }
        }
    for (int k = 0; k < H; k++)
        for (int i = 0; i < NU; i++) {
            double prev = k == 0 ? wprev[i] : W[i + NU * (k - 1)];
            double rr = rw[i] * (W[i + NU * k] - prev);
            g[NU * k + i] += 2.0 * rw[i] * rr;
            if (k > 0) g[NU * (k - 1) + i] -= 2.0 * rw[i] * rr;
        }
    /* constraints: simple bounds then 5 rows per stroke (row-major A) */
    const int mA = 5 * H, m = nw + mA;
    double A[5 * HMAX * NU * HMAX], bu[NU * HMAX + 5 * HMAX], bl[NU * HMAX + 5 * HMAX];
    int sense[NU * HMAX + 5 * HMAX];
    memset(A, 0, sizeof(double) * mA * nw);
    memset(sense, 0, sizeof(int) * m);
    for (int c = 0; c < nw; c++) {
        double lo = lbw[c] - W[c], hi = ubw[c] - W[c];
        bl[c] = lo > -max_step ? lo : -max_step;
        bu[c] = hi < max_step ? hi : max_step;
    }
    for (int k = 0; k < H; k++) {
        double w0 = W[NU * k], w1 = W[NU * k + 1];
        double *row = A + nw * (5 * k);
        row[NU * k] = 2.0 * w0;
        row[NU * k + 1] = 2.0 * w1;
        bu[nw + 5 * k] = 1.0 - w0 * w0 - w1 * w1;
        bl[nw + 5 * k] = -DAQP_INF;
        for (int j = 0; j < 4; j++) {
            row = A + nw * (5 * k + 1 + j);
            row[NU * k] = OCT[j][0];
            row[NU * k + 1] = OCT[j][1];
            bu[nw + 5 * k + 1 + j] = 1.0 - OCT[j][0] * w0 - OCT[j][1] * w1;
            bl[nw + 5 * k + 1 + j] = -DAQP_INF;
        }
    }
    double lam[NU * HMAX + 5 * HMAX];
    DAQPProblem qp = {nw, m, nw, Hq, g, A, bu, bl, sense};
    DAQPSettings st;
    daqp_default_settings(&st);
    DAQPResult res;
    res.x = dW;
    res.lam = lam;
    daqp_quadprog(&res, &qp, &st);
    *iters = res.iter;
    if (res.exitflag < 1) return res.exitflag;
    for (int k = 0; k < H; k++) {
        for (int j = 0; j < NX; j++) {
            double s = cS[k][j];
            for (int c = 0; c < nw; c++) s += MS[k][j + NX * c] * dW[c];
            dS[j + NX * k] = s;
        }
        for (int i = 0; i < NZ; i++) {
            double s = cK[k][i];
            for (int c = 0; c < nw; c++) s += MK[k][i + NZ * c] * dW[c];
            dK[i + NZ * k] = s;
        }
    }
    return res.exitflag;
}
