/*
 * Estimated parameters (fmukf.models.parameters): the transforms theta = g(zeta), their
 * slope and inverse, the writes that put a member's values in force in event mode, and
 * the propagation and outputs of members grouped by their parameter values.
 */
#include "parameters.h"
#include <math.h>
#include <string.h>
#include "fmu_calls.h"
#include "model.h"
#include "rk.h"

/* theta = g(zeta), fmukf.models.parameters.ParameterTransform.to_physical with the same C
 * library exp; FE_NOT_PD when a value is not finite (the estimate diverged: the Python
 * path raises). */
int fe_physical(const fe_model *m, const double *zeta, double *theta) {
    int j;
    for (j = 0; j < m->np; j++) {
        const double z = zeta[j], lo = m->p_min[j], hi = m->p_max[j];
        double v;
        switch (m->p_kind[j]) {
        case FE_P_MIN: v = lo + exp(z); break;
        case FE_P_MAX: v = hi - exp(z); break;
        case FE_P_LOGIT:
            v = lo + (hi - lo) * (1.0 / (1.0 + exp(-z)));
            if (v < lo) v = lo;
            if (v > hi) v = hi;
            break;
        default: v = z;
        }
        if (!isfinite(v)) return FE_NOT_PD;
        theta[j] = v;
    }
    return FE_OK;
}

/* d theta / d zeta of parameter j at zeta = z (ParameterTransform.derivative) */
double fe_theta_slope(const fe_model *m, int j, double z) {
    const double lo = m->p_min[j], hi = m->p_max[j];
    switch (m->p_kind[j]) {
    case FE_P_MIN: return exp(z);
    case FE_P_MAX: return -exp(z);
    case FE_P_LOGIT: {
        const double s = 1.0 / (1.0 + exp(-z));
        return (hi - lo) * s * (1.0 - s);
    }
    default: return 1.0;
    }
}

/* zeta = g^-1(theta) of parameter j; NaN unless theta lies strictly inside its bounds */
double fe_theta_inverse(const fe_model *m, int j, double th) {
    const double lo = m->p_min[j], hi = m->p_max[j];
    switch (m->p_kind[j]) {
    case FE_P_MIN: return th > lo ? log(th - lo) : NAN;
    case FE_P_MAX: return th < hi ? log(hi - th) : NAN;
    case FE_P_LOGIT: {
        const double p = (th - lo) / (hi - lo);
        return th > lo && th < hi ? log(p / (1.0 - p)) : NAN;
    }
    default: return th;
    }
}

static int same_values(int n, const double *a, const double *b) {
    int j;
    for (j = 0; j < n; j++)
        if (!(a[j] == b[j])) return 0;
    return 1;
}

/* Put theta in force as fmukf.models.fmu_me.FmuMEModel._apply_parameters does: event mode,
 * SetReal, the discrete-state iteration, continuous-time mode. A termination request (or
 * no convergence) returns FE_NOT_PD: the Python path reruns the step and raises it. */
static int put_parameters(fe_model *m, const double *theta, int member) {
    int j, stop;
    for (j = 0; j < m->np; j++) m->p_force[j] = NAN;
    TRY(fe_mode_call(m, FN_ENTER_EVENT));
    TRY(fe_reals(m, 1, m->p_vr, m->np, (double *)theta, member));
    m->p_writes++;
    for (j = 0; j < m->np; j++) {
        if (theta[j] < m->p_lo[j]) m->p_lo[j] = theta[j];
        if (theta[j] > m->p_hi[j]) m->p_hi[j] = theta[j];
    }
    TRY(fe_discrete_iteration(m, &stop));
    TRY(fe_mode_call(m, FN_ENTER_CONTINUOUS));
    if (stop) { m->err_kind = FE_NOT_PD; return FE_NOT_PD; }
    memcpy(m->p_force, theta, sizeof(double) * m->np);
    return FE_OK;
}

/* put_parameters, or nothing when the FMU holds theta already */
static int write_parameters(fe_model *m, const double *theta, int member) {
    if (same_values(m->np, theta, m->p_force)) return FE_OK;
    return put_parameters(m, theta, member);
}

int fe_parameters_restored(fe_model *m, int member) {
    double theta[m->np > 0 ? m->np : 1];
    if (m->np == 0) return FE_OK;
    memcpy(theta, m->p_force, sizeof(double) * m->np);
    return put_parameters(m, theta, member);
}

/* theta at the parameter part of x (dim) put in force. */
int fe_parameters_of(fe_model *m, const double *x) {
    double theta[m->np > 0 ? m->np : 1];
    if (m->np == 0) return FE_OK;
    if (fe_physical(m, x + m->nx, theta)) { m->err_kind = FE_NOT_PD; return FE_NOT_PD; }
    return write_parameters(m, theta, -1);
}

/* The rows of X (N x dim) grouped by their parameter values, as
 * fmukf.models.fmu_plant.FmuPlant._grouped (one write per distinct value, the values the
 * FMU holds first; the results do not depend on the order): theta (N x np) their values,
 * order (N) the rows group after group, start (groups + 1) where each group begins.
 * Returns the number of groups, or -1 when a value is not finite. */
static int group_rows(const fe_model *m, const double *X, int N, double *theta, int *order,
                      int *start) {
    const int n = fe_dim(m), np_ = m->np;
    int done[N > 0 ? N : 1];
    int i, g = 0, placed = 0;
    for (i = 0; i < N; i++) {
        if (fe_physical(m, X + (size_t)i * n + m->nx, theta + (size_t)i * np_)) return -1;
        done[i] = 0;
    }
    while (placed < N) {
        int lead = -1;
        if (g == 0)
            for (i = 0; i < N && lead < 0; i++)
                if (same_values(np_, theta + (size_t)i * np_, m->p_force)) lead = i;
        for (i = 0; i < N && lead < 0; i++)
            if (!done[i]) lead = i;
        start[g++] = placed;
        for (i = lead; i < N; i++)
            if (!done[i] && same_values(np_, theta + (size_t)i * np_, theta + (size_t)lead * np_)) {
                done[i] = 1;
                order[placed++] = i;
            }
    }
    start[g] = placed;
    return g;
}

/* Per group of equal parameter values (group_rows), those values in force and the group's
 * plant states gathered: Y == NULL: X (N x dim) from t0 to t1 in place through
 * fe_rk_propagate (K, Xi, acc its scratch for N rows), the parameter part a random walk
 * (unchanged: its noise is in Q); else Y[i] = h(X[i], u, t0) (the inputs already set). */
static int run_members(fe_model *m, double *X, int N, double t0, double t1, double *K,
                       double *Xi, double *acc, double *Y) {
    const int n = fe_dim(m), nx = m->nx, ny = m->ny;
    int order[N > 0 ? N : 1], start[N + 1];
    double *theta, *G, *Yg;
    int g, q, r;
    if (!(theta = fe_pscratch(m, (size_t)N * (m->np + nx + ny)))) return FE_NOMEM;
    G = theta + (size_t)N * m->np;
    Yg = G + (size_t)N * nx;
    if ((g = group_rows(m, X, N, theta, order, start)) < 0) {
        m->err_kind = FE_NOT_PD;
        return FE_NOT_PD;
    }
    for (q = 0; q < g; q++) {
        const int a = start[q], c = start[q + 1] - a;
        for (r = 0; r < c; r++)
            memcpy(G + (size_t)r * nx, X + (size_t)order[a + r] * n, nx * sizeof(double));
        TRY(write_parameters(m, theta + (size_t)order[a] * m->np, N > 1 ? order[a] : -1));
        if (Y) {
            TRY(fe_output_batch(m, t0, G, c, Yg));
            for (r = 0; r < c; r++)
                memcpy(Y + (size_t)order[a + r] * ny, Yg + (size_t)r * ny, ny * sizeof(double));
        } else {
            TRY(fe_rk_propagate(m, G, c, t0, t1, K, Xi, acc));
            for (r = 0; r < c; r++)
                memcpy(X + (size_t)order[a + r] * n, G + (size_t)r * nx, nx * sizeof(double));
        }
    }
    return FE_OK;
}

/* X (N x dim) from t0 to t1 in place, each member with its own parameter values. */
int fe_propagate_members(fe_model *m, double *X, int N, double t0, double t1, double *K,
                         double *Xi, double *acc) {
    if (m->np == 0) return fe_rk_propagate(m, X, N, t0, t1, K, Xi, acc);
    return run_members(m, X, N, t0, t1, K, Xi, acc, NULL);
}

/* Y[i] = h(X[i], u, t) for X (N x dim), each member with its own parameter values; the
 * inputs are already set. */
int fe_output_members(fe_model *m, double t, const double *X, int N, double *Y) {
    if (m->np == 0) return fe_output_batch(m, t, X, N, Y);
    return run_members(m, (double *)X, N, t, t, NULL, NULL, NULL, Y);
}
