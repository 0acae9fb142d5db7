/*
 * The Rauch-Tung-Striebel backward pass in covariance form (fe_rts_backward), over the
 * record fe_run keeps (engine.h, fe_model.smooth_rec): fmukf.filters.smoother's
 * recursion without Python between samples,
 *
 *     ms_k = m_k + G_k (ms_k+1 - m-_k+1)
 *     Ps_k = sym(P_k + G_k (Ps_k+1 - P-_k+1) G_k^T)
 *
 * with G_k = C_k (P-_k+1)^-1 the gain fe_run recorded with the prior m-_k+1, P-_k+1.
 */
#include "engine.h"
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "linalg.h"

/* Rows K-1 .. 0 of a block of a recorded run, from its end back. means (K x n), covs
 * (K x n x n): the filter's posteriors; links (K x (n + 2 n^2)): row k the link INTO row
 * k, [m-_k, P-_k, G_k-1] (engine.h, fe_model.smooth_rec), a NaN gain where no predict led there (the first
 * row of a run or of a segment: no step is smoothed across it). next_link: the link into
 * the row after the block, or NULL where the block ends its run; ms (n), Ps (n x n): on
 * entry the smoothed estimate at that row (read only with next_link), on return the one at
 * row 0. sm, ssd (K x n): the smoothed means and standard deviations sqrt(max(Ps_ii, 0));
 * scov (K x n x n, or NULL): the smoothed covariances. Returns FE_OK, or FE_NOMEM. */
FE_API int fe_rts_backward(int n, int K, const double *means, const double *covs,
                           const double *links, const double *next_link, double *ms,
                           double *Ps, double *sm, double *ssd, double *scov) {
    const size_t w = (size_t)n + 2 * (size_t)n * n, nn = (size_t)n * n;
    double *d = malloc(sizeof(double) * (n + 1)), *T = malloc(sizeof(double) * (nn + 1));
    double *M = malloc(sizeof(double) * (nn + 1));
    int k, i, j;
    if (!d || !T || !M) {
        free(d); free(T); free(M);
        return FE_NOMEM;
    }
    for (k = K - 1; k >= 0; k--) {
        const double *m = means + (size_t)k * n, *P = covs + nn * k;
        const double *link = k == K - 1 ? next_link : links + w * (k + 1);
        if (link && link[n + nn] == link[n + nn]) {   /* a gain: one step back */
            const double *pm = link, *pP = link + n, *G = link + n + nn;
            for (i = 0; i < n; i++) d[i] = ms[i] - pm[i];
            for (i = 0; i < n; i++) {
                double v = 0.0;
                for (j = 0; j < n; j++) v += G[(size_t)i * n + j] * d[j];
                ms[i] = m[i] + v;
            }
            for (i = 0; i < (int)nn; i++) M[i] = Ps[i] - pP[i];
            fe_matmul(n, n, n, G, M, T);
            fe_matmul_bt(n, n, n, T, G, M);
            for (i = 0; i < (int)nn; i++) Ps[i] = P[i] + M[i];
            fe_symmetrize(n, Ps);
        } else {   /* the run's (or segment's) last row: the filter's posterior */
            memcpy(ms, m, sizeof(double) * n);
            memcpy(Ps, P, sizeof(double) * nn);
        }
        memcpy(sm + (size_t)k * n, ms, sizeof(double) * n);
        for (i = 0; i < n; i++) {
            const double v = Ps[(size_t)i * n + i];
            ssd[(size_t)k * n + i] = sqrt(v < 0.0 ? 0.0 : v);   /* NaN stays NaN */
        }
        if (scov) memcpy(scov + nn * k, Ps, sizeof(double) * nn);
    }
    free(d); free(T); free(M);
    return FE_OK;
}
