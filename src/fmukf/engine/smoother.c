/*
 * The Rauch-Tung-Striebel backward pass (fe_rts_backward) over the record fe_run keeps
 * (engine.h, fe_model.smooth_rec): fmukf.filters.smoother's recursion without Python
 * between samples. With the gain G_k = C_k (P-_k+1)^-1 fe_run recorded with the prior,
 *
 *     ms_k = m_k + G_k (ms_k+1 - m-_k+1)
 *     Ps_k = sym(P_k + G_k (Ps_k+1 - P-_k+1) G_k^T)             covariance form
 *     Ls_k = tria([M_k, G_k Ls_k+1]), then a rank-one downdate by v_k where recorded
 *                                                              square-root form
 *
 * where M_k M_k^T = sum_(w_i > 0) w_i E_i E_i^T + G_k Q G_k^T, the square-root
 * smoother's sum of squares (fmukf.filters.smoother's docstring) less G Ls_k+1, which fe_run
 * formed in the forward pass.
 */
#include "engine.h"
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "linalg.h"

/* One square-root step back: Ls := tria([M, G Ls]) then the downdate by v (v[0] NaN: none).
 * A (n x 2n), T (n x n), W (n x 2n), x (n): scratch. */
static int sqrt_step(int n, const double *M, const double *G, const double *v, double *Ls,
                     double *A, double *T, double *W, double *x) {
    const int p = 2 * n;
    int i, j;
    fe_matmul(n, n, n, G, Ls, T);
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            A[(size_t)i * p + j] = M[(size_t)i * n + j];
            A[(size_t)i * p + n + j] = T[(size_t)i * n + j];
        }
    fe_tria(n, p, A, Ls, W);
    if (v[0] == v[0]) {
        memcpy(x, v, sizeof(double) * n);
        TRY(fe_rank_one(n, Ls, x, -1.0));
    }
    return fe_check_chol(n, Ls);
}

/* Rows K-1 .. 0 of a block of a recorded run, from its end back. means (K x n), covs
 * (K x n x n): the filter's posteriors; links (K x (2 n + 2 n^2)): row k the link INTO row
 * k (engine.h, fe_model.smooth_rec), a NaN gain where no predict led there (the first row
 * of a run or of a segment: no step is smoothed across it). next_link: the link into the
 * row after the block, or NULL where the block ends its run; ms (n), Ps (n x n): on entry
 * the smoothed estimate at that row (read only with next_link; sqrt_form: Ps holds its
 * lower factor Ls), on return the one at row 0. sm, ssd (K x n): the smoothed means and
 * standard deviations sqrt(max(Ps_ii, 0)); scov (K x n x n, or NULL): the smoothed
 * covariances. Returns FE_OK, FE_NOT_PD where a square-root step lost definiteness (or a
 * posterior's covariance has no Cholesky factor), or FE_NOMEM. */
FE_API int fe_rts_backward(int sqrt_form, int n, int K, const double *means, const double *covs,
                           const double *links, const double *next_link, double *ms,
                           double *Ps, double *sm, double *ssd, double *scov) {
    const size_t w = 2 * (size_t)n + 2 * (size_t)n * n, nn = (size_t)n * n;
    double *d = malloc(sizeof(double) * (n + 1)), *T = malloc(sizeof(double) * (nn + 1));
    double *M = malloc(sizeof(double) * (nn + 1)), *P = malloc(sizeof(double) * (nn + 1));
    double *A = malloc(sizeof(double) * (2 * nn + 1)), *W = malloc(sizeof(double) * (2 * nn + 1));
    int k, i, j, rc = FE_OK;
    if (!d || !T || !M || !P || !A || !W) {
        rc = FE_NOMEM;
        goto done;
    }
    for (k = K - 1; k >= 0; k--) {
        const double *m = means + (size_t)k * n, *Pk = covs + nn * k;
        const double *link = k == K - 1 ? next_link : links + w * (k + 1);
        if (link && link[n + nn] == link[n + nn]) {   /* a gain: one step back */
            const double *pm = link, *X = link + n, *G = link + n + nn, *v = link + n + 2 * nn;
            for (i = 0; i < n; i++) d[i] = ms[i] - pm[i];
            for (i = 0; i < n; i++) {
                double s = 0.0;
                for (j = 0; j < n; j++) s += G[(size_t)i * n + j] * d[j];
                ms[i] = m[i] + s;
            }
            if (sqrt_form) {
                if ((rc = sqrt_step(n, X, G, v, Ps, A, T, W, d))) goto done;
                fe_matmul_bt(n, n, n, Ps, Ps, P);
            } else {
                for (i = 0; i < (int)nn; i++) M[i] = Ps[i] - X[i];
                fe_matmul(n, n, n, G, M, T);
                fe_matmul_bt(n, n, n, T, G, M);
                for (i = 0; i < (int)nn; i++) Ps[i] = Pk[i] + M[i];
                fe_symmetrize(n, Ps);
                memcpy(P, Ps, sizeof(double) * nn);
            }
        } else {   /* the run's (or segment's) last row: the filter's posterior */
            memcpy(ms, m, sizeof(double) * n);
            memcpy(P, Pk, sizeof(double) * nn);
            if (sqrt_form) {
                if ((rc = fe_chol(n, Pk, Ps))) goto done;
            } else {
                memcpy(Ps, Pk, sizeof(double) * nn);
            }
        }
        memcpy(sm + (size_t)k * n, ms, sizeof(double) * n);
        for (i = 0; i < n; i++) {
            const double v = P[(size_t)i * n + i];
            ssd[(size_t)k * n + i] = sqrt(v < 0.0 ? 0.0 : v);   /* NaN stays NaN */
        }
        if (scov) memcpy(scov + nn * k, P, sizeof(double) * nn);
    }
done:
    free(d); free(T); free(M); free(P); free(A); free(W);
    return rc;
}
