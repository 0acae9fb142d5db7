/*
 * The event protocol, as fmukf.models.fmu_me.FmuMEModel runs it on the Python path (the
 * reference), call for call: every member (sigma point, finite-difference column, the
 * mean) alone, started from the reference FMU state with the event iteration at its own
 * (t0, x); then fixed RK sub-steps towards the next stop, min(t1, next time event), each
 * followed by its event indicators and, where the FMU needs it, CompletedIntegratorStep.
 *
 * A sign change of an indicator over a sub-step [s_k, s_k+1] is a state event. Its time
 * is the earliest root of the crossed indicators, g_i evaluated at the state one RK step
 * of length tau - s_k from (s_k, x_k) reaches (FixedStepIntegrator._locate): Brent's
 * method to event_xtol (brent.c, the same iterates as scipy.optimize.brentq), then the
 * first of r, r + tol, r + 2 tol at which g_i has changed sign, and a few steps past it
 * where the FMU would not yet see the crossing (FmuMEModel._past_crossing). There, as at
 * a time event or a step event (enterEventMode from CompletedIntegratorStep), the FMU
 * enters event mode, iterates its discrete states and hands back its continuous states;
 * the sub-steps then start afresh from the event towards the next stop.
 *
 * What the Python path reports as an error (termination asked, an iteration that does
 * not settle, more than max_events events, a time event not after the current one, a
 * non-finite indicator, a failing CompletedIntegratorStep) ends the step with FE_EVENT:
 * the caller reruns it on the Python path, which raises or decides exactly as always.
 * Nothing here changes the reference state but fe_follow, and only on success, so the
 * rerun starts from the state the step started from.
 *
 * fe_follow repeats the propagation of the batch's member that is the mean (the UKF's
 * first sigma point, the base of a difference Jacobian): from the same FMU state, with
 * the same calls, the FMU ends in the same state. Where fe_run names that mean
 * (fe_model.follow_x), the batch runs it last, and fe_follow takes the FMU state it left.
 *
 * Scratch (fe_model.z_work, 5 nz + 4 nx): the indicators at the segment's start, before
 * and after the sub-step and at a trial time, the crossed ones (0 / 1); the sub-step's
 * start state, a trial state, the member made ready for its outputs and the mean's end
 * state for fe_follow.
 */
#include "events.h"
#include <math.h>
#include <string.h>
#include "brent.h"
#include "fmu_calls.h"
#include "model.h"
#include "parameters.h"
#include "rk.h"

typedef int (*get_z_t)(void *, double *, size_t);
typedef int (*completed2_t)(void *, int, int *, int *);
typedef int (*completed3_t)(void *, _Bool, _Bool *, _Bool *);
typedef int (*fmu_state_set_t)(void *, void *);
typedef int (*fmu_state_get_t)(void *, void **);

#define EVENT_XTOL 1e-13                      /* FixedStepIntegrator's event_xtol */
#define EVENT_RTOL (4 * 2.220446049250313e-16) /* brentq's rtol there: 4 eps */

static int event(fe_model *m, int cause) {
    m->err_kind = FE_EVENT;
    m->event_cause = cause;
    m->err_time = m->t_now;
    return FE_EVENT;
}

/* FmuMEModel._handle_event at the time and states set: event mode, the event iteration,
 * continuous-time mode; xe (nx) the states after it (x where they did not change),
 * *t_next the next time event (INFINITY: none). */
static int handle_event(fe_model *m, const double *x, double *xe, double *t_next,
                        int member) {
    fe_event_flags info;
    int s;
    TRY(fe_mode_call(m, FN_ENTER_EVENT));
    TRY(fe_event_iteration(m, member, x, &info));
    if (info.stop || info.need)   /* the Python path raises it */
        return event(m, info.stop ? FE_EV_TERMINATE : FE_EV_UNSETTLED);
    TRY(fe_mode_call(m, FN_ENTER_CONTINUOUS));
    if (info.values) {
        FE_CRUMB(m, FN_GET_STATES);
        s = ((get_z_t)m->get_states)(m->instance, xe, (size_t)m->nx);
        m->n_calls++;
        if (s > 1) return fe_fmi_fail(m, FN_GET_STATES, s, member, x);
    } else if (xe != x) {
        memcpy(xe, x, sizeof(double) * m->nx);
    }
    if (m->events) {   /* the FMU holds the event's time and the states after it */
        memcpy(m->err_state, xe, sizeof(double) * m->nx);
        m->at_known = 3;
    }
    *t_next = info.next_defined ? info.next : INFINITY;
    return FE_OK;
}

int fe_prepare_member(fe_model *m, double t, const double *x, double *xe, double *t_next,
                      int member) {
    int s;
    if (m->snapshot) {
        FE_CRUMB(m, FN_SET_FMU_STATE);
        m->at_known = 0;
        s = ((fmu_state_set_t)m->set_fmu_state)(m->instance, *m->snapshot);
        m->n_calls++;
        m->n_restores++;
        if (s > 1) return fe_fmi_fail(m, FN_SET_FMU_STATE, s, member, x);
        TRY(fe_parameters_restored(m, member));
    }
    TRY(fe_reals(m, 1, m->u_vr, m->nu, m->u_keep, member));
    TRY(fe_set_time(m, t));
    TRY(fe_set_states(m, x, member));
    return handle_event(m, x, xe, t_next, member);
}

/* the indicators z (nz) at (t, x), set first */
static int indicators_at(fe_model *m, double t, const double *x, double *z, int member) {
    int s, i;
    TRY(fe_set_time(m, t));
    TRY(fe_set_states(m, x, member));
    FE_CRUMB(m, FN_EVENT_INDICATORS);
    s = ((get_z_t)m->get_z)(m->instance, z, (size_t)m->nz);
    m->n_calls++;
    if (s > 1) return fe_fmi_fail(m, FN_EVENT_INDICATORS, s, member, x);
    for (i = 0; i < m->nz; i++)
        if (!isfinite(z[i])) return event(m, FE_EV_NON_FINITE);   /* the Python path reports it */
    return FE_OK;
}

/* CompletedIntegratorStep at (t, x), set first; *enter: a step event. FE_EVENT for
 * termination or a failing call (the Python path decides what that means). */
static int completed_at(fe_model *m, double t, const double *x, int member, int *enter) {
    int s, stop;
    TRY(fe_set_time(m, t));
    TRY(fe_set_states(m, x, member));
    FE_CRUMB(m, FN_COMPLETED_STEP);
    if (m->fmi3) {
        _Bool a = 0, b = 0;
        s = ((completed3_t)m->completed)(m->instance, m->snapshot == NULL, &a, &b);
        *enter = a; stop = b;
    } else {
        int a = 0, b = 0;
        s = ((completed2_t)m->completed)(m->instance, m->snapshot == NULL, &a, &b);
        *enter = a; stop = b;
    }
    m->n_calls++;
    if (s > 1) return event(m, FE_EV_COMPLETED);
    return stop ? event(m, FE_EV_TERMINATE) : FE_OK;
}

/* dst = src, n doubles (a member's few states or indicators: a loop beats memcpy's call) */
static inline void copy(double *dst, const double *src, int n) {
    int i;
    for (i = 0; i < n; i++) dst[i] = src[i];
}

/* fixed_step._sign_changed: g left a strict sign, + -> <= 0 or - -> >= 0 */
static int sign_changed(double before, double after) {
    return (before > 0.0 && after <= 0.0) || (before < 0.0 && after >= 0.0);
}

/* the member's work: its buffers and the RK scratch */
typedef struct {
    fe_model *m;
    int member;
    double *K, *Xi, *acc;
    double *g_start, *g_prev, *g_new, *g_try;   /* nz each */
    double *xa, *xs;                              /* nx each */
    double ta;                                    /* the sub-step's start; xa its state */
    int which;                                    /* the indicator Brent's method follows */
} member_work;

/* One RK step of length h from t for the member's x (nx) in place: fe_rk_substep for one
 * row, its FMI calls made directly (a member alone makes a step's calls one by one, so the
 * batch's loops would cost more than the arithmetic). */
static int member_substep(member_work *w, double *x, double t, double h) {
    fe_model *m = w->m;
    const size_t nx = (size_t)m->nx;
    int i;
    for (i = 0; i < m->stages; i++) {
        const double *at = fe_rk_stage_states(m, i, x, nx, h, w->K, w->Xi);
        TRY(fe_set_time(m, t + m->c[i] * h));
        TRY(fe_set_states(m, at, w->member));
        TRY(fe_get_der(m, w->K + i * nx, w->member, at));
    }
    return fe_rk_combine(m, x, nx, h, w->K, w->acc);
}

/* xs = the state one RK step of length tau - ta from (ta, xa) reaches (xa for tau <= ta) */
static int state_at(member_work *w, double tau) {
    memcpy(w->xs, w->xa, sizeof(double) * w->m->nx);
    if (tau <= w->ta) return FE_OK;
    return member_substep(w, w->xs, w->ta, tau - w->ta);
}

/* g_try = the indicators at (tau, state_at(tau)) */
static int g_at(member_work *w, double tau) {
    TRY(state_at(w, tau));
    return indicators_at(w->m, tau, w->xs, w->g_try, w->member);
}

static int g_which(void *ctx, double tau, double *g) {
    member_work *w = (member_work *)ctx;
    TRY(g_at(w, tau));
    *g = w->g_try[w->which];
    return FE_OK;
}

/* FixedStepIntegrator._locate: the earliest crossing in (ta, tb] of the indicators that
 * changed sign between g_prev (at ta) and g_new (at tb); *te the located time, xs its
 * state, g_try its indicators. */
static int locate(member_work *w, double tb, double *te) {
    fe_model *m = w->m;
    double best = tb, r, probes[4];
    int i, p, rc;
    for (i = 0; i < m->nz; i++) {
        if (!sign_changed(w->g_prev[i], w->g_new[i])) continue;
        if (best - w->ta <= EVENT_XTOL) break;
        TRY(g_at(w, best));
        if (!sign_changed(w->g_prev[i], w->g_try[i])) continue;   /* crosses later */
        w->which = i;
        rc = fe_brentq(g_which, w, w->ta, best, EVENT_XTOL, EVENT_RTOL, 100, &r);
        if (rc == FE_BRENT_SIGNS || rc == FE_BRENT_NO_ROOT) return event(m, FE_EV_LOCATE);
        TRY(rc);
        probes[0] = r; probes[1] = r + EVENT_XTOL; probes[2] = r + 2 * EVENT_XTOL;
        probes[3] = best;
        for (p = 0; p < 4; p++) {
            const double tau = probes[p] <= best ? probes[p] : best;
            TRY(g_at(w, tau));
            if (sign_changed(w->g_prev[i], w->g_try[i])) { best = tau; break; }
        }
    }
    *te = best;
    return g_at(w, best);
}

/* x from t0 to t1 in place in fixed RK sub-steps, no events (Integrator.integrate) */
static int plain(member_work *w, double *x, double t0, double t1) {
    const int n = fe_rk_substeps(w->m, t0, t1);
    int k;
    for (k = 0; k < n; k++) {
        const double t = fe_rk_substep_time(t0, t1, n, k);
        TRY(member_substep(w, x, t, fe_rk_substep_time(t0, t1, n, k + 1) - t));
    }
    return FE_OK;
}

/* FmuMEModel._past_crossing: (t, x) moved a few steps past a located root until every
 * indicator of mask (those crossed at t, against g_start) is seen crossed, or to t_max */
static int past_crossing(member_work *w, double *t, double *x, const double *mask,
                         double t_max) {
    fe_model *m = w->m;
    double dt = 4 * 2.220446049250313e-16 * fabs(*t);
    int it, i, all;
    if (dt < 1e-13) dt = 1e-13;
    for (it = -1; it < 30; it++) {
        if (it >= 0) {
            if (*t + dt >= t_max) {
                if (t_max > *t) TRY(plain(w, x, *t, t_max));
                *t = t_max;
                return FE_OK;
            }
            memcpy(w->xs, x, sizeof(double) * m->nx);
            TRY(plain(w, w->xs, *t, *t + dt));
        } else {
            memcpy(w->xs, x, sizeof(double) * m->nx);
        }
        TRY(indicators_at(m, it >= 0 ? *t + dt : *t, w->xs, w->g_try, w->member));
        for (i = 0, all = 1; i < m->nz && all; i++)
            if (mask[i] != 0.0 && w->g_start[i] != 0.0) all = sign_changed(w->g_start[i], w->g_try[i]);
        if (all) {
            if (it >= 0) { *t = *t + dt; memcpy(x, w->xs, sizeof(double) * m->nx); }
            return FE_OK;
        }
        if (it >= 0) dt *= 2.0;
    }
    return FE_OK;
}

/* FmuMEModel._propagate_member: one member x (nx) from t0 to t1 in place */
static int member_propagate(fe_model *m, double *x, double t0, double t1, int member,
                            double *K, double *Xi, double *acc) {
    const int nx = m->nx, nz = m->nz;
    member_work w = {m, member, K, Xi, acc, m->z_work, m->z_work + nz, m->z_work + 2 * nz,
                     m->z_work + 3 * nz, m->z_work + 4 * nz, m->z_work + 4 * nz + nx, 0.0, 0};
    double *mask = m->z_work + 4 * nz + 3 * nx, t = t0, t_next;
    int n_events = 0, i;
    TRY(fe_prepare_member(m, t0, x, x, &t_next, member));
    m->n_last_events = 0;
    while (t < t1) {
        const double t_end = t1 < t_next ? t1 : t_next;
        if (t_end > t) {
            const int n = fe_rk_substeps(m, t, t_end);
            const double ts = t;
            int k, crossed = 0, step_event = 0;
            if (nz) {
                TRY(indicators_at(m, t, x, w.g_start, member));
                copy(w.g_prev, w.g_start, nz);
            }
            for (k = 0; k < n; k++) {
                const double s0 = fe_rk_substep_time(ts, t_end, n, k);
                const double s1 = fe_rk_substep_time(ts, t_end, n, k + 1);
                copy(w.xa, x, nx);
                TRY(member_substep(&w, x, s0, s1 - s0));
                if (nz) {
                    TRY(indicators_at(m, s1, x, w.g_new, member));
                    for (i = 0; i < nz && !crossed; i++)
                        crossed = sign_changed(w.g_prev[i], w.g_new[i]);
                }
                if (crossed) {
                    double te;
                    w.ta = s0;
                    TRY(locate(&w, s1, &te));
                    for (i = 0; i < nz; i++) mask[i] = sign_changed(w.g_prev[i], w.g_try[i]);
                    memcpy(x, w.xs, sizeof(double) * nx);
                    t = te;
                    if (m->needs_completed) TRY(completed_at(m, t, x, member, &step_event));
                    TRY(past_crossing(&w, &t, x, mask, t_end));
                    break;
                }
                if (nz) copy(w.g_prev, w.g_new, nz);
                t = s1;
                if (m->needs_completed) {
                    TRY(completed_at(m, t, x, member, &step_event));
                    if (step_event) break;
                }
            }
            if (!crossed && t < t_next && !step_event) continue;   /* reached t1 */
        }
        if (++n_events > m->max_events)   /* the Python path raises it */
            return event(m, FE_EV_TOO_MANY);
        if (m->last_event_times && n_events <= m->max_events)
            m->last_event_times[n_events - 1] = t;
        m->n_last_events = n_events;
        m->n_events++;
        TRY(fe_set_time(m, t));
        TRY(fe_set_states(m, x, member));
        TRY(handle_event(m, x, x, &t_next, member));
        if (t_next <= t && t_next < t1)   /* the Python path raises it */
            return event(m, FE_EV_TIME_ORDER);
    }
    return FE_OK;
}

/* Member 0 of X (N x nx) is the mean fe_follow is about to advance over [t0, t1], with
 * the same inputs and no estimated parameters (whose values follow writes first). */
static int is_follow_mean(const fe_model *m, const double *X, double t0, double t1) {
    return m->follow_x && m->np == 0 && !m->chunk && t0 == m->follow_t0
        && t1 == m->follow_t1 && memcmp(X, m->follow_x, sizeof(double) * m->nx) == 0
        && (m->nu == 0 || memcmp(m->u_keep, m->follow_u, sizeof(double) * m->nu) == 0);
}

int fe_events_propagate(fe_model *m, double *X, int N, double t0, double t1, double *K,
                        double *Xi, double *acc) {
    const int mean_last = is_follow_mean(m, X, t0, t1);
    int i;
    m->follow_ready = 0;
    for (i = mean_last; i < N; i++)
        TRY(member_propagate(m, X + (size_t)i * m->nx, t0, t1, N > 1 ? i : -1, K, Xi, acc));
    if (mean_last) {
        TRY(member_propagate(m, X, t0, t1, N > 1 ? 0 : -1, K, Xi, acc));
        memcpy(m->z_work + 5 * (size_t)m->nz + 3 * (size_t)m->nx, X, sizeof(double) * m->nx);
        m->follow_ready = 1;
        m->follow_calls = m->n_calls;
    }
    return FE_OK;
}

int fe_events_outputs(fe_model *m, double t, const double *X, int N, double *Y) {
    double *xe = m->z_work + 4 * (size_t)m->nz + 2 * (size_t)m->nx, t_next;
    int i;
    for (i = 0; i < N; i++) {
        const int member = N > 1 ? i : -1;
        TRY(fe_prepare_member(m, t, X + (size_t)i * m->nx, xe, &t_next, member));
        TRY(fe_reals(m, 0, m->y_vr, m->ny, Y + (size_t)i * m->ny, member));
    }
    return FE_OK;
}

/* FmuMEModel.follow in one call: x (dim; its parameters put in force first) from t0 to t1
 * with the inputs u as one member, its plant states into x1 (nx), and the FMU state there
 * taken as the new reference state. FE_EVENT (the reference state unchanged): an interval
 * the Python path must handle. */
FE_API int fe_follow(fe_model *m, const double *x, const double *u, double t0, double t1,
                     double *x1) {
    const int nx = m->nx;
    double *K, *Xi, *acc;
    int s;
    m->err_kind = FE_OK;
    if (m->follow_ready && m->follow_calls == m->n_calls && m->follow_x == x
        && m->follow_u == u && t0 == m->follow_t0 && t1 == m->follow_t1) {
        /* the batch ran this mean last: the FMU holds its end (fe_events_propagate) */
        m->follow_ready = 0;
        m->n_events += m->n_last_events;   /* as the propagation again would count them */
        memcpy(x1, m->z_work + 5 * (size_t)m->nz + 3 * (size_t)nx, sizeof(double) * nx);
    } else {
        m->follow_ready = 0;
        m->at_known = 0;
        if (fe_arena(m, (size_t)(m->stages + 2) * nx)) return FE_NOMEM;
        K = fe_take(m, (size_t)m->stages * nx);
        Xi = fe_take(m, nx);
        acc = fe_take(m, nx);
        TRY(fe_parameters_of(m, x));
        TRY(fe_reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
        memcpy(x1, x, sizeof(double) * nx);
        TRY(member_propagate(m, x1, t0, t1, -1, K, Xi, acc));
    }
    if (m->snapshot) {
        FE_CRUMB(m, FN_GET_FMU_STATE);
        s = ((fmu_state_get_t)m->get_fmu_state)(m->instance, m->snapshot);
        m->n_calls++;
        if (s > 1) return fe_fmi_fail(m, FN_GET_FMU_STATE, s, -1, x1);
    }
    return FE_OK;
}
