/*
 * Brent's method (R. P. Brent, Algorithms for Minimization without Derivatives, 1973,
 * ch. 4) in the form scipy.optimize.brentq runs it, so that the compiled core locates a
 * state event at the very time the Python path does: the bracket [x_blk, x_cur] around
 * the root, with x_cur the best iterate (|f(x_cur)| <= |f(x_blk)|) and x_pre the one
 * before it. Each iteration tries inverse quadratic interpolation (x_pre != x_blk) or
 * the secant step (x_pre == x_blk); it takes that step s when it is short,
 *     2 |s| < min(|s_pre|, 3 |m| - delta),   m = (x_blk - x_cur) / 2,
 * and bisects (s = m) otherwise, with delta = (xtol + rtol |x_cur|) / 2 the least step.
 * Done when |m| < delta or f(x_cur) = 0.
 */
#include "brent.h"
#include <math.h>
#include "engine.h"

FE_API int fe_brentq(fe_scalar_fn f, void *ctx, double a, double b, double xtol, double rtol,
              int maxiter, double *root) {
    double x_pre = a, x_cur = b, x_blk = 0.0;
    double f_pre, f_cur, f_blk = 0.0;
    double s_pre = 0.0, s_cur = 0.0;
    int it;
    TRY(f(ctx, x_pre, &f_pre));
    TRY(f(ctx, x_cur, &f_cur));
    if (f_pre == 0.0) { *root = x_pre; return FE_OK; }
    if (f_cur == 0.0) { *root = x_cur; return FE_OK; }
    if (signbit(f_pre) == signbit(f_cur)) return FE_BRENT_SIGNS;
    for (it = 0; it < maxiter; it++) {
        double delta, half, trial;
        if (f_pre != 0.0 && f_cur != 0.0 && signbit(f_pre) != signbit(f_cur)) {
            /* the root lies between x_pre and x_cur: a new bracket */
            x_blk = x_pre;
            f_blk = f_pre;
            s_pre = s_cur = x_cur - x_pre;
        }
        if (fabs(f_blk) < fabs(f_cur)) {   /* x_cur the better end */
            x_pre = x_cur; x_cur = x_blk; x_blk = x_pre;
            f_pre = f_cur; f_cur = f_blk; f_blk = f_pre;
        }
        delta = (xtol + rtol * fabs(x_cur)) / 2;
        half = (x_blk - x_cur) / 2;
        if (f_cur == 0.0 || fabs(half) < delta) { *root = x_cur; return FE_OK; }
        if (fabs(s_pre) > delta && fabs(f_cur) < fabs(f_pre)) {
            if (x_pre == x_blk) {   /* secant */
                trial = -f_cur * (x_cur - x_pre) / (f_cur - f_pre);
            } else {                /* inverse quadratic interpolation */
                const double d_pre = (f_pre - f_cur) / (x_pre - x_cur);
                const double d_blk = (f_blk - f_cur) / (x_blk - x_cur);
                trial = -f_cur * (f_blk * d_blk - f_pre * d_pre)
                        / (d_blk * d_pre * (f_blk - f_pre));
            }
            const double a_lim = fabs(s_pre), b_lim = 3 * fabs(half) - delta;
            const double limit = a_lim < b_lim ? a_lim : b_lim;
            if (2 * fabs(trial) < limit) { s_pre = s_cur; s_cur = trial; }
            else { s_pre = half; s_cur = half; }
        } else {
            s_pre = half;
            s_cur = half;
        }
        x_pre = x_cur;
        f_pre = f_cur;
        x_cur += fabs(s_cur) > delta ? s_cur : (half > 0 ? delta : -delta);
        TRY(f(ctx, x_cur, &f_cur));
    }
    *root = x_cur;
    return FE_BRENT_NO_ROOT;
}
