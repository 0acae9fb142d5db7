/* Explicit Runge-Kutta propagation and its sensitivity (rk.c). */
#ifndef FMUKF_ENGINE_RK_H
#define FMUKF_ENGINE_RK_H

#include "engine.h"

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

#endif
