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

#endif
