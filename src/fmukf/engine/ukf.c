/*
 * The unscented steps (UKF and SR-UKF): Merwe sigma points through the RK map or the
 * outputs, their moments, and the dense or square-root covariance of the result.
 */
#include "ukf.h"
#include <math.h>
#include <string.h>
#include "fmu_calls.h"
#include "gate.h"
#include "linalg.h"
#include "model.h"
#include "parameters.h"
#include "rk.h"
#include "threads.h"

/* Merwe sigma points lo .. lo + cnt - 1 of 2n+1 from mean and L: X_0 = x,
 * X_i = x + gamma L[:, i-1] (i <= n), X_i = x - gamma L[:, i-n-1] (i > n), each clipped
 * into the bounds; Dx (or NULL) receives X_i - x. L_jc is L[j rs + c cs] (row-major:
 * rs = n, cs = 1; a copy by columns, rs = 1, cs = n). Each member by its own arithmetic,
 * so the members may be made in any order and by any thread (threads.c). */
void fe_sigma_rows(const fe_model *m, const double *mean, const double *L, int rs, int cs,
                   double gamma, double *X, double *Dx, int lo, int cnt) {
    const int n = fe_dim(m);
    int i, j;
    if (lo == 0 && cnt == 2 * n + 1) {   /* all: each column read once for its two points */
        memcpy(X, mean, n * sizeof(double));
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) {
                const double d = gamma * L[(size_t)j * rs + (size_t)i * cs];
                X[(size_t)(1 + i) * n + j] = mean[j] + d;
                X[(size_t)(1 + n + i) * n + j] = mean[j] - d;
            }
    } else {
        for (i = lo; i < lo + cnt; i++) {
            double *x = X + (size_t)i * n;
            if (i == 0) {
                memcpy(x, mean, n * sizeof(double));
            } else if (i <= n) {
                const double *l = L + (size_t)(i - 1) * cs;
                for (j = 0; j < n; j++) x[j] = mean[j] + gamma * l[(size_t)j * rs];
            } else {
                const double *l = L + (size_t)(i - n - 1) * cs;
                for (j = 0; j < n; j++) x[j] = mean[j] - gamma * l[(size_t)j * rs];
            }
        }
    }
    fe_clip_points(m, X + (size_t)lo * n, cnt);
    if (Dx)
        for (i = lo; i < lo + cnt; i++)
            for (j = 0; j < n; j++)
                Dx[(size_t)i * n + j] = X[(size_t)i * n + j] - mean[j];
}

/* The moments of MerweScaledSigmaPoints.centered_moments over N rows of Y (N x c), centered
 * on the first point: dm = sum_(k >= 1) W_k (Y_k - Y_0), mean = Y_0 + dm and
 * D_k = (Y_k - Y_0) - dm. D may be Y itself (overwritten, row 0 last). Row by row, two
 * elements at a time where the compiler has vector types: each element's sum still adds its
 * terms in k order, rounded as the scalar expression rounds it (dm is kept in mean). */
static void centered_moments(int N, int c, const double *W, const double *Y, double *mean,
                             double *D) {
    int k, j;
    for (j = 0; j < c; j++) mean[j] = 0.0;
    for (k = 1; k < N; k++) {
        const double *y = Y + (size_t)k * c, w = W[k];
        j = 0;
#if defined(__GNUC__)
        {
            const fe_pair wv = {w, w};
            for (; j + 2 <= c; j += 2) {
                fe_pair v, a, b;
                memcpy(&v, mean + j, sizeof v);
                memcpy(&a, y + j, sizeof a);
                memcpy(&b, Y + j, sizeof b);
                v += wv * (a - b);
                memcpy(mean + j, &v, sizeof v);
            }
        }
#endif
        for (; j < c; j++) mean[j] += w * (y[j] - Y[j]);
    }
    for (k = N - 1; k >= 1; k--) {
        const double *y = Y + (size_t)k * c;
        double *d = D + (size_t)k * c;
        j = 0;
#if defined(__GNUC__)
        for (; j + 2 <= c; j += 2) {
            fe_pair v, a, b;
            memcpy(&v, mean + j, sizeof v);
            memcpy(&a, y + j, sizeof a);
            memcpy(&b, Y + j, sizeof b);
            a = (a - b) - v;
            memcpy(d + j, &a, sizeof a);
        }
#endif
        for (; j < c; j++) d[j] = (y[j] - Y[j]) - mean[j];
    }
    for (j = 0; j < c; j++) {
        const double y0 = Y[j], dm = mean[j];
        D[j] = (y0 - y0) - dm;
        mean[j] = y0 + dm;
    }
}

/* P_i += w (x_i y) over the b elements of one row: elementwise, each element rounded as
 * the scalar expression rounds it, two at a time where the compiler has vector types */
static void add_scaled_row(double *Pi, double w, double xi, const double *y, int b) {
    int j = 0;
#if defined(__GNUC__)
    const fe_pair wv = {w, w}, xv = {xi, xi};
    for (; j + 2 <= b; j += 2) {
        fe_pair p, yv;
        memcpy(&p, Pi + j, sizeof p);
        memcpy(&yv, y + j, sizeof yv);
        p += wv * (xv * yv);
        memcpy(Pi + j, &p, sizeof p);
    }
#endif
    for (; j < b; j++) Pi[j] += w * (xi * y[j]);
}

/* Rows lo .. lo + cnt - 1 of a narrow P (b <= NARROW_COLUMNS: the update's cross-covariance
 * of a few outputs), each element summed over the points in their order as the wide loop
 * sums it, but in a register: four rows at a time, two columns at a time where the compiler
 * has vector types (the wide loop would spend most of its work going round for b elements). */
#define NARROW_COLUMNS 4

static double narrow_element(int N, int a, int b, const double *W, const double *Da,
                             const double *Db, int i, int j) {
    double v = 0.0;
    int k;
    for (k = 0; k < N; k++) v += W[k] * (Da[(size_t)k * a + i] * Db[(size_t)k * b + j]);
    return v;
}

static void narrow_outer_rows(int N, int a, int b, const double *W, const double *Da,
                              const double *Db, double *P, int lo, int cnt) {
    const int end = lo + cnt;
    int i = lo, j, k, r;
#if defined(__GNUC__)
    for (; i + 4 <= end; i += 4) {
        for (j = 0; j + 2 <= b; j += 2) {
            fe_pair acc[4] = {{0.0, 0.0}, {0.0, 0.0}, {0.0, 0.0}, {0.0, 0.0}};
            for (k = 0; k < N; k++) {
                const double *x = Da + (size_t)k * a + i;
                const fe_pair wv = {W[k], W[k]};
                fe_pair y;
                memcpy(&y, Db + (size_t)k * b + j, sizeof y);
                for (r = 0; r < 4; r++) {
                    const fe_pair xv = {x[r], x[r]};
                    acc[r] += wv * (xv * y);
                }
            }
            for (r = 0; r < 4; r++) memcpy(P + (size_t)(i + r) * b + j, &acc[r], sizeof acc[r]);
        }
        for (; j < b; j++)   /* an odd column */
            for (r = 0; r < 4; r++)
                P[(size_t)(i + r) * b + j] = narrow_element(N, a, b, W, Da, Db, i + r, j);
    }
#endif
    for (; i < end; i++)
        for (j = 0; j < b; j++) P[(size_t)i * b + j] = narrow_element(N, a, b, W, Da, Db, i, j);
}

/* Rows lo .. lo + cnt - 1 of P (a x b) = sum_k W_k (Da_k Db_k^T), in point order
 * (MerweScaledSigmaPoints.cov_of): each element sums its terms in the same order whatever
 * the rows, so the rows may be shared out (threads.c). Where Da is Db (a covariance) P is
 * symmetric to the bit (w (x_i x_j) is w (x_j x_i)): each row's elements up to the diagonal
 * are summed and mirrored above it, half the products for the same bits. */
FE_API void fe_weighted_outer_rows(int N, int a, int b, const double *W, const double *Da,
                                   const double *Db, double *P, int lo, int cnt) {
    const int sym = fe_outer_symmetric(a, b, Da, Db);
    int k, i, j;
    if (!sym && b <= NARROW_COLUMNS) {
        narrow_outer_rows(N, a, b, W, Da, Db, P, lo, cnt);
        return;
    }
    for (i = lo; i < lo + cnt; i++)
        memset(P + (size_t)i * b, 0, sizeof(double) * (sym ? i + 1 : b));
    for (k = 0; k < N; k++) {
        const double *x = Da + (size_t)k * a, *y = Db + (size_t)k * b;
        for (i = lo; i < lo + cnt; i++)
            add_scaled_row(P + (size_t)i * b, W[k], x[i], y, sym ? i + 1 : b);
    }
    if (sym)   /* above the diagonal: the rows' own elements, so rows shared out never meet */
        for (i = lo; i < lo + cnt; i++)
            for (j = 0; j < i; j++) P[(size_t)j * b + i] = P[(size_t)i * b + j];
}

/* The whole of P; its rows over the pool's threads where there is one (threads.c). */
static void weighted_outer(fe_model *m, int N, int a, int b, const double *W, const double *Da,
                           const double *Db, double *P) {
    if (fe_threads_outer(m, N, a, b, W, Da, Db, P)) return;
    fe_weighted_outer_rows(N, a, b, W, Da, Db, P, 0, a);
}

/* L from deviations D (N x n) by the square-root UKF rule:
 * fe_tria([sqrt(Wc_i) D_i (i >= 1), noise_sqrt]), then the i = 0 term as a rank-one update
 * (Wc_0 > 0) or downdate (Wc_0 < 0). */
static int sqrt_from_deviations(fe_model *m, int N, int n, const double *Wc, const double *D,
                                const double *noise_sqrt, double *L) {
    const int p = (N - 1) + n;
    double *A = fe_take(m, (size_t)n * p), *W = fe_take(m, (size_t)n * p), *v = fe_take(m, n);
    int i, k;
    for (i = 0; i < n; i++) {
        for (k = 1; k < N; k++) A[(size_t)i * p + (k - 1)] = sqrt(Wc[k]) * D[(size_t)k * n + i];
        for (k = 0; k < n; k++) A[(size_t)i * p + (N - 1) + k] = noise_sqrt[i * n + k];
    }
    fe_tria(n, p, A, L, W);
    if (Wc[0] != 0.0) {
        const double w = sqrt(fabs(Wc[0]));
        for (i = 0; i < n; i++) v[i] = w * D[i];
        TRY(fe_rank_one(n, L, v, Wc[0] > 0.0 ? 1.0 : -1.0));
    }
    return fe_check_chol(n, L);
}

static size_t sqrt_dev_scratch(int N, int n) {
    return 2 * (size_t)n * ((N - 1) + n) + n;
}

/* The factor of the current estimate: sqrt form holds it, dense form factors P. */
static int factor_of(int n, int sqrt_form, const double *PL, double *L) {
    if (sqrt_form) { memcpy(L, PL, sizeof(double) * n * n); return FE_OK; }
    return fe_chol(n, PL, L);
}

/* The sigma points of mean and the factor L of PL (made here unless Lc holds it; on a pool
 * of threads, with no parameters estimated, while the members run: fe_threads_factored),
 * Dx their deviations (or NULL), then their batch with the inputs u: propagated over
 * [t0, t1] in X (K, Xi, acc: scratch) or, with outputs, their outputs at t0 into Z. */
static int sigma_batch(fe_model *m, int outputs, const double *mean, const double *PL,
                       int sqrt_form, double *L, double *Lc, int *Lc_ok, double gamma,
                       const double *u, double *X, double *Dx, double t0, double t1, double *K,
                       double *Xi, double *acc, double *Z) {
    const int n = fe_dim(m), N = 2 * n + 1;
    const int kept = !sqrt_form && Lc && Lc_ok;   /* the factor lives in Lc (which is L) */
    int rc;
    if (kept && !*Lc_ok && m->np == 0 && fe_threaded(m, N)) {
        TRY(fe_reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
        TRY(fe_failed(m, fe_threads_factored(m, outputs, PL, L, mean, gamma, X, Dx, t0, t1, K,
                                             Xi, acc, Z)));
        *Lc_ok = 1;
        return FE_OK;
    }
    if (!(kept && *Lc_ok)) {
        if ((rc = factor_of(n, sqrt_form, PL, L))) return fe_failed(m, rc);
        if (kept) *Lc_ok = 1;
    }
    fe_sigma_rows(m, mean, L, n, 1, gamma, X, Dx, 0, N);
    TRY(fe_reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    return outputs ? fe_output_members(m, t0, X, N, Z)
                   : fe_failed(m, fe_propagate_members(m, X, N, t0, t1, K, Xi, acc));
}

/* The dense UKF factors the covariance twice per predict and twice per update: P for the
 * sigma points, then the result, to check it is positive definite. The check's factor is
 * the next step's sigma-point factor (the same Cholesky of the same matrix, so the same
 * bits), so fe_run hands it on. Lc (n x n, or NULL) with *Lc_ok: Lc holds the lower factor
 * of PL (dense form) where *Lc_ok, sparing the first; where not, PL is factored into Lc
 * and *Lc_ok set. On a pool of threads that factor is made while the members it gives are
 * already on their way (fe_threads_factored). check: nonzero to factor PL_out, into L_out
 * (or scratch where NULL); 0 leaves the dense result unchecked, for the caller to factor
 * it next (fe_run, on a pool). The public fe_ukf_predict / fe_ukf_update pass NULL, NULL,
 * NULL and check 1. C_out (n x n + 2 N n, or NULL)
 * receives the cross-covariance of the estimate and the prior, C = sum Wc_i dX_i dY_i^T
 * (the smoother's C_k), then the deviations dX (N x n) and dY (N x n): the (clipped) sigma
 * points X_i less the mean and their images Y_i less mean_out. */
int fe_ukf_predict_factors(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                           const double *u, double t0, double t1, const double *Wm,
                           const double *Wc, double gamma, const double *Q, const double *Qs,
                           double *mean_out, double *PL_out, double *Lc, int *Lc_ok,
                           double *L_out, int check, double *C_out) {
    const int n = fe_dim(m), N = 2 * n + 1;
    double *L, *Lw, *X, *D, *Dx = NULL, *scratch, *K, *Xi, *acc;
    int i;
    m->err_kind = FE_OK;
    m->at_known = 0;
    if (fe_arena(m, (size_t)n * n + 2 * (size_t)N * n + fe_rk_scratch(m, N)
                        + sqrt_dev_scratch(N, n)))
        return FE_NOMEM;
    Lw = fe_take(m, (size_t)n * n);
    L = Lc && !sqrt_form ? Lc : Lw;
    X = fe_take(m, (size_t)N * n);
    D = fe_take(m, (size_t)N * n);
    if (C_out) Dx = C_out + (size_t)n * n;   /* dX_i = X_i - m, the smoother's deviations */
    scratch = fe_take(m, fe_rk_scratch(m, N));
    K = scratch;
    Xi = scratch + (size_t)m->stages * N * n;
    acc = scratch + (size_t)(m->stages + 1) * N * n;
    TRY(sigma_batch(m, 0, mean, PL, sqrt_form, L, Lc, Lc_ok, gamma, u, X, Dx, t0, t1, K, Xi,
                    acc, NULL));
    centered_moments(N, n, Wm, X, mean_out, D);
    if (Dx) {
        weighted_outer(m, N, n, n, Wc, Dx, D, C_out);   /* C = sum Wc_i dX_i dY_i^T */
        memcpy(Dx + (size_t)N * n, D, sizeof(double) * N * n);
    }
    if (sqrt_form) return fe_failed(m, sqrt_from_deviations(m, N, n, Wc, D, Qs, PL_out));
    weighted_outer(m, N, n, n, Wc, D, D, PL_out);
    for (i = 0; i < n * n; i++) PL_out[i] += Q[i];
    fe_symmetrize(n, PL_out);
    return check ? fe_failed(m, fe_chol(n, PL_out, L_out ? L_out : Lw)) : FE_OK;
}

/* Predict. PL is P (dense) or L (sqrt_form); PL_out likewise. */
FE_API int fe_ukf_predict(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                          const double *u, double t0, double t1, const double *Wm,
                          const double *Wc, double gamma, const double *Q, const double *Qs,
                          double *mean_out, double *PL_out) {
    return fe_ukf_predict_factors(m, mean, PL, sqrt_form, u, t0, t1, Wm, Wc, gamma, Q, Qs,
                                  mean_out, PL_out, NULL, NULL, NULL, 1, NULL);
}

/* The update; Lc, Lc_ok, L_out and check as for fe_ukf_predict_factors. */
int fe_ukf_update_factors(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                          const double *u, double t, const double *y, const int *mask,
                          const double *Rm, const double *Rs, const double *Wm, const double *Wc,
                          double gamma, double *mean_out, double *PL_out, double *z_out,
                          double *Ls_out, double *stats, double *Lc, int *Lc_ok, double *L_out,
                          int check) {
    const int n = fe_dim(m), N = 2 * n + 1, ny = m->ny;
    double *L, *Lw, *X, *Z, *Dx, *Dz, *Pxz, *S, *K, *nu, *w;
    int idx[ny > 0 ? ny : 1];
    int i, j, k, mm;
    m->err_kind = FE_OK;
    m->at_known = 0;
    mm = fe_measured(ny, mask, idx);
    if (fe_arena(m, 2 * (size_t)n * n + 2 * (size_t)N * n + (size_t)N * ny + (size_t)N * mm
                     + 2 * (size_t)n * mm + (size_t)mm * mm + 2 * (size_t)mm
                     + sqrt_dev_scratch(N, mm) + sqrt_dev_scratch(N + mm, n)
                     + (size_t)n * (N + mm)))
        return FE_NOMEM;
    Lw = fe_take(m, (size_t)n * n);
    L = Lc && !sqrt_form ? Lc : Lw;
    X = fe_take(m, (size_t)N * n);
    Z = fe_take(m, (size_t)N * ny);
    Dx = fe_take(m, (size_t)N * n);
    Dz = fe_take(m, (size_t)N * mm);
    Pxz = fe_take(m, (size_t)n * mm);
    K = fe_take(m, (size_t)n * mm);
    S = fe_take(m, (size_t)mm * mm);
    nu = fe_take(m, mm);
    w = fe_take(m, mm);
    TRY(sigma_batch(m, 1, mean, PL, sqrt_form, L, Lc, Lc_ok, gamma, u, X, Dx, t, t, NULL, NULL,
                    NULL, Z));
    centered_moments(N, ny, Wm, Z, z_out, Z);  /* Z now holds the deviations */
    for (k = 0; k < N; k++)
        for (j = 0; j < mm; j++) Dz[(size_t)k * mm + j] = Z[(size_t)k * ny + idx[j]];
    weighted_outer(m, N, n, mm, Wc, Dx, Dz, Pxz);
    if (sqrt_form) {
        TRY(fe_failed(m, sqrt_from_deviations(m, N, mm, Wc, Dz, Rs, Ls_out)));
    } else {
        weighted_outer(m, N, mm, mm, Wc, Dz, Dz, S);
        for (i = 0; i < mm * mm; i++) S[i] += Rm[i];
        fe_symmetrize(mm, S);
        TRY(fe_failed(m, fe_chol(mm, S, Ls_out)));
    }
    fe_gain(n, mm, Pxz, Ls_out, K);
    /* issue a per-element innovation gate here: it would drop entries of idx */
    for (j = 0; j < mm; j++) nu[j] = y[idx[j]] - z_out[idx[j]];
    for (i = 0; i < n; i++) {
        double v = 0.0;
        for (j = 0; j < mm; j++) v += K[(size_t)i * mm + j] * nu[j];
        mean_out[i] = mean[i] + v;
    }
    fe_nis_logdet(mm, Ls_out, nu, w, stats);
    if (sqrt_form) {
        /* L+ = fe_tria([sqrt(Wc_i) E_i (i >= 1), K Rs]) then the i = 0 term, E = Dx - Dz K^T */
        double *E = fe_take(m, (size_t)N * n), *KR = fe_take(m, (size_t)n * mm);
        double *A = fe_take(m, (size_t)n * (N - 1 + mm)), *W = fe_take(m, (size_t)n * (N - 1 + mm));
        double *v = fe_take(m, n);
        const int p = N - 1 + mm;
        fe_matmul_bt(N, mm, n, Dz, K, E);
        for (i = 0; i < N * n; i++) E[i] = Dx[i] - E[i];
        fe_matmul(n, mm, mm, K, Rs, KR);
        for (i = 0; i < n; i++) {
            for (k = 1; k < N; k++) A[(size_t)i * p + k - 1] = sqrt(Wc[k]) * E[(size_t)k * n + i];
            for (k = 0; k < mm; k++) A[(size_t)i * p + N - 1 + k] = KR[(size_t)i * mm + k];
        }
        fe_tria(n, p, A, PL_out, W);
        if (Wc[0] != 0.0) {
            const double ws = sqrt(fabs(Wc[0]));
            for (i = 0; i < n; i++) v[i] = ws * E[i];
            TRY(fe_failed(m, fe_rank_one(n, PL_out, v, Wc[0] > 0.0 ? 1.0 : -1.0)));
        }
        return fe_failed(m, fe_check_chol(n, PL_out));
    }
    /* P+ = P- - U U^T, U = K Ls */
    fe_matmul(n, mm, mm, K, Ls_out, Pxz);  /* Pxz now holds U */
    fe_matmul_bt(n, mm, n, Pxz, Pxz, PL_out);
    for (i = 0; i < n * n; i++) PL_out[i] = PL[i] - PL_out[i];
    fe_symmetrize(n, PL_out);
    return check ? fe_failed(m, fe_chol(n, PL_out, L_out ? L_out : Lw)) : FE_OK;
}

/* Update with the measured elements mask[i] != 0 of y. Rm and Rs are the measured block
 * of R and a square root of it (mm x mm). Writes mean_out, PL_out, z_out (ny, all
 * outputs), Ls_out (mm x mm) and stats = (nis, log det S). */
FE_API int fe_ukf_update(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                         const double *u, double t, const double *y, const int *mask,
                         const double *Rm, const double *Rs, const double *Wm, const double *Wc,
                         double gamma, double *mean_out, double *PL_out, double *z_out,
                         double *Ls_out, double *stats) {
    return fe_ukf_update_factors(m, mean, PL, sqrt_form, u, t, y, mask, Rm, Rs, Wm, Wc, gamma,
                                 mean_out, PL_out, z_out, Ls_out, stats, NULL, NULL, NULL, 1);
}
