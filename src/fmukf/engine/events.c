/*
 * The event protocol, as fmukf.models.fmu_me.FmuMEModel runs it on the Python path (the
 * reference): every member (sigma point, finite-difference column, the mean) alone,
 * started from the reference FMU state with the event iteration at its own (t0, x); after
 * every RK step its event indicators against those before the step and, where the FMU
 * needs it, CompletedIntegratorStep. Steps without events (the common case: indicators
 * that never cross, a CompletedIntegratorStep that never asks for event mode) finish here;
 * a step holding an event (a sign change, a time event inside the interval, a step event)
 * ends with FE_EVENT and the caller reruns it on the Python path, which locates and
 * handles the event. Nothing here changes the reference state but fe_follow, and only on
 * success, so the rerun starts from the state the step started from.
 */
#include "events.h"
#include <math.h>
#include <string.h>
#include "fmu_calls.h"
#include "model.h"
#include "rk.h"

typedef int (*get_z_t)(void *, double *, size_t);
typedef int (*completed2_t)(void *, int, int *, int *);
typedef int (*completed3_t)(void *, _Bool, _Bool *, _Bool *);
typedef int (*fmu_state_set_t)(void *, void *);
typedef int (*fmu_state_get_t)(void *, void **);
typedef struct { int new_discrete, terminate, nominals, values, next_defined; double next; }
    event_info2;
typedef int (*update2_t)(void *, event_info2 *);
typedef int (*update3_t)(void *, _Bool *, _Bool *, _Bool *, _Bool *, _Bool *, double *);

static int event(fe_model *m) {
    m->err_kind = FE_EVENT;
    return FE_EVENT;
}

/* one fmi2NewDiscreteStates / fmi3UpdateDiscreteStates: status */
static int update(fe_model *m, int *need, int *stop, int *values, int *next_defined,
                  double *next) {
    if (m->fmi3) {
        _Bool a = 0, b = 0, c = 0, d = 0, e = 0;
        double tn = 0.0;
        int s = ((update3_t)m->discrete)(m->instance, &a, &b, &c, &d, &e, &tn);
        *need = a; *stop = b; *values = d; *next_defined = e; *next = tn;
        return s;
    } else {
        event_info2 info = {0, 0, 0, 0, 0, 0.0};
        int s = ((update2_t)m->discrete)(m->instance, &info);
        *need = info.new_discrete; *stop = info.terminate; *values = info.values;
        *next_defined = info.next_defined; *next = info.next;
        return s;
    }
}

int fe_prepare_member(fe_model *m, double t, const double *x, double *xe, double *t_next,
                      int member) {
    int s, it, need = 0, stop = 0, values = 0, any_values = 0, defined = 0;
    double next = 0.0;
    if (m->snapshot) {
        FE_CRUMB(m, FN_SET_FMU_STATE);
        s = ((fmu_state_set_t)m->set_fmu_state)(m->instance, *m->snapshot);
        m->n_calls++;
        m->n_restores++;
        if (s > 1) return fe_fmi_fail(m, FN_SET_FMU_STATE, s, member, x);
    }
    TRY(fe_reals(m, 1, m->u_vr, m->nu, m->u_keep, member));
    TRY(fe_set_time(m, t));
    TRY(fe_set_states(m, x, member));
    TRY(fe_mode_call(m, FN_ENTER_EVENT));
    for (it = 0; it < 100; it++) {
        FE_CRUMB(m, FN_DISCRETE);
        s = update(m, &need, &stop, &values, &defined, &next);
        m->n_calls++;
        if (s > 1) return fe_fmi_fail(m, FN_DISCRETE, s, member, x);
        any_values |= values;
        if (stop) return event(m);   /* the Python path raises the FMU's request */
        if (!need) break;
    }
    if (need) return event(m);
    TRY(fe_mode_call(m, FN_ENTER_CONTINUOUS));
    if (any_values) {
        FE_CRUMB(m, FN_GET_STATES);
        s = ((get_z_t)m->get_states)(m->instance, xe, (size_t)m->nx);
        m->n_calls++;
        if (s > 1) return fe_fmi_fail(m, FN_GET_STATES, s, member, x);
    } else if (xe != x) {
        memcpy(xe, x, sizeof(double) * m->nx);
    }
    *t_next = defined ? next : INFINITY;
    return FE_OK;
}

/* the indicators at the time and states set */
static int indicators(fe_model *m, double *z, int member, const double *x) {
    int s, i;
    FE_CRUMB(m, FN_EVENT_INDICATORS);
    s = ((get_z_t)m->get_z)(m->instance, z, (size_t)m->nz);
    m->n_calls++;
    if (s > 1) return fe_fmi_fail(m, FN_EVENT_INDICATORS, s, member, x);
    for (i = 0; i < m->nz; i++)
        if (!isfinite(z[i])) return event(m);   /* the Python path reports it */
    return FE_OK;
}

/* CompletedIntegratorStep at the time and states set: FE_EVENT for a step event, for
 * termination, or for a failing call (the Python path decides what that means) */
static int completed(fe_model *m) {
    int s, enter, stop;
    FE_CRUMB(m, FN_COMPLETED_STEP);
    if (m->fmi3) {
        _Bool a = 0, b = 0;
        s = ((completed3_t)m->completed)(m->instance, m->snapshot == NULL, &a, &b);
        enter = a; stop = b;
    } else {
        int a = 0, b = 0;
        s = ((completed2_t)m->completed)(m->instance, m->snapshot == NULL, &a, &b);
        enter = a; stop = b;
    }
    m->n_calls++;
    return s > 1 || enter || stop ? event(m) : FE_OK;
}

/* one member x (nx) from t0 to t1 in place */
static int member_propagate(fe_model *m, double *x, double t0, double t1, int member,
                            double *K, double *Xi, double *acc) {
    const int nx = m->nx, nz = m->nz, n = fe_rk_substeps(m, t0, t1);
    double *g0 = m->z_work, *g1 = g0 + nz, t_next;
    int k, i;
    TRY(fe_prepare_member(m, t0, x, x, &t_next, member));
    if (t_next <= t1) return event(m);
    if (nz) TRY(indicators(m, g0, member, x));   /* the FMU is at (t0, x) */
    for (k = 0; k < n; k++) {
        const double t = fe_rk_substep_time(t0, t1, n, k);
        const double tk = fe_rk_substep_time(t0, t1, n, k + 1);
        TRY(fe_rk_substep(m, x, 1, t, tk - t, K, Xi, acc));
        if (!nz && !m->needs_completed) continue;
        TRY(fe_set_time(m, tk));
        TRY(fe_set_states(m, x, member));
        if (nz) {
            double *sw;
            TRY(indicators(m, g1, member, x));
            for (i = 0; i < nz; i++)
                if ((g0[i] > 0.0 && g1[i] <= 0.0) || (g0[i] < 0.0 && g1[i] >= 0.0))
                    return event(m);
            sw = g0; g0 = g1; g1 = sw;
        }
        if (m->needs_completed) TRY(completed(m));
    }
    (void)nx;
    return FE_OK;
}

int fe_events_propagate(fe_model *m, double *X, int N, double t0, double t1, double *K,
                        double *Xi, double *acc) {
    int i;
    for (i = 0; i < N; i++)
        TRY(member_propagate(m, X + (size_t)i * m->nx, t0, t1, N > 1 ? i : -1, K, Xi, acc));
    return FE_OK;
}

int fe_events_outputs(fe_model *m, double t, const double *X, int N, double *Y) {
    double *xe = m->z_work + 2 * (size_t)m->nz, t_next;
    int i;
    for (i = 0; i < N; i++) {
        const int member = N > 1 ? i : -1;
        TRY(fe_prepare_member(m, t, X + (size_t)i * m->nx, xe, &t_next, member));
        TRY(fe_reals(m, 0, m->y_vr, m->ny, Y + (size_t)i * m->ny, member));
    }
    return FE_OK;
}

/* FmuMEModel.follow in one call: x (nx) from t0 to t1 with the inputs u as one member, into
 * x1, and the FMU state there taken as the new reference state. FE_EVENT (the reference
 * state unchanged): an event inside the interval, for the Python path to handle. */
FE_API int fe_follow(fe_model *m, const double *x, const double *u, double t0, double t1,
                     double *x1) {
    const int nx = m->nx;
    double *K, *Xi, *acc;
    int s;
    m->err_kind = FE_OK;
    if (fe_arena(m, (size_t)(m->stages + 2) * nx)) return FE_NOMEM;
    K = fe_take(m, (size_t)m->stages * nx);
    Xi = fe_take(m, nx);
    acc = fe_take(m, nx);
    TRY(fe_reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    memcpy(x1, x, sizeof(double) * nx);
    TRY(member_propagate(m, x1, t0, t1, -1, K, Xi, acc));
    if (m->snapshot) {
        FE_CRUMB(m, FN_GET_FMU_STATE);
        s = ((fmu_state_get_t)m->get_fmu_state)(m->instance, m->snapshot);
        m->n_calls++;
        if (s > 1) return fe_fmi_fail(m, FN_GET_FMU_STATE, s, -1, x1);
    }
    return FE_OK;
}
