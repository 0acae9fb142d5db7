/* The FMU's functions as the core calls them (fmu_calls.c): each returns FE_OK, or FE_FMI
 * with the failure recorded in the model (err_fn, err_status, err_time, err_member,
 * err_state). member: the ensemble member the call is for, -1 for none. */
#ifndef FMUKF_ENGINE_FMU_CALLS_H
#define FMUKF_ENGINE_FMU_CALLS_H

#include <math.h>
#include <string.h>

#include "engine.h"
#include "linalg.h"

/* Before each FMI call: the isolation breadcrumb names it (crumb_code[fn]). */
#define FE_CRUMB(m, fn) do { if ((m)->crumb_fn) *(m)->crumb_fn = (m)->crumb_code[fn]; } while (0)

/* The one place a failed call (status above fmiWarning) is recorded: which function, its
 * status, the time, the member and its state x (NULL: none). Returns FE_FMI. */
int fe_fmi_fail(fe_model *m, int fn, int status, int member, const double *x);

/* SetTime / SetContinuousStates, skipped where the FMU is known to hold the value already
 * (fe_model.at_known: plants with events, whose members set one point several times).
 * The checks are inline: a member's step makes thousands of these calls. */
int fe_set_time_call(fe_model *m, double t);
int fe_set_states_call(fe_model *m, const double *x, int member);

/* nonzero when the n doubles a and b hold the same bits (memcmp's answer, inline) */
static inline int fe_same_bits(const double *a, const double *b, int n) {
    int i;
    for (i = 0; i < n; i++) {
        unsigned long long p, q;
        memcpy(&p, a + i, sizeof p);
        memcpy(&q, b + i, sizeof q);
        if (p != q) return 0;
    }
    return 1;
}

static inline int fe_set_time(fe_model *m, double t) {
    if ((m->at_known & 1) && t == m->t_now) return FE_OK;
    return fe_set_time_call(m, t);
}

static inline int fe_set_states(fe_model *m, const double *x, int member) {
    if ((m->at_known & 2) && fe_same_bits(x, m->err_state, m->nx)) return FE_OK;
    return fe_set_states_call(m, x, member);
}
/* dx = f(t, x) at the time and states set; x: the states, for the error record. The call
 * is inline, what a failure or a non-finite value means out of line (fe_get_der_checked). */
int fe_get_der_checked(fe_model *m, int s, const double *dx, int member, const double *x);

static inline int fe_get_der(fe_model *m, double *dx, int member, const double *x) {
    int s;
    FE_CRUMB(m, FN_GET_DERIVATIVES);
    s = ((int (*)(void *, double *, size_t))m->get_der)(m->instance, dx, (size_t)m->nx);
    m->n_calls++;
    if (s > 1 || !fe_all_finite(dx, (size_t)m->nx)) return fe_get_der_checked(m, s, dx, member, x);
    return FE_OK;
}
/* set != 0: SetReal of v at the n value references vr, else GetReal into v */
int fe_reals(fe_model *m, int set, const unsigned *vr, int n, double *v, int member);
/* sens = d(unknowns)/d(knowns) . seed */
int fe_directional(fe_model *m, const unsigned *unk, int nunk, const unsigned *kn, int nkn,
                   const double *seed, double *sens);
/* fn FN_ENTER_EVENT or FN_ENTER_CONTINUOUS: that mode entered */
int fe_mode_call(fe_model *m, int fn);
/* What an event iteration ended with: need (the discrete states did not settle within
 * its 100 updates), stop (the FMU asked to terminate), values (the continuous states
 * changed in any update), next_defined and next (the next time event). */
typedef struct { int need, stop, values, next_defined; double next; } fe_event_flags;
/* The discrete-state iteration of FmuInstance.event_iteration (at most 100 updates),
 * event mode entered; a failed update recorded for member and its state x. */
int fe_event_iteration(fe_model *m, int member, const double *x, fe_event_flags *out);
/* The same, *stop: the FMU asked to terminate, or the iteration did not converge. */
int fe_discrete_iteration(fe_model *m, int *stop);
/* out[i] = f(t, X[i]) for N rows */
int fe_rhs_batch(fe_model *m, double t, const double *X, int N, double *out);
/* Y[i] = h(X[i], u, t); the inputs are already set. */
int fe_output_batch(fe_model *m, double t, const double *X, int N, double *Y);

#endif
