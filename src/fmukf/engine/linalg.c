/*
 * Dense linear algebra, row-major: Cholesky, triangular solves, products, Householder
 * triangularization (tria), rank-one updates, and the Kalman gain and NIS from a factor.
 */
#include "linalg.h"
#include <math.h>
#include <string.h>
#include "engine.h"

/* Column j of L below the diagonal, rows i .. i + 3 at once where the compiler has vector
 * types: L_ij = (A_ij - sum_(k < j) L_ik L_jk) / L_jj, each row's sum subtracted term by term
 * in k order as the scalar loop does (the same bits); four rows make four independent chains,
 * where one row's chain waits on each subtraction in turn. */
static int chol_rows4(int n, int j, int i, const double *A, double *L, double d) {
#if defined(__GNUC__)
    if (i + 4 <= n) {
        const double *a = L + (size_t)i * n, *b = a + n, *c = b + n, *e = c + n;
        const double *lj = L + (size_t)j * n;
        fe_pair v01 = {A[(size_t)i * n + j], A[(size_t)(i + 1) * n + j]};
        fe_pair v23 = {A[(size_t)(i + 2) * n + j], A[(size_t)(i + 3) * n + j]};
        int k;
        for (k = 0; k < j; k++) {
            const fe_pair x01 = {a[k], b[k]}, x23 = {c[k], e[k]}, y = {lj[k], lj[k]};
            v01 -= x01 * y;
            v23 -= x23 * y;
        }
        L[(size_t)i * n + j] = v01[0] / d;
        L[(size_t)(i + 1) * n + j] = v01[1] / d;
        L[(size_t)(i + 2) * n + j] = v23[0] / d;
        L[(size_t)(i + 3) * n + j] = v23[1] / d;
        return 4;
    }
#endif
    {
        double v = A[(size_t)i * n + j];
        int k;
        for (k = 0; k < j; k++) v -= L[(size_t)i * n + k] * L[(size_t)j * n + k];
        L[(size_t)i * n + j] = v / d;
    }
    return 1;
}

/* Lower L with A = L L^T (A n x n, read only); nonzero if A is not positive definite.
 * Column j is final once the loop has passed it: done (or NULL) is called with j + 1
 * after it, and with -1 where A is not positive definite (threads.c reads the columns
 * as they come). */
int fe_chol_columns(int n, const double *A, double *L, void (*done)(void *, int), void *ctx) {
    int i, j, k;
    memset(L, 0, sizeof(double) * n * n);
    for (j = 0; j < n; j++) {
        double d = A[j * n + j];
        for (k = 0; k < j; k++) d -= L[j * n + k] * L[j * n + k];
        if (!(d > 0.0) || !isfinite(d)) {
            if (done) done(ctx, -1);
            return FE_NOT_PD;
        }
        d = sqrt(d);
        L[j * n + j] = d;
        for (i = j + 1; i < n;) i += chol_rows4(n, j, i, A, L, d);
        if (done) done(ctx, j + 1);
    }
    return FE_OK;
}

FE_API int fe_chol(int n, const double *A, double *L) {
    return fe_chol_columns(n, A, L, NULL, NULL);
}

/* x := L^-1 x (forward substitution) */
void fe_solve_lower(int n, const double *L, double *x) {
    int i, k;
    for (i = 0; i < n; i++) {
        double v = x[i];
        for (k = 0; k < i; k++) v -= L[i * n + k] * x[k];
        x[i] = v / L[i * n + i];
    }
}

/* x := L^-T x (back substitution with the transpose) */
void fe_solve_lower_t(int n, const double *L, double *x) {
    int i, k;
    for (i = n - 1; i >= 0; i--) {
        double v = x[i];
        for (k = i + 1; k < n; k++) v -= L[k * n + i] * x[k];
        x[i] = v / L[i * n + i];
    }
}

void fe_symmetrize(int n, double *P) {
    int i, j;
    for (i = 0; i < n; i++)
        for (j = i + 1; j < n; j++) {
            double v = 0.5 * (P[i * n + j] + P[j * n + i]);
            P[i * n + j] = P[j * n + i] = v;
        }
}

/* C (r x c) = A (r x k) B (k x c) */
void fe_matmul(int r, int k, int c, const double *A, const double *B, double *C) {
    int i, j, q;
    for (i = 0; i < r; i++) {
        double *Ci = C + (size_t)i * c;
        for (j = 0; j < c; j++) Ci[j] = 0.0;
        for (q = 0; q < k; q++) {
            const double a = A[(size_t)i * k + q], *Bq = B + (size_t)q * c;
            if (a == 0.0) continue;
            for (j = 0; j < c; j++) Ci[j] += a * Bq[j];
        }
    }
}

/* C (r x c) = A (r x k) B^T (B c x k) */
void fe_matmul_bt(int r, int k, int c, const double *A, const double *B, double *C) {
    int i, j, q;
    for (i = 0; i < r; i++)
        for (j = 0; j < c; j++) {
            double v = 0.0;
            for (q = 0; q < k; q++) v += A[(size_t)i * k + q] * B[(size_t)j * k + q];
            C[(size_t)i * c + j] = v;
        }
}

/* Lower L (n x n, non-negative diagonal) with L L^T = A A^T for A (n x p), by Householder
 * QR of A^T (Golub & Van Loan, Matrix Computations, 4th ed., alg. 5.2.1) done on the rows
 * of A: reflections from the right zero A's upper triangle row by row. W: n x p scratch. */
void fe_tria(int n, int p, const double *A, double *L, double *W) {
    int i, j, k;
    memcpy(W, A, sizeof(double) * n * p);
    for (k = 0; k < n && k < p; k++) {
        double *r = W + (size_t)k * p, norm2 = 0.0, alpha, v0, beta;
        for (j = k; j < p; j++) norm2 += r[j] * r[j];
        if (norm2 == 0.0) continue;
        alpha = r[k] >= 0.0 ? -sqrt(norm2) : sqrt(norm2);
        v0 = r[k] - alpha;  /* v = (v0, r[k+1..]) ; H = I - 2 v v^T / (v^T v) */
        beta = norm2 - r[k] * r[k] + v0 * v0;
        for (i = k + 1; i < n; i++) {
            double *ri = W + (size_t)i * p, d = ri[k] * v0;
            for (j = k + 1; j < p; j++) d += ri[j] * r[j];
            d = 2.0 * d / beta;
            ri[k] -= d * v0;
            for (j = k + 1; j < p; j++) ri[j] -= d * r[j];
        }
        r[k] = alpha;
        for (j = k + 1; j < p; j++) r[j] = 0.0;
    }
    memset(L, 0, sizeof(double) * n * n);
    for (i = 0; i < n; i++)
        for (j = 0; j <= i && j < p; j++) L[i * n + j] = W[(size_t)i * p + j];
    for (j = 0; j < n; j++)
        if (L[j * n + j] < 0.0)
            for (i = j; i < n; i++) L[i * n + j] = -L[i * n + j];
}

/* L := fe_chol(L L^T + sign v v^T), the rotation sweep of fmukf.filters.linalg.chol_rank_one */
int fe_rank_one(int n, double *L, double *x, double sign) {
    int k, i;
    for (k = 0; k < n; k++) {
        const double Lkk = L[k * n + k];
        const double r2 = Lkk * Lkk + sign * x[k] * x[k];
        double r, c, s;
        if (!(r2 > 0.0)) return FE_NOT_PD;
        r = sqrt(r2);
        c = r / Lkk;
        s = x[k] / Lkk;
        L[k * n + k] = r;
        for (i = k + 1; i < n; i++) {
            L[i * n + k] = (L[i * n + k] + sign * s * x[i]) / c;
            x[i] = c * x[i] - s * L[i * n + k];
        }
    }
    return FE_OK;
}

/* A square-root factor must be finite with a positive diagonal. */
int fe_check_chol(int n, const double *L) {
    int i;
    if (!fe_all_finite(L, (size_t)n * n)) return FE_NOT_PD;
    for (i = 0; i < n; i++)
        if (!(L[i * n + i] > 0.0)) return FE_NOT_PD;
    return FE_OK;
}

/* Gain K (n x m) = Pxz S^-1 with S = Ls Ls^T: each row k solves Ls Ls^T k^T = Pxz_k^T. */
void fe_gain(int n, int mm, const double *Pxz, const double *Ls, double *K) {
    int i;
    memcpy(K, Pxz, sizeof(double) * n * mm);
    for (i = 0; i < n; i++) {
        fe_solve_lower(mm, Ls, K + (size_t)i * mm);
        fe_solve_lower_t(mm, Ls, K + (size_t)i * mm);
    }
}

/* nis = |Ls^-1 nu|^2, log det S = 2 sum log diag Ls */
void fe_nis_logdet(int mm, const double *Ls, const double *nu, double *w, double *out) {
    int i;
    double nis = 0.0, ld = 0.0;
    memcpy(w, nu, sizeof(double) * mm);
    fe_solve_lower(mm, Ls, w);
    for (i = 0; i < mm; i++) { nis += w[i] * w[i]; ld += log(Ls[i * mm + i]); }
    out[0] = nis;
    out[1] = 2.0 * ld;
}
