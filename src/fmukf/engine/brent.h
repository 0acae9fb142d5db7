/* A root of a scalar function by Brent's method (brent.c). */
#ifndef FMUKF_ENGINE_BRENT_H
#define FMUKF_ENGINE_BRENT_H

#include "engine.h"

/* f(ctx, x, &fx): FE_OK, or the nonzero code that ends the search */
typedef int (*fe_scalar_fn)(void *ctx, double x, double *fx);

#define FE_BRENT_SIGNS (-10)    /* f(a) and f(b) have the same sign */
#define FE_BRENT_NO_ROOT (-11)  /* not converged within maxiter iterations */

/* *root within xtol + rtol |root| of a sign change of f in [a, b], as
 * scipy.optimize.brentq(f, a, b, xtol=xtol, rtol=rtol, maxiter=maxiter) finds it: the
 * same iterates, so the same root to the last bit. Returns FE_OK, FE_BRENT_SIGNS,
 * FE_BRENT_NO_ROOT or f's code. */
FE_API int fe_brentq(fe_scalar_fn f, void *ctx, double a, double b, double xtol, double rtol,
              int maxiter, double *root);

#endif
