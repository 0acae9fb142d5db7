/* The unscented steps (ukf.c); fe_ukf_predict / fe_ukf_update are in engine.h. */
#ifndef FMUKF_ENGINE_UKF_H
#define FMUKF_ENGINE_UKF_H

#include "engine.h"

/* fe_ukf_predict handing covariance factors on: Lc (or NULL) the lower factor of PL
 * (dense form) where *Lc_ok, else factored into it (and *Lc_ok set); with check, L_out (or
 * NULL) receives that of PL_out, without it PL_out is not factored (dense form); C_out (or
 * NULL) the cross-covariance of the estimate and the prior (n x n), then the sigma points'
 * deviations before and after the step (N x n each, N = 2 n + 1). */
int fe_ukf_predict_factors(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                           const double *u, double t0, double t1, const double *Wm,
                           const double *Wc, double gamma, const double *Q, const double *Qs,
                           double *mean_out, double *PL_out, double *Lc, int *Lc_ok,
                           double *L_out, int check, double *C_out);
/* fe_ukf_update with Lc, Lc_ok, L_out and check as for fe_ukf_predict_factors */
int fe_ukf_update_factors(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                          const double *u, double t, const double *y, const int *mask,
                          const double *Rm, const double *Rs, const double *Wm, const double *Wc,
                          double gamma, double *mean_out, double *PL_out, double *z_out,
                          double *Ls_out, double *stats, double *Lc, int *Lc_ok, double *L_out,
                          int check);

/* Sigma points lo .. lo + cnt - 1 of mean and L (L_jc at L[j rs + c cs]) into X (clipped
 * into the bounds), their deviations X_i - mean into Dx (or NULL); each member by its own
 * arithmetic */
void fe_sigma_rows(const fe_model *m, const double *mean, const double *L, int rs, int cs,
                   double gamma, double *X, double *Dx, int lo, int cnt);

/* Whether P = sum_k W_k (Da_k Db_k^T) is a covariance, symmetric to the bit (Da is Db) */
static inline int fe_outer_symmetric(int a, int b, const double *Da, const double *Db) {
    return Da == Db && a == b;
}

/* Rows lo .. lo + cnt - 1 of P (a x b) = sum_k W_k (Da_k Db_k^T) over N points; where it is
 * symmetric, each row up to the diagonal, mirrored above it (the rows' own elements only). */
FE_API void fe_weighted_outer_rows(int N, int a, int b, const double *W, const double *Da,
                                   const double *Db, double *P, int lo, int cnt);

#endif
