/*
 * fmukf's compiled core: whole filter steps on a Model Exchange FMU.
 *
 * One step of a UKF, SR-UKF, EKF or SR-EKF (predict or update) runs here with no
 * Python between FMI calls: the sigma points (or finite-difference columns, or
 * sensitivity seeds) go through every stage of an explicit Runge-Kutta method by
 * the FMU's own C functions, then the step's linear algebra (Cholesky, triangular
 * solves, Householder QR, rank-one updates) forms the next estimate. The
 * arithmetic mirrors fmukf's Python filters operation by operation (same
 * sub-steps, same stage sums, same symmetrization), so both agree to rounding.
 *
 * All matrices are dense, row-major. Lower Cholesky factors: P = L L^T.
 *
 * Return codes (fe_model.err_kind holds the same):
 *   FE_OK        the outputs are written
 *   FE_FMI       an FMI call failed: err_fn, err_status, err_time, err_member and
 *                err_state say which, when and where (the Python face raises it
 *                through the FMU instance's error choke point)
 *   FE_NOT_PD    a covariance lost positive definiteness, or a state became
 *                non-finite: nothing is written; the caller reruns the step on
 *                the Python path, which raises or repairs exactly as it always does
 *   FE_NOMEM     out of memory
 *
 * Compile with -ffp-contract=off: fused multiply-adds would change the rounding
 * against the Python reference.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#if defined(_WIN32)
#define FE_API __declspec(dllexport)
#else
#define FE_API __attribute__((visibility("default")))
#endif

#define FE_OK 0
#define FE_FMI 1
#define FE_NOT_PD 2
#define FE_NOMEM 3

/* err_fn: which FMI function failed */
#define FN_SET_TIME 0
#define FN_SET_STATES 1
#define FN_GET_DERIVATIVES 2
#define FN_SET_REAL 3
#define FN_GET_REAL 4
#define FN_DIRECTIONAL 5
#define FN_ENTER_EVENT 6
#define FN_DISCRETE 7
#define FN_ENTER_CONTINUOUS 8
#define FN_COUNT 9

typedef int (*set_time_t)(void *, double);
typedef int (*set_states_t)(void *, const double *, size_t);
typedef int (*get_der_t)(void *, double *, size_t);
typedef int (*real2_t)(void *, const unsigned *, size_t, double *);
typedef int (*real3_t)(void *, const unsigned *, size_t, double *, size_t);
typedef int (*dd2_t)(void *, const unsigned *, size_t, const unsigned *, size_t, const double *,
                     double *);
typedef int (*mode_t_)(void *);
typedef struct { int new_discrete, terminate, nominals, values, next_defined; double next; }
    fe_event_info2;   /* fmi2EventInfo: fmi2Boolean is int */
typedef int (*discrete2_t)(void *, fe_event_info2 *);
typedef int (*discrete3_t)(void *, _Bool *, _Bool *, _Bool *, _Bool *, _Bool *, double *);
typedef int (*dd3_t)(void *, const unsigned *, size_t, const unsigned *, size_t, const double *,
                     size_t, double *, size_t);

/* The FMU, its variables and the integrator; filled in by the Python face. */
typedef struct {
    int fmi3;
    int nx, nu, ny;
    void *instance;
    void *set_time, *set_states, *get_der, *set_real, *get_real, *get_dd;
    const unsigned *u_vr, *y_vr, *x_vr, *dx_vr;
    int stages;
    const double *A, *b, *c;  /* Butcher tableau, A row-major stages x stages */
    double step;              /* nominal step; <= 0: one step per interval */
    const double *lower, *upper;
    int has_bounds;
    const double *nominals;
    /* what went wrong */
    int err_kind, err_fn, err_status, err_member;
    double err_time;
    double *err_state;        /* nx */
    long long n_calls;
    /* scratch */
    double *work;
    size_t work_cap, work_used;
    double t_now;             /* last time set */
    /* the isolation breadcrumb (fmukf.isolation.breadcrumb): before each FMI call its
     * code goes to *crumb_fn, and each time set to *crumb_time; NULL: none */
    int *crumb_fn;
    double *crumb_time;
    int crumb_code[FN_COUNT]; /* per FN_*: "fe_run (compiled filter): fmi2GetDerivatives" */
    /* estimated parameters (fmukf.models.parameters): np of them follow the nx plant states
     * in every filter vector as unconstrained zeta_j, theta_j = g_j(zeta_j) by p_kind[j]
     * (FE_P_*), written through SetReal at p_vr in event mode (Model Exchange takes a
     * tunable parameter there). The filter's dimension is nx + np. */
    int np;
    const unsigned *p_vr;
    const int *p_kind;
    const double *p_min, *p_max;
    double *p_force;          /* np: the values the FMU holds (NaN: unknown) */
    double *p_lo, *p_hi;      /* np: the lowest and highest value written */
    long long p_writes;       /* parameter writes (event-mode entries) */
    void *enter_event, *discrete, *enter_continuous;
    double *pwork;            /* scratch of the per-member parameter groups */
    size_t pwork_cap;
} fe_model;

#define FE_P_IDENTITY 0
#define FE_P_MIN 1            /* theta = min + exp(zeta) */
#define FE_P_MAX 2            /* theta = max - exp(zeta) */
#define FE_P_LOGIT 3          /* theta = min + (max - min) / (1 + exp(-zeta)) */

/* The filter's dimension: the plant's states and the estimated parameters. */
static int dim(const fe_model *m) { return m->nx + m->np; }

#define CRUMB(m, fn) do { if ((m)->crumb_fn) *(m)->crumb_fn = (m)->crumb_code[fn]; } while (0)

/* ---- scratch memory ------------------------------------------------------ */

static int arena(fe_model *m, size_t n) {
    if (n > m->work_cap) {
        double *w = (double *)realloc(m->work, n * sizeof(double));
        if (!w) { m->err_kind = FE_NOMEM; return FE_NOMEM; }
        m->work = w;
        m->work_cap = n;
    }
    m->work_used = 0;
    return FE_OK;
}

/* n doubles of the arena reserved by the last arena(); with -DFE_CHECK_ARENA (the sanitizer
 * build, tests/sanitize.sh) taking more than was reserved aborts, which ASan alone misses
 * inside the one allocation. */
static double *take(fe_model *m, size_t n) {
    double *p = m->work + m->work_used;
    m->work_used += n;
#ifdef FE_CHECK_ARENA
    if (m->work_used > m->work_cap) abort();
#endif
    return p;
}

FE_API void fe_release(fe_model *m) {
    free(m->work);
    m->work = NULL;
    m->work_cap = 0;
    free(m->pwork);
    m->pwork = NULL;
    m->pwork_cap = 0;
}

/* ---- FMU calls ------------------------------------------------------------ */

static int fmi_fail(fe_model *m, int fn, int status, int member, const double *x) {
    m->err_kind = FE_FMI;
    m->err_fn = fn;
    m->err_status = status;
    m->err_member = member;
    m->err_time = m->t_now;
    if (x) memcpy(m->err_state, x, sizeof(double) * m->nx);
    return FE_FMI;
}

static int set_time(fe_model *m, double t) {
    int s;
    CRUMB(m, FN_SET_TIME);
    if (m->crumb_time) *m->crumb_time = t;
    s = ((set_time_t)m->set_time)(m->instance, t);
    m->t_now = t;
    m->n_calls++;
    return s > 1 ? fmi_fail(m, FN_SET_TIME, s, -1, NULL) : FE_OK;
}

static int set_states(fe_model *m, const double *x, int member) {
    int s;
    CRUMB(m, FN_SET_STATES);
    s = ((set_states_t)m->set_states)(m->instance, x, (size_t)m->nx);
    m->n_calls++;
    memcpy(m->err_state, x, sizeof(double) * m->nx);
    return s > 1 ? fmi_fail(m, FN_SET_STATES, s, member, x) : FE_OK;
}

static int get_der(fe_model *m, double *dx, int member, const double *x) {
    int s;
    CRUMB(m, FN_GET_DERIVATIVES);
    s = ((get_der_t)m->get_der)(m->instance, dx, (size_t)m->nx);
    m->n_calls++;
    return s > 1 ? fmi_fail(m, FN_GET_DERIVATIVES, s, member, x) : FE_OK;
}

static int reals(fe_model *m, int set, const unsigned *vr, int n, double *v, int member) {
    int s;
    if (n == 0) return FE_OK;
    void *fn = set ? m->set_real : m->get_real;
    CRUMB(m, set ? FN_SET_REAL : FN_GET_REAL);
    if (m->fmi3) s = ((real3_t)fn)(m->instance, vr, (size_t)n, v, (size_t)n);
    else s = ((real2_t)fn)(m->instance, vr, (size_t)n, v);
    m->n_calls++;
    return s > 1 ? fmi_fail(m, set ? FN_SET_REAL : FN_GET_REAL, s, member, NULL) : FE_OK;
}

/* sens = d(unknowns)/d(knowns) . seed */
static int directional(fe_model *m, const unsigned *unk, int nunk, const unsigned *kn, int nkn,
                       const double *seed, double *sens) {
    int s;
    CRUMB(m, FN_DIRECTIONAL);
    if (m->fmi3)
        s = ((dd3_t)m->get_dd)(m->instance, unk, (size_t)nunk, kn, (size_t)nkn, seed, (size_t)nkn,
                               sens, (size_t)nunk);
    else
        s = ((dd2_t)m->get_dd)(m->instance, unk, (size_t)nunk, kn, (size_t)nkn, seed, sens);
    m->n_calls++;
    return s > 1 ? fmi_fail(m, FN_DIRECTIONAL, s, -1, NULL) : FE_OK;
}

#define TRY(expr) do { int rc_ = (expr); if (rc_) return rc_; } while (0)

/* out[i] = f(t, X[i]) for N rows */
static int rhs_batch(fe_model *m, double t, const double *X, int N, double *out) {
    int i, nx = m->nx;
    TRY(set_time(m, t));
    for (i = 0; i < N; i++) {
        int member = N > 1 ? i : -1;
        TRY(set_states(m, X + (size_t)i * nx, member));
        TRY(get_der(m, out + (size_t)i * nx, member, X + (size_t)i * nx));
    }
    return FE_OK;
}

/* Y[i] = h(X[i], u, t); the inputs are already set. */
static int output_batch(fe_model *m, double t, const double *X, int N, double *Y) {
    int i;
    TRY(set_time(m, t));
    for (i = 0; i < N; i++) {
        TRY(set_states(m, X + (size_t)i * m->nx, N > 1 ? i : -1));
        TRY(reals(m, 0, m->y_vr, m->ny, Y + (size_t)i * m->ny, N > 1 ? i : -1));
    }
    return FE_OK;
}

static int all_finite(const double *x, size_t n) {
    size_t i;
    for (i = 0; i < n; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

/* ---- explicit Runge-Kutta ------------------------------------------------ */

static int n_substeps(const fe_model *m, double t0, double t1) {
    if (!(m->step > 0.0)) return 1;
    double n = ceil((t1 - t0) / m->step - 1e-9);
    return n < 1.0 ? 1 : (int)n;
}

static double substep_time(double t0, double t1, int n, int k) {
    return k == n ? t1 : t0 + (t1 - t0) / n * (double)k;
}

/* X (N x nx) from t0 to t1 in place; scratch K (stages x N x nx) and Xi (N x nx). */
static int rk_propagate(fe_model *m, double *X, int N, double t0, double t1, double *K,
                        double *Xi, double *acc) {
    const int nx = m->nx, s = m->stages, n = n_substeps(m, t0, t1);
    const size_t len = (size_t)N * nx;
    int k, i, j;
    size_t e;
    for (k = 0; k < n; k++) {
        const double t = substep_time(t0, t1, n, k);
        const double h = substep_time(t0, t1, n, k + 1) - t;
        int first = 1;
        for (i = 0; i < s; i++) {
            memcpy(Xi, X, len * sizeof(double));
            for (j = 0; j < i; j++) {
                const double a = m->A[i * s + j];
                if (a != 0.0) {
                    const double ha = h * a, *Kj = K + (size_t)j * len;
                    for (e = 0; e < len; e++) Xi[e] = Xi[e] + ha * Kj[e];
                }
            }
            TRY(rhs_batch(m, t + m->c[i] * h, Xi, N, K + (size_t)i * len));
        }
        for (i = 0; i < s; i++) {
            const double bi = m->b[i], *Ki = K + (size_t)i * len;
            if (bi == 0.0) continue;
            if (first) { for (e = 0; e < len; e++) acc[e] = bi * Ki[e]; first = 0; }
            else for (e = 0; e < len; e++) acc[e] = acc[e] + bi * Ki[e];
        }
        for (e = 0; e < len; e++) acc[e] = X[e] + h * acc[e];
        if (!all_finite(acc, len)) { m->err_kind = FE_NOT_PD; return FE_NOT_PD; }
        memcpy(X, acc, len * sizeof(double));
    }
    return FE_OK;
}

static size_t rk_scratch(const fe_model *m, int N) {
    return (size_t)(m->stages + 2) * N * dim(m);
}

/* ---- estimated parameters --------------------------------------------------- */

/* theta = g(zeta), fmukf.models.parameters.ParameterTransform.to_physical with the same C
 * library exp; FE_NOT_PD when a value is not finite (the estimate diverged: the Python
 * path raises). */
static int physical(const fe_model *m, const double *zeta, double *theta) {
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

static int mode_call(fe_model *m, int fn) {
    int s;
    CRUMB(m, fn);
    s = ((mode_t_)(fn == FN_ENTER_EVENT ? m->enter_event : m->enter_continuous))(m->instance);
    m->n_calls++;
    return s > 1 ? fmi_fail(m, fn, s, -1, NULL) : FE_OK;
}

/* The discrete-state iteration of FmuInstance.event_iteration (at most 100 calls);
 * *stop: the FMU asked to terminate, or the iteration did not converge. */
static int discrete_iteration(fe_model *m, int *stop) {
    int it, s, need = 0;
    *stop = 0;
    for (it = 0; it < 100; it++) {
        CRUMB(m, FN_DISCRETE);
        if (m->fmi3) {
            _Bool a = 0, b = 0, c = 0, d = 0, e = 0;
            double t_next = 0.0;
            s = ((discrete3_t)m->discrete)(m->instance, &a, &b, &c, &d, &e, &t_next);
            need = a;
            *stop = b;
        } else {
            fe_event_info2 info = {0, 0, 0, 0, 0, 0.0};
            s = ((discrete2_t)m->discrete)(m->instance, &info);
            need = info.new_discrete;
            *stop = info.terminate;
        }
        m->n_calls++;
        if (s > 1) return fmi_fail(m, FN_DISCRETE, s, -1, NULL);
        if (*stop || !need) return FE_OK;
    }
    *stop = 1;
    return FE_OK;
}

static int same_values(int n, const double *a, const double *b) {
    int j;
    for (j = 0; j < n; j++)
        if (!(a[j] == b[j])) return 0;
    return 1;
}

/* Put theta in force as fmukf.models.fmu_me.FmuMEModel._apply_parameters does: nothing
 * when the FMU holds it already, else event mode, SetReal, the discrete-state iteration,
 * continuous-time mode. A termination request (or no convergence) returns FE_NOT_PD: the
 * Python path reruns the step and raises it. */
static int write_parameters(fe_model *m, const double *theta, int member) {
    int j, stop;
    if (same_values(m->np, theta, m->p_force)) return FE_OK;
    for (j = 0; j < m->np; j++) m->p_force[j] = NAN;
    TRY(mode_call(m, FN_ENTER_EVENT));
    TRY(reals(m, 1, m->p_vr, m->np, (double *)theta, member));
    m->p_writes++;
    for (j = 0; j < m->np; j++) {
        if (theta[j] < m->p_lo[j]) m->p_lo[j] = theta[j];
        if (theta[j] > m->p_hi[j]) m->p_hi[j] = theta[j];
    }
    TRY(discrete_iteration(m, &stop));
    TRY(mode_call(m, FN_ENTER_CONTINUOUS));
    if (stop) { m->err_kind = FE_NOT_PD; return FE_NOT_PD; }
    memcpy(m->p_force, theta, sizeof(double) * m->np);
    return FE_OK;
}

/* theta at the parameter part of x (dim) put in force. */
static int parameters_of(fe_model *m, const double *x) {
    double theta[m->np > 0 ? m->np : 1];
    if (m->np == 0) return FE_OK;
    if (physical(m, x + m->nx, theta)) { m->err_kind = FE_NOT_PD; return FE_NOT_PD; }
    return write_parameters(m, theta, -1);
}

/* The rows of X (N x dim) grouped by their parameter values, as
 * fmukf.models.fmu_plant.FmuPlant._grouped (one write per distinct value, the values the
 * FMU holds first; the results do not depend on the order): theta (N x np) their values,
 * order (N) the rows group after group, start (groups + 1) where each group begins.
 * Returns the number of groups, or -1 when a value is not finite. */
static int group_rows(const fe_model *m, const double *X, int N, double *theta, int *order,
                      int *start) {
    const int n = dim(m), np_ = m->np;
    int done[N > 0 ? N : 1];
    int i, g = 0, placed = 0;
    for (i = 0; i < N; i++) {
        if (physical(m, X + (size_t)i * n + m->nx, theta + (size_t)i * np_)) return -1;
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

static double *pscratch(fe_model *m, size_t n) {
    if (n > m->pwork_cap) {
        double *w = (double *)realloc(m->pwork, n * sizeof(double));
        if (!w) { m->err_kind = FE_NOMEM; return NULL; }
        m->pwork = w;
        m->pwork_cap = n;
    }
    return m->pwork;
}

/* Per group of equal parameter values (group_rows), those values in force and the group's
 * plant states gathered: Y == NULL: X (N x dim) from t0 to t1 in place through rk_propagate
 * (K, Xi, acc its scratch for N rows), the parameter part a random walk (unchanged: its
 * noise is in Q); else Y[i] = h(X[i], u, t0) (the inputs already set). */
static int run_members(fe_model *m, double *X, int N, double t0, double t1, double *K,
                       double *Xi, double *acc, double *Y) {
    const int n = dim(m), nx = m->nx, ny = m->ny;
    int order[N > 0 ? N : 1], start[N + 1];
    double *theta, *G, *Yg;
    int g, q, r;
    if (!(theta = pscratch(m, (size_t)N * (m->np + nx + ny)))) return FE_NOMEM;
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
            TRY(output_batch(m, t0, G, c, Yg));
            for (r = 0; r < c; r++)
                memcpy(Y + (size_t)order[a + r] * ny, Yg + (size_t)r * ny, ny * sizeof(double));
        } else {
            TRY(rk_propagate(m, G, c, t0, t1, K, Xi, acc));
            for (r = 0; r < c; r++)
                memcpy(X + (size_t)order[a + r] * n, G + (size_t)r * nx, nx * sizeof(double));
        }
    }
    return FE_OK;
}

/* X (N x dim) from t0 to t1 in place, each member with its own parameter values. */
static int propagate_members(fe_model *m, double *X, int N, double t0, double t1, double *K,
                             double *Xi, double *acc) {
    if (m->np == 0) return rk_propagate(m, X, N, t0, t1, K, Xi, acc);
    return run_members(m, X, N, t0, t1, K, Xi, acc, NULL);
}

/* Y[i] = h(X[i], u, t) for X (N x dim), each member with its own parameter values; the
 * inputs are already set. */
static int output_members(fe_model *m, double t, const double *X, int N, double *Y) {
    if (m->np == 0) return output_batch(m, t, X, N, Y);
    return run_members(m, (double *)X, N, t, t, NULL, NULL, NULL, Y);
}

static void matmul(int r, int k, int c, const double *A, const double *B, double *C);

/* x (nx) and Phi = dx1/dx0 (nx x nx) over [t0, t1]: the exact derivative of the RK map,
 *   dX_i = Phi + h sum_j a_ij dK_j,  dK_i = J(t_i, X_i) dX_i,  Phi1 = Phi + h sum b_i dK_i,
 * with J from one directional derivative per column (unit seeds: an FMU that evaluates
 * only the requested column makes each cheap) and the product skipping J's zeros. */
static int rk_sensitivity(fe_model *m, double *x, double *Phi, double t0, double t1,
                          double *scratch) {
    const int nx = m->nx, s = m->stages, n = n_substeps(m, t0, t1);
    const size_t nn = (size_t)nx * nx;
    double *K = scratch, *dK = K + (size_t)s * nx, *Xi = dK + (size_t)s * nn;
    double *dXi = Xi + nx, *acc = dXi + nn, *dacc = acc + nx, *col = dacc + nn;
    double *sens = col + nx, *J = sens + nx;
    int k, i, j, q;
    size_t e;
    for (k = 0; k < n; k++) {
        const double t = substep_time(t0, t1, n, k);
        const double h = substep_time(t0, t1, n, k + 1) - t;
        int first = 1;
        for (i = 0; i < s; i++) {
            double *dKi = dK + (size_t)i * nn;
            const double ti = t + m->c[i] * h;
            memcpy(Xi, x, nx * sizeof(double));
            memcpy(dXi, Phi, nn * sizeof(double));
            for (j = 0; j < i; j++) {
                const double a = m->A[i * s + j];
                if (a != 0.0) {
                    const double ha = h * a;
                    for (e = 0; e < (size_t)nx; e++) Xi[e] = Xi[e] + ha * K[(size_t)j * nx + e];
                    for (e = 0; e < nn; e++) dXi[e] = dXi[e] + ha * dK[(size_t)j * nn + e];
                }
            }
            TRY(rhs_batch(m, ti, Xi, 1, K + (size_t)i * nx));
            TRY(set_time(m, ti));
            TRY(set_states(m, Xi, -1));
            for (e = 0; e < (size_t)nx; e++) col[e] = 0.0;
            for (q = 0; q < nx; q++) {  /* column q of J */
                if (q) col[q - 1] = 0.0;
                col[q] = 1.0;
                TRY(directional(m, m->dx_vr, nx, m->x_vr, nx, col, sens));
                for (e = 0; e < (size_t)nx; e++) J[e * nx + q] = sens[e];
            }
            matmul(nx, nx, nx, J, dXi, dKi);
        }
        for (i = 0; i < s; i++) {
            const double bi = m->b[i];
            if (bi == 0.0) continue;
            if (first) {
                for (e = 0; e < (size_t)nx; e++) acc[e] = bi * K[(size_t)i * nx + e];
                for (e = 0; e < nn; e++) dacc[e] = bi * dK[(size_t)i * nn + e];
                first = 0;
            } else {
                for (e = 0; e < (size_t)nx; e++) acc[e] = acc[e] + bi * K[(size_t)i * nx + e];
                for (e = 0; e < nn; e++) dacc[e] = dacc[e] + bi * dK[(size_t)i * nn + e];
            }
        }
        for (e = 0; e < (size_t)nx; e++) acc[e] = x[e] + h * acc[e];
        for (e = 0; e < nn; e++) dacc[e] = Phi[e] + h * dacc[e];
        if (!all_finite(acc, nx) || !all_finite(dacc, nn)) { m->err_kind = FE_NOT_PD; return FE_NOT_PD; }
        memcpy(x, acc, nx * sizeof(double));
        memcpy(Phi, dacc, nn * sizeof(double));
    }
    return FE_OK;
}

static size_t sens_scratch(const fe_model *m) {
    const size_t nx = (size_t)m->nx, nn = nx * nx;
    return (size_t)m->stages * (nx + nn) + 3 * (nx + nn) + 2 * nx + 4;
}

/* ---- dense linear algebra ------------------------------------------------- */

/* Lower L with A = L L^T (A n x n, read only); nonzero if A is not positive definite. */
static int chol(int n, const double *A, double *L) {
    int i, j, k;
    memset(L, 0, sizeof(double) * n * n);
    for (j = 0; j < n; j++) {
        double d = A[j * n + j];
        for (k = 0; k < j; k++) d -= L[j * n + k] * L[j * n + k];
        if (!(d > 0.0) || !isfinite(d)) return FE_NOT_PD;
        d = sqrt(d);
        L[j * n + j] = d;
        for (i = j + 1; i < n; i++) {
            double v = A[i * n + j];
            for (k = 0; k < j; k++) v -= L[i * n + k] * L[j * n + k];
            L[i * n + j] = v / d;
        }
    }
    return FE_OK;
}

/* x := L^-1 x (forward substitution) */
static void solve_lower(int n, const double *L, double *x) {
    int i, k;
    for (i = 0; i < n; i++) {
        double v = x[i];
        for (k = 0; k < i; k++) v -= L[i * n + k] * x[k];
        x[i] = v / L[i * n + i];
    }
}

/* x := L^-T x (back substitution with the transpose) */
static void solve_lower_t(int n, const double *L, double *x) {
    int i, k;
    for (i = n - 1; i >= 0; i--) {
        double v = x[i];
        for (k = i + 1; k < n; k++) v -= L[k * n + i] * x[k];
        x[i] = v / L[i * n + i];
    }
}

static void symmetrize(int n, double *P) {
    int i, j;
    for (i = 0; i < n; i++)
        for (j = i + 1; j < n; j++) {
            double v = 0.5 * (P[i * n + j] + P[j * n + i]);
            P[i * n + j] = P[j * n + i] = v;
        }
}

/* C (r x c) = A (r x k) B (k x c) */
static void matmul(int r, int k, int c, const double *A, const double *B, double *C) {
    int i, j, q;
    for (i = 0; i < r; i++) {
        double *Ci = C + (size_t)i * c;
        for (j = 0; j < c; j++) Ci[j] = 0.0;
        for (q = 0; q < k; q++) {
            const double a = A[(size_t)i * k + q], *Bq = B + (size_t)q * c;
            if (a == 0.0) continue;
            for (j = 0; j < c; j++) Ci[j] += a * Bq[j];
        }
    }
}

/* C (r x c) = A (r x k) B^T (B c x k) */
static void matmul_bt(int r, int k, int c, const double *A, const double *B, double *C) {
    int i, j, q;
    for (i = 0; i < r; i++)
        for (j = 0; j < c; j++) {
            double v = 0.0;
            for (q = 0; q < k; q++) v += A[(size_t)i * k + q] * B[(size_t)j * k + q];
            C[(size_t)i * c + j] = v;
        }
}

/* Lower L (n x n, non-negative diagonal) with L L^T = A A^T for A (n x p), by Householder
 * QR of A^T (Golub & Van Loan, Matrix Computations, 4th ed., alg. 5.2.1) done on the rows
 * of A: reflections from the right zero A's upper triangle row by row. W: n x p scratch. */
static void tria(int n, int p, const double *A, double *L, double *W) {
    int i, j, k;
    memcpy(W, A, sizeof(double) * n * p);
    for (k = 0; k < n && k < p; k++) {
        double *r = W + (size_t)k * p, norm2 = 0.0, alpha, v0, beta;
        for (j = k; j < p; j++) norm2 += r[j] * r[j];
        if (norm2 == 0.0) continue;
        alpha = r[k] >= 0.0 ? -sqrt(norm2) : sqrt(norm2);
        v0 = r[k] - alpha;  /* v = (v0, r[k+1..]) ; H = I - 2 v v^T / (v^T v) */
        beta = norm2 - r[k] * r[k] + v0 * v0;
        for (i = k + 1; i < n; i++) {
            double *ri = W + (size_t)i * p, d = ri[k] * v0;
            for (j = k + 1; j < p; j++) d += ri[j] * r[j];
            d = 2.0 * d / beta;
            ri[k] -= d * v0;
            for (j = k + 1; j < p; j++) ri[j] -= d * r[j];
        }
        r[k] = alpha;
        for (j = k + 1; j < p; j++) r[j] = 0.0;
    }
    memset(L, 0, sizeof(double) * n * n);
    for (i = 0; i < n; i++)
        for (j = 0; j <= i && j < p; j++) L[i * n + j] = W[(size_t)i * p + j];
    for (j = 0; j < n; j++)
        if (L[j * n + j] < 0.0)
            for (i = j; i < n; i++) L[i * n + j] = -L[i * n + j];
}

/* L := chol(L L^T + sign v v^T), the rotation sweep of fmukf.filters.linalg.chol_rank_one */
static int rank_one(int n, double *L, double *x, double sign) {
    int k, i;
    for (k = 0; k < n; k++) {
        const double Lkk = L[k * n + k];
        const double r2 = Lkk * Lkk + sign * x[k] * x[k];
        double r, c, s;
        if (!(r2 > 0.0)) return FE_NOT_PD;
        r = sqrt(r2);
        c = r / Lkk;
        s = x[k] / Lkk;
        L[k * n + k] = r;
        for (i = k + 1; i < n; i++) {
            L[i * n + k] = (L[i * n + k] + sign * s * x[i]) / c;
            x[i] = c * x[i] - s * L[i * n + k];
        }
    }
    return FE_OK;
}

/* A square-root factor must be finite with a positive diagonal. */
static int check_chol(int n, const double *L) {
    int i;
    if (!all_finite(L, (size_t)n * n)) return FE_NOT_PD;
    for (i = 0; i < n; i++)
        if (!(L[i * n + i] > 0.0)) return FE_NOT_PD;
    return FE_OK;
}

/* ---- filter pieces --------------------------------------------------------- */

static void clip_points(const fe_model *m, double *X, int N) {
    const int n = dim(m);
    int i, j;
    if (!m->has_bounds) return;
    for (i = 0; i < N; i++)
        for (j = 0; j < n; j++) {
            double *v = X + (size_t)i * n + j;
            if (*v < m->lower[j]) *v = m->lower[j];
            if (*v > m->upper[j]) *v = m->upper[j];
        }
}

/* Merwe sigma points X (2n+1 x n) from mean and L: X_0 = x, X_i = x +/- gamma L[:, i-1]. */
static void sigma_points(const fe_model *m, const double *mean, const double *L, double gamma,
                         double *X) {
    const int n = dim(m);
    int i, j;
    memcpy(X, mean, n * sizeof(double));
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            const double d = gamma * L[j * n + i];
            X[(size_t)(1 + i) * n + j] = mean[j] + d;
            X[(size_t)(1 + n + i) * n + j] = mean[j] - d;
        }
}

/* The moments of MerweScaledSigmaPoints.centered_moments over N rows of Y (N x c), centered
 * on the first point: dm = sum_(k >= 1) W_k (Y_k - Y_0), mean = Y_0 + dm and
 * D_k = (Y_k - Y_0) - dm. D may be Y itself (overwritten, row 0 last). */
static void centered_moments(int N, int c, const double *W, const double *Y, double *mean,
                             double *D) {
    int k, j;
    for (j = 0; j < c; j++) {
        double v = 0.0;
        for (k = 1; k < N; k++) v += W[k] * (Y[(size_t)k * c + j] - Y[j]);
        mean[j] = Y[j] + v;
        for (k = N - 1; k >= 0; k--) D[(size_t)k * c + j] = (Y[(size_t)k * c + j] - Y[j]) - v;
    }
}

/* P (a x b) = sum_k W_k (Da_k Db_k^T), in point order (MerweScaledSigmaPoints.cov_of) */
static void weighted_outer(int N, int a, int b, const double *W, const double *Da,
                           const double *Db, double *P) {
    int k, i, j;
    memset(P, 0, sizeof(double) * a * b);
    for (k = 0; k < N; k++) {
        const double *x = Da + (size_t)k * a, *y = Db + (size_t)k * b;
        for (i = 0; i < a; i++)
            for (j = 0; j < b; j++) P[i * b + j] += W[k] * (x[i] * y[j]);
    }
}

/* L from deviations D (N x n) by the square-root UKF rule:
 * tria([sqrt(Wc_i) D_i (i >= 1), noise_sqrt]), then the i = 0 term as a rank-one update
 * (Wc_0 > 0) or downdate (Wc_0 < 0). */
static int sqrt_from_deviations(fe_model *m, int N, int n, const double *Wc, const double *D,
                                const double *noise_sqrt, double *L) {
    const int p = (N - 1) + n;
    double *A = take(m, (size_t)n * p), *W = take(m, (size_t)n * p), *v = take(m, n);
    int i, k;
    for (i = 0; i < n; i++) {
        for (k = 1; k < N; k++) A[(size_t)i * p + (k - 1)] = sqrt(Wc[k]) * D[(size_t)k * n + i];
        for (k = 0; k < n; k++) A[(size_t)i * p + (N - 1) + k] = noise_sqrt[i * n + k];
    }
    tria(n, p, A, L, W);
    if (Wc[0] != 0.0) {
        const double w = sqrt(fabs(Wc[0]));
        for (i = 0; i < n; i++) v[i] = w * D[i];
        TRY(rank_one(n, L, v, Wc[0] > 0.0 ? 1.0 : -1.0));
    }
    return check_chol(n, L);
}

static size_t sqrt_dev_scratch(int N, int n) {
    return 2 * (size_t)n * ((N - 1) + n) + n;
}

/* Gain K (n x m) = Pxz S^-1 with S = Ls Ls^T: each row k solves Ls Ls^T k^T = Pxz_k^T. */
static void gain(int n, int mm, const double *Pxz, const double *Ls, double *K) {
    int i;
    memcpy(K, Pxz, sizeof(double) * n * mm);
    for (i = 0; i < n; i++) {
        solve_lower(mm, Ls, K + (size_t)i * mm);
        solve_lower_t(mm, Ls, K + (size_t)i * mm);
    }
}

/* The measured outputs' indices, count returned. */
static int measured(int ny, const int *mask, int *idx) {
    int i, mm = 0;
    for (i = 0; i < ny; i++)
        if (mask[i]) idx[mm++] = i;
    return mm;
}

/* nis = |Ls^-1 nu|^2, log det S = 2 sum log diag Ls */
static void nis_logdet(int mm, const double *Ls, const double *nu, double *w, double *out) {
    int i;
    double nis = 0.0, ld = 0.0;
    memcpy(w, nu, sizeof(double) * mm);
    solve_lower(mm, Ls, w);
    for (i = 0; i < mm; i++) { nis += w[i] * w[i]; ld += log(Ls[i * mm + i]); }
    out[0] = nis;
    out[1] = 2.0 * ld;
}

/* The factor of the current estimate: sqrt form holds it, dense form factors P. */
static int factor_of(int n, int sqrt_form, const double *PL, double *L) {
    if (sqrt_form) { memcpy(L, PL, sizeof(double) * n * n); return FE_OK; }
    return chol(n, PL, L);
}

static int failed(fe_model *m, int rc) {
    if (rc == FE_NOT_PD) m->err_kind = FE_NOT_PD;
    return rc;
}

/* ---- outputs ------------------------------------------------------------- */

/* y = h(x, u, t) for one state. */
FE_API int fe_output(fe_model *m, const double *x, const double *u, double t, double *y) {
    m->err_kind = FE_OK;
    TRY(reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    return output_members(m, t, x, 1, y);
}

/* ---- UKF -------------------------------------------------------------------- */

/* The dense UKF factors the covariance twice per predict and twice per update: P for the
 * sigma points, then the result, to check it is positive definite. The check's factor is
 * the next step's sigma-point factor (the same Cholesky of the same matrix, so the same
 * bits), so fe_run hands it on: L_in, when not NULL, is the lower factor of PL (dense form)
 * and spares the first; L_out, when not NULL, receives the factor of PL_out. The public
 * fe_ukf_predict / fe_ukf_update pass NULL for both. */
static int ukf_predict(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                       const double *u, double t0, double t1, const double *Wm,
                       const double *Wc, double gamma, const double *Q, const double *Qs,
                       double *mean_out, double *PL_out, const double *L_in, double *L_out) {
    const int n = dim(m), N = 2 * n + 1;
    double *L, *X, *D, *scratch;
    int i, rc;
    m->err_kind = FE_OK;
    if (arena(m, (size_t)n * n + 2 * (size_t)N * n + rk_scratch(m, N) + sqrt_dev_scratch(N, n)))
        return FE_NOMEM;
    L = take(m, (size_t)n * n);
    X = take(m, (size_t)N * n);
    D = take(m, (size_t)N * n);
    scratch = take(m, rk_scratch(m, N));
    if (L_in && !sqrt_form) memcpy(L, L_in, sizeof(double) * n * n);
    else if ((rc = factor_of(n, sqrt_form, PL, L))) return failed(m, rc);
    sigma_points(m, mean, L, gamma, X);
    clip_points(m, X, N);
    TRY(reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    TRY(failed(m, propagate_members(m, X, N, t0, t1, scratch,
                                    scratch + (size_t)m->stages * N * n,
                                    scratch + (size_t)(m->stages + 1) * N * n)));
    centered_moments(N, n, Wm, X, mean_out, D);
    if (sqrt_form) return failed(m, sqrt_from_deviations(m, N, n, Wc, D, Qs, PL_out));
    weighted_outer(N, n, n, Wc, D, D, PL_out);
    for (i = 0; i < n * n; i++) PL_out[i] += Q[i];
    symmetrize(n, PL_out);
    return failed(m, chol(n, PL_out, L_out ? L_out : L));
}

/* Predict. PL is P (dense) or L (sqrt_form); PL_out likewise. */
FE_API int fe_ukf_predict(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                          const double *u, double t0, double t1, const double *Wm,
                          const double *Wc, double gamma, const double *Q, const double *Qs,
                          double *mean_out, double *PL_out) {
    return ukf_predict(m, mean, PL, sqrt_form, u, t0, t1, Wm, Wc, gamma, Q, Qs, mean_out, PL_out,
                       NULL, NULL);
}

/* The update; L_in and L_out as for ukf_predict. */
static int ukf_update(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                      const double *u, double t, const double *y, const int *mask,
                      const double *Rm, const double *Rs, const double *Wm, const double *Wc,
                      double gamma, double *mean_out, double *PL_out, double *z_out,
                      double *Ls_out, double *stats, const double *L_in, double *L_out) {
    const int n = dim(m), N = 2 * n + 1, ny = m->ny;
    double *L, *X, *Z, *Dx, *Dz, *Pxz, *S, *K, *nu, *w;
    int idx[ny > 0 ? ny : 1];
    int i, j, k, mm, rc;
    m->err_kind = FE_OK;
    mm = measured(ny, mask, idx);
    if (arena(m, 2 * (size_t)n * n + 2 * (size_t)N * n + (size_t)N * ny + (size_t)N * mm
                     + 2 * (size_t)n * mm + (size_t)mm * mm + 2 * (size_t)mm
                     + sqrt_dev_scratch(N, mm) + sqrt_dev_scratch(N + mm, n)
                     + (size_t)n * (N + mm)))
        return FE_NOMEM;
    L = take(m, (size_t)n * n);
    X = take(m, (size_t)N * n);
    Z = take(m, (size_t)N * ny);
    Dx = take(m, (size_t)N * n);
    Dz = take(m, (size_t)N * mm);
    Pxz = take(m, (size_t)n * mm);
    K = take(m, (size_t)n * mm);
    S = take(m, (size_t)mm * mm);
    nu = take(m, mm);
    w = take(m, mm);
    if (L_in && !sqrt_form) memcpy(L, L_in, sizeof(double) * n * n);
    else if ((rc = factor_of(n, sqrt_form, PL, L))) return failed(m, rc);
    sigma_points(m, mean, L, gamma, X);
    clip_points(m, X, N);
    TRY(reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    TRY(output_members(m, t, X, N, Z));
    centered_moments(N, ny, Wm, Z, z_out, Z);  /* Z now holds the deviations */
    for (k = 0; k < N; k++) {
        for (j = 0; j < mm; j++) Dz[(size_t)k * mm + j] = Z[(size_t)k * ny + idx[j]];
        for (j = 0; j < n; j++) Dx[(size_t)k * n + j] = X[(size_t)k * n + j] - mean[j];
    }
    weighted_outer(N, n, mm, Wc, Dx, Dz, Pxz);
    if (sqrt_form) {
        TRY(failed(m, sqrt_from_deviations(m, N, mm, Wc, Dz, Rs, Ls_out)));
    } else {
        weighted_outer(N, mm, mm, Wc, Dz, Dz, S);
        for (i = 0; i < mm * mm; i++) S[i] += Rm[i];
        symmetrize(mm, S);
        TRY(failed(m, chol(mm, S, Ls_out)));
    }
    gain(n, mm, Pxz, Ls_out, K);
    /* issue a per-element innovation gate here: it would drop entries of idx */
    for (j = 0; j < mm; j++) nu[j] = y[idx[j]] - z_out[idx[j]];
    for (i = 0; i < n; i++) {
        double v = 0.0;
        for (j = 0; j < mm; j++) v += K[(size_t)i * mm + j] * nu[j];
        mean_out[i] = mean[i] + v;
    }
    nis_logdet(mm, Ls_out, nu, w, stats);
    if (sqrt_form) {
        /* L+ = tria([sqrt(Wc_i) E_i (i >= 1), K Rs]) then the i = 0 term, E = Dx - Dz K^T */
        double *E = take(m, (size_t)N * n), *KR = take(m, (size_t)n * mm);
        double *A = take(m, (size_t)n * (N - 1 + mm)), *W = take(m, (size_t)n * (N - 1 + mm));
        double *v = take(m, n);
        const int p = N - 1 + mm;
        matmul_bt(N, mm, n, Dz, K, E);
        for (i = 0; i < N * n; i++) E[i] = Dx[i] - E[i];
        matmul(n, mm, mm, K, Rs, KR);
        for (i = 0; i < n; i++) {
            for (k = 1; k < N; k++) A[(size_t)i * p + k - 1] = sqrt(Wc[k]) * E[(size_t)k * n + i];
            for (k = 0; k < mm; k++) A[(size_t)i * p + N - 1 + k] = KR[(size_t)i * mm + k];
        }
        tria(n, p, A, PL_out, W);
        if (Wc[0] != 0.0) {
            const double ws = sqrt(fabs(Wc[0]));
            for (i = 0; i < n; i++) v[i] = ws * E[i];
            TRY(failed(m, rank_one(n, PL_out, v, Wc[0] > 0.0 ? 1.0 : -1.0)));
        }
        return failed(m, check_chol(n, PL_out));
    }
    /* P+ = P- - U U^T, U = K Ls */
    matmul(n, mm, mm, K, Ls_out, Pxz);  /* Pxz now holds U */
    matmul_bt(n, mm, n, Pxz, Pxz, PL_out);
    for (i = 0; i < n * n; i++) PL_out[i] = PL[i] - PL_out[i];
    symmetrize(n, PL_out);
    return failed(m, chol(n, PL_out, L_out ? L_out : L));
}

/* Update with the measured elements mask[i] != 0 of y. Rm and Rs are the measured block
 * of R and a square root of it (mm x mm). Writes mean_out, PL_out, z_out (ny, all
 * outputs), Ls_out (mm x mm) and stats = (nis, log det S). */
FE_API int fe_ukf_update(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                         const double *u, double t, const double *y, const int *mask,
                         const double *Rm, const double *Rs, const double *Wm, const double *Wc,
                         double gamma, double *mean_out, double *PL_out, double *z_out,
                         double *Ls_out, double *stats) {
    return ukf_update(m, mean, PL, sqrt_form, u, t, y, mask, Rm, Rs, Wm, Wc, gamma, mean_out,
                      PL_out, z_out, Ls_out, stats, NULL, NULL);
}

/* ---- EKF ---------------------------------------------------------------------- */

/* Finite-difference steps of fmukf.models.base.fd_steps (central) for n entries. */
static void fd_steps(int n, const double *x, const double *nominals, double *h) {
    int i;
    const double e = pow(2.220446049250313e-16, 1.0 / 3.0);
    for (i = 0; i < n; i++) {
        double s = fmax(fabs(x[i]), fabs(nominals[i]));
        double hi;
        if (!(s > 0.0)) s = 1.0;
        hi = e * s;
        h[i] = (x[i] + hi) - x[i];
    }
}

/* Batch [x, x + E, x - E] with E = diag(h). */
static void fd_batch(int n, const double *x, const double *h, double *X) {
    int i;
    for (i = 0; i < 2 * n + 1; i++) memcpy(X + (size_t)i * n, x, n * sizeof(double));
    for (i = 0; i < n; i++) {
        X[(size_t)(1 + i) * n + i] = x[i] + h[i];
        X[(size_t)(1 + n + i) * n + i] = x[i] - h[i];
    }
}

/* J (r x n, row stride ld) from the central batch results Y (2n+1 x r):
 * J[:, i] = (Y_{1+i} - Y_{1+n+i}) / 2h_i */
static void fd_jacobian(int n, int r, const double *Y, const double *h, double *J, int ld) {
    int i, j;
    for (j = 0; j < r; j++)
        for (i = 0; i < n; i++)
            J[(size_t)j * ld + i] = (Y[(size_t)(1 + i) * r + j] - Y[(size_t)(1 + n + i) * r + j])
                                    / (2.0 * h[i]);
}

/* The central-difference rows of the parameter columns (fmukf.models.parameters,
 * ParameterAugmentedModel._parameter_columns): X (2 np x dim) holds x with zeta_j + h_j
 * (row j) and zeta_j - h_j (row np + j), h the steps of fd_steps with nominal 1. */
static void parameter_rows(const fe_model *m, const double *x, double *h, double *X) {
    const int n = dim(m), nx = m->nx, np_ = m->np;
    int j;
    fd_steps(np_, x + nx, m->nominals + nx, h);
    for (j = 0; j < 2 * np_; j++) memcpy(X + (size_t)j * n, x, n * sizeof(double));
    for (j = 0; j < np_; j++) {
        X[(size_t)j * n + nx + j] = x[nx + j] + h[j];
        X[(size_t)(np_ + j) * n + nx + j] = x[nx + j] - h[j];
    }
}

/* J[:, nx + j] (rows r, row stride dim) = (Y_j - Y_{np+j}) / 2h_j for the results Y (2 np x c)
 * of parameter_rows, c >= r columns of which the first r are taken. */
static void parameter_columns(const fe_model *m, int r, int c, const double *Y, const double *h,
                              double *J) {
    const int n = dim(m), np_ = m->np;
    int i, j;
    for (i = 0; i < r; i++)
        for (j = 0; j < np_; j++)
            J[(size_t)i * n + m->nx + j] = (Y[(size_t)j * c + i] - Y[(size_t)(np_ + j) * c + i])
                                           / (2.0 * h[j]);
}

/* yhat = h(x) and H (ny x n) = dh/dx at time t, the inputs already set, as
 * fmukf.models.fmu_me.FmuMEModel.output_jacobian: route 0 directional derivatives (one
 * unit seed per column), 1 central differences over the batch X (2n+1 x n) with outputs
 * Y (2n+1 x ny). seed, h: n scratch each. */
static int output_jacobian(fe_model *m, const double *x, double t, int route, double *H,
                           double *yhat, double *X, double *Y, double *seed, double *h) {
    const int n = dim(m), nx = m->nx, ny = m->ny;
    int i, j;
    TRY(parameters_of(m, x));   /* the plant columns at the mean parameters */
    if (route == 0) {
        TRY(set_time(m, t));
        TRY(set_states(m, x, -1));
        TRY(reals(m, 0, m->y_vr, ny, yhat, -1));
        for (i = 0; i < nx; i++) seed[i] = 0.0;
        for (j = 0; j < nx; j++) {
            if (j) seed[j - 1] = 0.0;
            seed[j] = 1.0;
            TRY(directional(m, m->y_vr, ny, m->x_vr, nx, seed, Y));
            for (i = 0; i < ny; i++) H[i * n + j] = Y[i];
        }
    } else {
        fd_steps(nx, x, m->nominals, h);
        fd_batch(nx, x, h, X);
        TRY(output_batch(m, t, X, 2 * nx + 1, Y));
        memcpy(yhat, Y, ny * sizeof(double));
        fd_jacobian(nx, ny, Y, h, H, n);
    }
    if (m->np) {   /* dh/dzeta by central differences */
        parameter_rows(m, x, h, X);
        TRY(output_members(m, t, X, 2 * m->np, Y));
        parameter_columns(m, ny, ny, Y, h, H);
    }
    return FE_OK;
}

/* route: 0 sensitivity through the RK step from directional derivatives; 1 central finite
 * differences of the whole step. F_out (n x n) receives the Jacobian. */
FE_API int fe_ekf_predict(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                          const double *u, double t0, double t1, int route, const double *Q,
                          const double *Qs, double *mean_out, double *PL_out, double *F_out) {
    const int n = dim(m), nx = m->nx, N = 2 * n + 1;
    double *FP, *h, *X, *scratch, *A, *W, *Fx, *K, *Xi, *acc;
    int i, j;
    const size_t need = 5 * (size_t)n * n + (size_t)nx * nx + n + (size_t)N * n
                        + rk_scratch(m, N) + (route ? 0 : sens_scratch(m));
    m->err_kind = FE_OK;
    if (arena(m, need)) return FE_NOMEM;
    FP = take(m, (size_t)n * n);
    A = take(m, 2 * (size_t)n * n);
    W = take(m, 2 * (size_t)n * n);
    Fx = take(m, (size_t)nx * nx);
    h = take(m, n);
    X = take(m, (size_t)N * n);
    scratch = take(m, rk_scratch(m, N));
    K = scratch;
    Xi = scratch + (size_t)m->stages * N * n;
    acc = scratch + (size_t)(m->stages + 1) * N * n;
    TRY(reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    TRY(parameters_of(m, mean));   /* the plant block at the mean parameters */
    if (route == 0) {
        memcpy(mean_out, mean, nx * sizeof(double));
        for (i = 0; i < nx * nx; i++) Fx[i] = 0.0;
        for (i = 0; i < nx; i++) Fx[i * nx + i] = 1.0;
        TRY(failed(m, rk_sensitivity(m, mean_out, Fx, t0, t1, take(m, sens_scratch(m)))));
    } else {
        fd_steps(nx, mean, m->nominals, h);
        fd_batch(nx, mean, h, X);
        TRY(failed(m, rk_propagate(m, X, 2 * nx + 1, t0, t1, K, Xi, acc)));
        memcpy(mean_out, X, nx * sizeof(double));
        fd_jacobian(nx, nx, X, h, Fx, nx);
    }
    if (m->np == 0) {
        memcpy(F_out, Fx, sizeof(double) * n * n);
    } else {
        /* F = [[dx1/dx, dx1/dzeta], [0, I]], dx1/dzeta by central differences */
        for (i = 0; i < n * n; i++) F_out[i] = 0.0;
        for (i = 0; i < nx; i++) memcpy(F_out + (size_t)i * n, Fx + (size_t)i * nx, nx * sizeof(double));
        parameter_rows(m, mean, h, X);
        TRY(failed(m, propagate_members(m, X, 2 * m->np, t0, t1, K, Xi, acc)));
        parameter_columns(m, nx, n, X, h, F_out);
        for (i = nx; i < n; i++) {
            F_out[(size_t)i * n + i] = 1.0;
            mean_out[i] = mean[i];
        }
    }
    if (sqrt_form) {  /* L- = tria([F L, Qs]) */
        matmul(n, n, n, F_out, PL, FP);
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) {
                A[(size_t)i * 2 * n + j] = FP[i * n + j];
                A[(size_t)i * 2 * n + n + j] = Qs[i * n + j];
            }
        tria(n, 2 * n, A, PL_out, W);
        return failed(m, check_chol(n, PL_out));
    }
    matmul(n, n, n, F_out, PL, FP);
    matmul_bt(n, n, n, FP, F_out, PL_out);
    for (i = 0; i < n * n; i++) PL_out[i] += Q[i];
    symmetrize(n, PL_out);
    return failed(m, chol(n, PL_out, FP));
}

/* route: 0 directional derivatives of the outputs, 1 central finite differences. */
FE_API int fe_ekf_update(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                         const double *u, double t, const double *y, const int *mask,
                         const double *Rm, const double *Rs, int joseph, int route,
                         double *mean_out, double *PL_out, double *yhat, double *Ls_out,
                         double *stats) {
    const int n = dim(m), ny = m->ny, N = 2 * n + 1;
    int idx[ny > 0 ? ny : 1];
    double *H, *Hm, *PHt, *S, *K, *nu, *w, *T1, *T2, *h, *X, *Y;
    int i, j, k, mm;
    m->err_kind = FE_OK;
    mm = measured(ny, mask, idx);
    {
        const int p = mm + n;
        if (arena(m, 2 * (size_t)ny * n + 3 * (size_t)n * mm + (size_t)mm * mm + 2 * (size_t)mm
                         + 2 * (size_t)n * n + n + (size_t)N * n + (size_t)N * ny
                         + 3 * (size_t)p * p))
            return FE_NOMEM;
    }
    H = take(m, (size_t)ny * n);
    Hm = take(m, (size_t)ny * n);
    PHt = take(m, (size_t)n * mm);
    K = take(m, (size_t)n * mm);
    T2 = take(m, (size_t)n * mm);
    S = take(m, (size_t)mm * mm);
    nu = take(m, mm);
    w = take(m, mm);
    T1 = take(m, 2 * (size_t)n * n);
    h = take(m, n);
    X = take(m, (size_t)N * n);
    Y = take(m, (size_t)N * ny);
    TRY(reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    TRY(output_jacobian(m, mean, t, route, H, yhat, X, Y, T1, h));
    for (i = 0; i < mm; i++) {
        memcpy(Hm + (size_t)i * n, H + (size_t)idx[i] * n, n * sizeof(double));
        nu[i] = y[idx[i]] - yhat[idx[i]];
    }
    /* issue a per-element innovation gate here: it would drop entries of idx */
    if (sqrt_form) {
        /* tria([[Rs, H L], [0, L]]) = [[S^(1/2), 0], [K S^(1/2), L+]] */
        const int p = mm + n;
        double *pre = take(m, (size_t)p * p), *post = take(m, (size_t)p * p);
        double *Wq = take(m, (size_t)p * p);
        double *HL = T2;  /* mm x n fits n x mm */
        memset(pre, 0, sizeof(double) * p * p);
        matmul(mm, n, n, Hm, PL, HL);
        for (i = 0; i < mm; i++) {
            for (j = 0; j < mm; j++) pre[(size_t)i * p + j] = Rs[i * mm + j];
            for (j = 0; j < n; j++) pre[(size_t)i * p + mm + j] = HL[(size_t)i * n + j];
        }
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) pre[(size_t)(mm + i) * p + mm + j] = PL[i * n + j];
        tria(p, p, pre, post, Wq);
        for (i = 0; i < mm; i++)
            for (j = 0; j < mm; j++) Ls_out[i * mm + j] = post[(size_t)i * p + j];
        TRY(failed(m, check_chol(mm, Ls_out)));
        nis_logdet(mm, Ls_out, nu, w, stats);  /* w = Ls^-1 nu */
        for (i = 0; i < n; i++) {
            double v = 0.0;
            for (k = 0; k < mm; k++) v += post[(size_t)(mm + i) * p + k] * w[k];
            mean_out[i] = mean[i] + v;
            for (j = 0; j < n; j++) PL_out[i * n + j] = post[(size_t)(mm + i) * p + mm + j];
        }
        return failed(m, check_chol(n, PL_out));
    }
    /* PHt = P H^T; S = H PHt + R; K = PHt S^-1 */
    matmul_bt(n, n, mm, PL, Hm, PHt);
    matmul(mm, n, mm, Hm, PHt, S);
    for (i = 0; i < mm * mm; i++) S[i] += Rm[i];
    symmetrize(mm, S);
    TRY(failed(m, chol(mm, S, Ls_out)));
    gain(n, mm, PHt, Ls_out, K);
    for (i = 0; i < n; i++) {
        double v = 0.0;
        for (j = 0; j < mm; j++) v += K[(size_t)i * mm + j] * nu[j];
        mean_out[i] = mean[i] + v;
    }
    nis_logdet(mm, Ls_out, nu, w, stats);
    if (joseph) {
        /* (I - K H) P (I - K H)^T + K R K^T */
        double *IKH = T1, *M1 = T1 + (size_t)n * n;
        matmul(n, mm, n, K, Hm, IKH);
        for (i = 0; i < n * n; i++) IKH[i] = -IKH[i];
        for (i = 0; i < n; i++) IKH[i * n + i] += 1.0;
        matmul(n, n, n, IKH, PL, M1);
        matmul_bt(n, n, n, M1, IKH, PL_out);
        matmul(n, mm, mm, K, Rm, T2);
        matmul_bt(n, mm, n, T2, K, M1);
        for (i = 0; i < n * n; i++) PL_out[i] += M1[i];
    } else {
        double *M1 = T1;
        matmul(n, mm, mm, K, S, T2);
        matmul_bt(n, mm, n, T2, K, M1);
        for (i = 0; i < n * n; i++) PL_out[i] = PL[i] - M1[i];
    }
    symmetrize(n, PL_out);
    return failed(m, chol(n, PL_out, T1));
}

/* The first-order standard deviations of the outputs over K rows (fmukf.estimator's
 * output_stds): sd[k, i] = sqrt(max((H P_k H^T)_ii, 0)) with H = dh/dx at means[k], inputs
 * U[k] (nu per row), time t[k], covariance covs[k] (n x n); NaN stays NaN. route as for
 * fe_ekf_update. Returns the rows done: K, or fewer when an FMI call failed (err_kind). */
FE_API int fe_output_stds(fe_model *m, int K, const double *t, const double *U,
                          const double *means, const double *covs, int route, double *sd) {
    const int n = dim(m), ny = m->ny, N = 2 * n + 1;
    double *H, *X, *Y, *seed, *h, *yhat;
    int k, i, j, l;
    m->err_kind = FE_OK;
    if (arena(m, (size_t)ny * n + (size_t)N * n + (size_t)N * ny + 2 * (size_t)n + ny + 1))
        return 0;
    H = take(m, (size_t)ny * n);
    X = take(m, (size_t)N * n);
    Y = take(m, (size_t)N * ny);
    seed = take(m, n);
    h = take(m, n);
    yhat = take(m, ny + 1);
    for (k = 0; k < K; k++) {
        const double *x = means + (size_t)k * n, *P = covs + (size_t)k * n * n;
        if (reals(m, 1, m->u_vr, m->nu, (double *)(U + (size_t)k * m->nu), -1)
            || output_jacobian(m, x, t[k], route, H, yhat, X, Y, seed, h))
            return k;
        for (i = 0; i < ny; i++) {
            const double *Hi = H + (size_t)i * n;
            double v = 0.0;
            for (j = 0; j < n; j++)
                for (l = 0; l < n; l++) v += Hi[j] * P[j * n + l] * Hi[l];
            sd[(size_t)k * ny + i] = v < 0.0 ? 0.0 : sqrt(v);
        }
    }
    return K;
}

/* ---- a whole run: rows k0 .. K-1 of (t, U, Y) ------------------------------------ */

static void clip_mean(const fe_model *m, double *x) { clip_points(m, x, 1); }

/* The rows' measured R block: R (ny x ny) over idx, or diag(r) for a per-row variance r. */
static void R_block(int ny, int mm, const int *idx, const double *R, const double *r,
                    double *Rm) {
    int i, j;
    for (i = 0; i < mm; i++)
        for (j = 0; j < mm; j++)
            Rm[i * mm + j] = r ? (i == j ? r[idx[i]] : 0.0) : R[idx[i] * ny + idx[j]];
}

/* S_ii = sum_q Ls_iq^2, row i of the m x m factor */
static double row_sq(int mm, const double *Ls, int i) {
    double s = 0.0;
    int q;
    for (q = 0; q < mm; q++) s += Ls[i * mm + q] * Ls[i * mm + q];
    return s;
}

/* The joint gate of fmukf.filters.gating (gate_mode "joint"): the measured elements
 * with a gate (p_j finite; gate = [p (ny), T (ny x ny)], T[d-1][j] = chi2.isf(p_j, d))
 * are tested together, NIS of their innovations under their block of S against the
 * chi2(d) limit at the smallest of their p. Marks flag[i] = 1 for the measured
 * elements (of mm) to skip and returns 1 when the test failed, else 0. */
static int joint_reject(int ny, int mm, const int *idx, const double *y, const double *z,
                        const double *Ls, const double *gate, double *flag) {
    const double *p = gate, *T = gate + ny;
    int sub[mm > 0 ? mm : 1], ns = 0, jmin = -1, a, b, q, fail = 0;
    double stat = 0.0;
    for (a = 0; a < mm; a++) {
        flag[a] = 0.0;
        if (p[idx[a]] == p[idx[a]]) {
            sub[ns++] = a;
            if (jmin < 0 || p[idx[a]] < p[jmin]) jmin = idx[a];
        }
    }
    if (ns == 0) return 0;
    {
        double S[ns * ns], L[ns * ns], w[ns];
        for (a = 0; a < ns; a++)
            for (b = 0; b < ns; b++) {
                double v = 0.0;
                for (q = 0; q < mm; q++) v += Ls[sub[a] * mm + q] * Ls[sub[b] * mm + q];
                S[a * ns + b] = v;
            }
        if (chol(ns, S, L)) {
            stat = INFINITY;
        } else {
            for (a = 0; a < ns; a++) w[a] = y[idx[sub[a]]] - z[idx[sub[a]]];
            solve_lower(ns, L, w);
            for (a = 0; a < ns; a++) stat += w[a] * w[a];
        }
    }
    fail = !(stat <= T[(size_t)(ns - 1) * ny + jmin]);
    if (fail)
        for (a = 0; a < ns; a++) flag[sub[a]] = 1.0;
    return fail;
}

/* fmukf.filters.run_filter's loop without Python between rows: row 0 (when k0 == 0) is an
 * update only, row k > 0 predicts from t[k-1] with U[k-1] then updates with Y[k] (NaN: not
 * measured), the means clipped into the bounds after each. Each row's posterior mean, its
 * covariance, the outputs at that mean, innovation (NaN where unmeasured), its covariance
 * S, NIS, measured count and log-likelihood go to the row's slots. mean / PL hold the
 * estimate before row k0 on entry and after the last row done on return. Returns the
 * first row not done: K, or a row whose step met trouble (mean / PL then hold the
 * estimate before it, for the Python path to redo it); err_kind says which. kind: 0 UKF,
 * 1 EKF; jac_route, out_route as for fe_ekf_predict / fe_ekf_update.
 *
 * Rrows (K x ny, or NULL: R for every row) holds each row's measurement variances (R is
 * then diag(Rrows[k])). gate (ny, or NULL: no gate) holds the innovation gate's per-output
 * chi2(1) limits (INFINITY: not gated), the element test of fmukf.filters.gating: a
 * measured element with !(nu_i^2 <= gate_i S_ii) is skipped, the update redone without
 * it, its innovation and S_ii kept, and gated[k * ny + i] set (0 or 1). joint != 0: gate
 * holds the joint gate's probabilities and limits instead (joint_reject). */
FE_API int fe_run(fe_model *m, int kind, int sqrt_form, int k0, int K, const double *t,
                  const double *U, const double *Y, const double *Wm, const double *Wc,
                  double gamma, const double *Q, const double *Qs, const double *R, int joseph,
                  int jac_route, int out_route, double *mean, double *PL, double *means,
                  double *covs, double *outs, double *innov, double *Sout, double *nis, int *dof,
                  double *loglik, const double *Rrows, const double *gate,
                  unsigned char *gated, int joint) {
    const int n = dim(m), ny = m->ny, nu = m->nu;
    const double log2pi = log(2.0 * 3.14159265358979323846);
    double *x1 = malloc(sizeof(double) * n), *P1 = malloc(sizeof(double) * n * n);
    double *x2 = malloc(sizeof(double) * n), *P2 = malloc(sizeof(double) * n * n);
    double *F = malloc(sizeof(double) * n * n), *z = malloc(sizeof(double) * (ny + 1));
    double *Rm = malloc(sizeof(double) * (ny * ny + 1)), *Rs = malloc(sizeof(double) * (ny * ny + 1));
    double *Ls = malloc(sizeof(double) * (ny * ny + 1)), stats[2];
    double *jw = malloc(sizeof(double) * (ny + 1));
    int *mask = malloc(sizeof(int) * (ny + 1)), *idx = malloc(sizeof(int) * (ny + 1));
    /* dense UKF: lower factors of PL (the estimate before the row), P1 (the prior) and P2
     * (the posterior), handed from each step's positive-definiteness check to the next
     * step's sigma points (ukf_predict); Lc_ok, L1_ok, L2_ok: they hold them */
    const int reuse = kind == 0 && !sqrt_form;
    double *Lc = reuse ? malloc(sizeof(double) * n * n) : NULL;
    double *L1 = reuse ? malloc(sizeof(double) * n * n) : NULL;
    double *L2 = reuse ? malloc(sizeof(double) * n * n) : NULL;
    int Lc_ok = 0, L1_ok = 0, L2_ok = 0;
    int k, i, j, rc = FE_OK;
    m->err_kind = FE_OK;
    if (!x1 || !P1 || !x2 || !P2 || !F || !z || !Rm || !Rs || !Ls || !mask || !idx || !jw
        || (reuse && (!Lc || !L1 || !L2))) {
        rc = m->err_kind = FE_NOMEM;
        k = k0;
        goto done;
    }
    for (k = k0; k < K; k++) {
        const double *y = Y + (size_t)k * ny, *u = U + (size_t)k * nu;
        const double *r = Rrows ? Rrows + (size_t)k * ny : NULL;
        double *Sk = Sout + (size_t)k * ny * ny;
        int mm, pass;
        memcpy(x1, mean, sizeof(double) * n);
        memcpy(P1, PL, sizeof(double) * n * n);
        L1_ok = 0;
        if (reuse && Lc_ok) { memcpy(L1, Lc, sizeof(double) * n * n); L1_ok = 1; }
        if (k > 0) {
            rc = kind == 0
                ? ukf_predict(m, mean, PL, sqrt_form, U + (size_t)(k - 1) * nu, t[k - 1], t[k],
                              Wm, Wc, gamma, Q, Qs, x1, P1, Lc_ok ? Lc : NULL, L1)
                : fe_ekf_predict(m, mean, PL, sqrt_form, U + (size_t)(k - 1) * nu, t[k - 1], t[k],
                                 jac_route, Q, Qs, x1, P1, F);
            if (rc) break;
            L1_ok = reuse;   /* the predict's check factored P1 into L1 */
            clip_mean(m, x1);
        }
        for (i = 0; i < ny; i++) mask[i] = y[i] == y[i];
        mm = measured(ny, mask, idx);
        for (i = 0; i < ny; i++) innov[(size_t)k * ny + i] = NAN;
        for (i = 0; i < ny * ny; i++) Sk[i] = NAN;
        if (gated && ny > 0) memset(gated + (size_t)k * ny, 0, (size_t)ny);
        for (pass = 0; mm > 0; pass++) {
            int ng = 0;
            R_block(ny, mm, idx, R, r, Rm);
            if (chol(mm, Rm, Rs)) { rc = m->err_kind = FE_NOT_PD; break; }
            rc = kind == 0
                ? ukf_update(m, x1, P1, sqrt_form, u, t[k], y, mask, Rm, Rs, Wm, Wc, gamma,
                             x2, P2, z, Ls, stats, L1_ok ? L1 : NULL, L2)
                : fe_ekf_update(m, x1, P1, sqrt_form, u, t[k], y, mask, Rm, Rs, joseph,
                                out_route, x2, P2, z, Ls, stats);
            if (rc || pass > 0 || !gate) break;
            if (joint) {
                if (joint_reject(ny, mm, idx, y, z, Ls, gate, jw)) ng = mm;
            } else {
                for (i = 0; i < mm; i++) {
                    const double v = y[idx[i]] - z[idx[i]];
                    jw[i] = !(v * v <= gate[idx[i]] * row_sq(mm, Ls, i)) ? 1.0 : 0.0;
                    ng += jw[i] != 0.0;
                }
            }
            for (i = 0; i < mm && ng; i++) {
                if (jw[i] == 0.0) continue;
                gated[(size_t)k * ny + idx[i]] = 1;
                innov[(size_t)k * ny + idx[i]] = y[idx[i]] - z[idx[i]];
                Sk[idx[i] * ny + idx[i]] = row_sq(mm, Ls, i);
            }
            for (i = 0; i < mm && ng; i++)
                if (jw[i] != 0.0) mask[idx[i]] = 0;
            if (ng == 0) break;
            mm = measured(ny, mask, idx);
        }
        if (rc) break;
        if (mm == 0) {
            memcpy(x2, x1, sizeof(double) * n);
            memcpy(P2, P1, sizeof(double) * n * n);
            if (L1_ok) memcpy(L2, L1, sizeof(double) * n * n);   /* P2 = P1 */
            L2_ok = L1_ok;
            nis[k] = NAN;
            dof[k] = 0;
            loglik[k] = 0.0;
        } else {
            L2_ok = reuse;   /* the update's check factored P2 into L2 */
            clip_mean(m, x2);
            for (i = 0; i < mm; i++) innov[(size_t)k * ny + idx[i]] = y[idx[i]] - z[idx[i]];
            for (i = 0; i < mm; i++)
                for (j = 0; j < mm; j++) {
                    double s = 0.0;
                    int q;
                    for (q = 0; q < mm; q++) s += Ls[i * mm + q] * Ls[j * mm + q];
                    Sk[idx[i] * ny + idx[j]] = s;
                }
            nis[k] = stats[0];
            dof[k] = mm;
            loglik[k] = -0.5 * (stats[0] + mm * log2pi + stats[1]);
        }
        rc = fe_output(m, x2, u, t[k], outs + (size_t)k * ny);
        if (rc) break;
        memcpy(mean, x2, sizeof(double) * n);
        memcpy(PL, P2, sizeof(double) * n * n);
        if (reuse) { double *sw = Lc; Lc = L2; L2 = sw; Lc_ok = L2_ok; }
        memcpy(means + (size_t)k * n, x2, sizeof(double) * n);
        if (sqrt_form) matmul_bt(n, n, n, P2, P2, covs + (size_t)k * n * n);
        else memcpy(covs + (size_t)k * n * n, P2, sizeof(double) * n * n);
    }
done:
    free(x1); free(P1); free(x2); free(P2); free(F); free(z); free(Rm); free(Rs); free(Ls);
    free(mask); free(idx); free(jw); free(Lc); free(L1); free(L2);
    (void)rc;
    return k;
}
