/* Explicit Runge-Kutta propagation and its sensitivity (rk.c). */
#ifndef FMUKF_ENGINE_RK_H
#define FMUKF_ENGINE_RK_H

#include <string.h>

#include "engine.h"
#include "linalg.h"

/* X (N x nx) from t0 to t1 in place; K, Xi, acc: fe_rk_scratch(m, N) doubles in all. */
int fe_rk_propagate(fe_model *m, double *X, int N, double t0, double t1, double *K,
                    double *Xi, double *acc);
/* the scratch of fe_rk_propagate for N rows (stages + 2 blocks of N x dim) */
size_t fe_rk_scratch(const fe_model *m, int N);
/* x (nx) and Phi = dx1/dx0 (nx x nx) from t0 to t1 in place; scratch: fe_sens_scratch(m) */
int fe_rk_sensitivity(fe_model *m, double *x, double *Phi, double t0, double t1,
                      double *scratch);
size_t fe_sens_scratch(const fe_model *m);
/* the sub-steps over [t0, t1] (fmukf.integrators.fixed_step.substeps) and the k-th boundary */
int fe_rk_substeps(const fe_model *m, double t0, double t1);
static inline double fe_rk_substep_time(double t0, double t1, int n, int k) {
    return k == n ? t1 : t0 + (t1 - t0) / n * (double)k;
}
/* one step of length h from t for X (N x nx) in place (scratch as fe_rk_propagate's) */
int fe_rk_substep(fe_model *m, double *X, int N, double t, double h, double *K, double *Xi,
                  double *acc);

/* The two halves of an RK step of length h over len = N nx elements, shared by the batch
 * (fe_rk_substep) and a member alone (events.c), so that both round alike. Stage i's
 * states: X plus the weighted slopes K_j (len each) before it, in Xi where any are added. */
static inline const double *fe_rk_stage_states(const fe_model *m, int i, const double *X,
                                               size_t len, double h, const double *K,
                                               double *Xi) {
    const int s = m->stages;
    const double *at = X;
    int j;
    for (j = 0; j < i; j++) {
        const double a = m->A[i * s + j];
        if (a != 0.0) {
            fe_axpy_to(Xi, at, h * a, K + (size_t)j * len, len);
            at = Xi;
        }
    }
    return at;
}

/* X += h sum_i b_i K_i in place, through acc (len); FE_NOT_PD where a result is not finite
 * (X then unchanged) */
static inline int fe_rk_combine(fe_model *m, double *X, size_t len, double h, const double *K,
                                double *acc) {
    int i, first = 1;
    for (i = 0; i < m->stages; i++) {
        const double bi = m->b[i], *Ki = K + (size_t)i * len;
        if (bi == 0.0) continue;
        if (first) { fe_scale_to(acc, bi, Ki, len); first = 0; }
        else fe_axpy_to(acc, acc, bi, Ki, len);
    }
    fe_axpy_to(acc, X, h, acc, len);
    if (!fe_all_finite(acc, len)) { m->err_kind = FE_NOT_PD; return FE_NOT_PD; }
    memcpy(X, acc, sizeof(double) * len);
    return FE_OK;
}

#endif
