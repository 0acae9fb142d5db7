/*
 * The FMU's functions as the core calls them. Each call sets the isolation breadcrumb
 * before it, counts itself (n_calls) and goes through fe_fmi_fail, the one place where a
 * failed call (status above fmiWarning) is recorded: which function, its status, the
 * time, the member and its state. The calls FMI 2 and FMI 3 spell alike (SetTime,
 * SetContinuousStates, the derivatives, the mode changes) go straight to the FMU's
 * function; those whose C signatures differ (the values, the directional derivatives, the
 * discrete-state update) through one table per version, chosen by fe_model.fmi3.
 */
#include "fmu_calls.h"
#include "events.h"
#include <math.h>
#include <string.h>

#include "linalg.h"
#include "threads.h"

typedef int (*set_time_t)(void *, double);
typedef int (*set_states_t)(void *, const double *, size_t);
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

/* ---- the calls FMI 2 and FMI 3 spell differently, one table per version: status ---- */

typedef struct {
    int (*reals)(const fe_model *m, void *fn, const unsigned *vr, size_t n, double *v);
    int (*directional)(const fe_model *m, const unsigned *unk, size_t nunk, const unsigned *kn,
                       size_t nkn, const double *seed, double *sens);
    /* one discrete-state update: the FMU's fmi2EventInfo / fmi3UpdateDiscreteStates flags */
    int (*discrete)(const fe_model *m, fe_event_flags *out);
} fmi_calls;

/* FMI 2 */
static int reals2(const fe_model *m, void *fn, const unsigned *vr, size_t n, double *v) {
    return ((real2_t)fn)(m->instance, vr, n, v);
}

static int directional2(const fe_model *m, const unsigned *unk, size_t nunk, const unsigned *kn,
                        size_t nkn, const double *seed, double *sens) {
    return ((dd2_t)m->get_dd)(m->instance, unk, nunk, kn, nkn, seed, sens);
}

static int discrete2(const fe_model *m, fe_event_flags *out) {
    fe_event_info2 info = {0, 0, 0, 0, 0, 0.0};
    int s = ((discrete2_t)m->discrete)(m->instance, &info);
    out->need = info.new_discrete;
    out->stop = info.terminate;
    out->values = info.values;
    out->next_defined = info.next_defined;
    out->next = info.next;
    return s;
}

/* FMI 3 */
static int reals3(const fe_model *m, void *fn, const unsigned *vr, size_t n, double *v) {
    return ((real3_t)fn)(m->instance, vr, n, v, n);
}

static int directional3(const fe_model *m, const unsigned *unk, size_t nunk, const unsigned *kn,
                        size_t nkn, const double *seed, double *sens) {
    return ((dd3_t)m->get_dd)(m->instance, unk, nunk, kn, nkn, seed, nkn, sens, nunk);
}

static int discrete3(const fe_model *m, fe_event_flags *out) {
    _Bool a = 0, b = 0, c = 0, d = 0, e = 0;
    double t_next = 0.0;
    int s = ((discrete3_t)m->discrete)(m->instance, &a, &b, &c, &d, &e, &t_next);
    out->need = a;
    out->stop = b;
    out->values = d;
    out->next_defined = e;
    out->next = t_next;
    return s;
}

static const fmi_calls fmi2_calls = {reals2, directional2, discrete2};
static const fmi_calls fmi3_calls = {reals3, directional3, discrete3};

static const fmi_calls *calls(const fe_model *m) { return m->fmi3 ? &fmi3_calls : &fmi2_calls; }

/* ---- each call: the breadcrumb, the count and the error record ----------------------- */

int fe_fmi_fail(fe_model *m, int fn, int status, int member, const double *x) {
    m->err_kind = FE_FMI;
    m->err_fn = fn;
    m->err_status = status;
    m->err_member = member;
    m->err_time = m->t_now;
    if (x) memcpy(m->err_state, x, sizeof(double) * m->nx);
    return FE_FMI;
}

static int record_non_finite(fe_model *m, int fn, const double *v, size_t i,
                             const unsigned *vr, int member, const double *x) {
    m->err_ref = vr[i];
    m->err_value = v[i];
    return fe_fmi_fail(m, fn, FE_NON_FINITE, member, x);
}

/* The first non-finite of the n values a call returned, recorded as a failure of that call
 * (FE_NON_FINITE, the value reference of its variable in err_ref); FE_OK when all are finite. */
static int non_finite(fe_model *m, int fn, const double *v, size_t n, const unsigned *vr,
                      int member, const double *x) {
    size_t i;
    if (fe_all_finite(v, n)) return FE_OK;
    for (i = 0; i < n && isfinite(v[i]); i++) {}
    return record_non_finite(m, fn, v, i, vr, member, x);
}

int fe_set_time_call(fe_model *m, double t) {
    int s;
    FE_CRUMB(m, FN_SET_TIME);
    if (m->crumb_time) *m->crumb_time = t;
    s = ((set_time_t)m->set_time)(m->instance, t);
    m->t_now = t;
    m->n_calls++;
    if (s > 1) { m->at_known = 0; return fe_fmi_fail(m, FN_SET_TIME, s, -1, NULL); }
    if (m->events) m->at_known |= 1;
    return FE_OK;
}

int fe_set_states_call(fe_model *m, const double *x, int member) {
    int s, i;
    FE_CRUMB(m, FN_SET_STATES);
    s = ((set_states_t)m->set_states)(m->instance, x, (size_t)m->nx);
    m->n_calls++;
    for (i = 0; i < m->nx; i++) m->err_state[i] = x[i];
    if (s > 1) { m->at_known = 0; return fe_fmi_fail(m, FN_SET_STATES, s, member, x); }
    if (m->events) m->at_known |= 2;
    return FE_OK;
}

/* GetDerivatives returned status s > fmiWarning or a non-finite value: a NaN at a finite
 * state is the FMU's failure; an infinity (a diverging state overflows) or a NaN at a
 * non-finite state is the integration's, which reports it. */
int fe_get_der_checked(fe_model *m, int s, const double *dx, int member, const double *x) {
    size_t i, n = (size_t)m->nx;
    if (s > 1) return fe_fmi_fail(m, FN_GET_DERIVATIVES, s, member, x);
    if (fe_all_finite(dx, n) || !fe_all_finite(x, n)) return FE_OK;
    for (i = 0; i < n && !isnan(dx[i]); i++) {}
    return i < n ? record_non_finite(m, FN_GET_DERIVATIVES, dx, i, m->dx_vr, member, x) : FE_OK;
}

int fe_reals(fe_model *m, int set, const unsigned *vr, int n, double *v, int member) {
    int s;
    if (n == 0) return FE_OK;
    if (set && vr == m->u_vr && m->u_keep && v != m->u_keep)   /* re-set after a restore */
        memcpy(m->u_keep, v, sizeof(double) * (size_t)n);
    FE_CRUMB(m, set ? FN_SET_REAL : FN_GET_REAL);
    s = calls(m)->reals(m, set ? m->set_real : m->get_real, vr, (size_t)n, v);
    m->n_calls++;
    if (s > 1) return fe_fmi_fail(m, set ? FN_SET_REAL : FN_GET_REAL, s, member, NULL);
    return set ? FE_OK : non_finite(m, FN_GET_REAL, v, (size_t)n, vr, member, NULL);
}

int fe_directional(fe_model *m, const unsigned *unk, int nunk, const unsigned *kn, int nkn,
                   const double *seed, double *sens) {
    int s;
    FE_CRUMB(m, FN_DIRECTIONAL);
    s = calls(m)->directional(m, unk, (size_t)nunk, kn, (size_t)nkn, seed, sens);
    m->n_calls++;
    if (s > 1) return fe_fmi_fail(m, FN_DIRECTIONAL, s, -1, NULL);
    return non_finite(m, FN_DIRECTIONAL, sens, (size_t)nunk, unk, -1, NULL);
}

int fe_mode_call(fe_model *m, int fn) {
    int s;
    m->at_known = 0;   /* an event may move the states */
    FE_CRUMB(m, fn);
    s = ((mode_t_)(fn == FN_ENTER_EVENT ? m->enter_event : m->enter_continuous))(m->instance);
    m->n_calls++;
    return s > 1 ? fe_fmi_fail(m, fn, s, -1, NULL) : FE_OK;
}

int fe_event_iteration(fe_model *m, int member, const double *x, fe_event_flags *out) {
    fe_event_flags one;
    int it, s, values = 0;
    for (it = 0; it < 100; it++) {
        FE_CRUMB(m, FN_DISCRETE);
        s = calls(m)->discrete(m, &one);
        m->n_calls++;
        if (s > 1) return fe_fmi_fail(m, FN_DISCRETE, s, member, x);
        values |= one.values;
        if (one.stop || !one.need) break;
    }
    *out = one;
    out->values = values;
    return FE_OK;
}

int fe_discrete_iteration(fe_model *m, int *stop) {
    fe_event_flags info;
    TRY(fe_event_iteration(m, -1, NULL, &info));
    *stop = info.stop || info.need;
    return FE_OK;
}

/* ---- batches -------------------------------------------------------------------- */

int fe_rhs_batch(fe_model *m, double t, const double *X, int N, double *out) {
    int i, nx = m->nx;
    TRY(fe_set_time(m, t));
    for (i = 0; i < N; i++) {
        int member = m->chunk ? m->chunk_base + i : N > 1 ? i : -1;
        TRY(fe_set_states(m, X + (size_t)i * nx, member));
        TRY(fe_get_der(m, out + (size_t)i * nx, member, X + (size_t)i * nx));
    }
    return FE_OK;
}

int fe_output_batch(fe_model *m, double t, const double *X, int N, double *Y) {
    int i;
    if (m->events) return fe_events_outputs(m, t, X, N, Y);
    if (fe_threaded(m, N)) return fe_threads_outputs(m, t, X, N, Y);
    TRY(fe_set_time(m, t));
    for (i = 0; i < N; i++) {
        const int member = m->chunk ? m->chunk_base + i : N > 1 ? i : -1;
        TRY(fe_set_states(m, X + (size_t)i * m->nx, member));
        TRY(fe_reals(m, 0, m->y_vr, m->ny, Y + (size_t)i * m->ny, member));
    }
    return FE_OK;
}
