/* The extended steps and output Jacobians (ekf.c); fe_ekf_predict, fe_ekf_update and
 * fe_output_stds are in engine.h. */
#ifndef FMUKF_ENGINE_EKF_H
#define FMUKF_ENGINE_EKF_H

#include "engine.h"

/* yhat (ny) = h(x) and H (ny x dim) = dh/dx at t, the inputs already set; route 0
 * directional derivatives, 1 central differences. X ((2 dim + 1) x dim), Y
 * ((2 dim + 1) x ny), seed and h (dim each): scratch. */
int fe_output_jacobian(fe_model *m, const double *x, double t, int route, double *H,
                       double *yhat, double *X, double *Y, double *seed, double *h);

#endif
