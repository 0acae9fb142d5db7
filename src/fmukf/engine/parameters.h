/* Estimated parameters: transforms, event-mode writes, member groups (parameters.c). */
#ifndef FMUKF_ENGINE_PARAMETERS_H
#define FMUKF_ENGINE_PARAMETERS_H

#include "engine.h"

/* theta (np) = g(zeta); FE_NOT_PD when a value is not finite */
int fe_physical(const fe_model *m, const double *zeta, double *theta);
/* g'(z) of parameter j */
double fe_theta_slope(const fe_model *m, int j, double z);
/* g^-1(theta) of parameter j; NaN outside its bounds */
double fe_theta_inverse(const fe_model *m, int j, double th);
/* the parameters at x (dim) in force in the FMU */
int fe_parameters_of(fe_model *m, const double *x);
/* After a restored FMU state (which holds the values it was taken with): the values in
 * force written again, as FmuMEModel._restore does; nothing without parameters. */
int fe_parameters_restored(fe_model *m, int member);
/* X (N x dim) from t0 to t1 in place, each member with its own parameter values */
int fe_propagate_members(fe_model *m, double *X, int N, double t0, double t1, double *K,
                         double *Xi, double *acc);
/* Y[i] = h(X[i], u, t) for X (N x dim), each member with its parameters; inputs set */
int fe_output_members(fe_model *m, double t, const double *X, int N, double *Y);

#endif
