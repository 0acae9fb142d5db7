/*
 * Version-independent FMU instance shared by the FMI 2.0 and 3.0 wrappers.
 *
 * Model Exchange: the importer integrates; this file stores states, evaluates
 * the model and runs its event updates.
 *
 * Co-Simulation: core_do_step integrates from one communication point to the
 * next with classical fixed-step RK4 (Butcher 1964; Hairer, Norsett & Wanner,
 * "Solving ODEs I", Table 1.2) with the internal step cs_step, the last
 * sub-step shortened to land on the communication point (a remainder below
 * 1e-9 cs_step is merged into the sub-step before it). Time events shorten
 * a sub-step to end on the event; state events are located by bisection on
 * the sub-step length to the first point past the sign change of an event
 * indicator, then the model's event update runs and integration continues.
 * A plant that needs the completed-step call (NEEDS_COMPLETED_STEP) gets it
 * after every internal sub-step as well, and a step event it requests runs
 * the event update there.
 *
 * Non-standard behaviour (as in Dymola's FMUs): in Co-Simulation, values of
 * continuous states written with SetReal / SetFloat64 at a communication
 * point are accepted, and the next doStep starts from them. A plant built
 * with CS_IGNORES_STATE_WRITES instead drops such writes silently (a test
 * double for FMUs that do not support this).
 *
 * Parameters follow the FMI rules: a fixed parameter (variability="fixed") can be
 * set only after instantiation or reset and in initialization mode, a tunable
 * one in Model Exchange not in continuous-time mode (event mode is the place).
 *
 * Two more test doubles for FMUs that claim more than they do: a plant built
 * with DIRECTIONAL_DERIVATIVE_FAILS declares directional derivatives but
 * answers every call with Error; one built with FMU_STATE_FAILS declares
 * FMU state but answers GetFMUstate with Error; one built with
 * COMPLETED_STEP_FAILS answers CompletedIntegratorStep with Error.
 */
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "core.h"

#define CORE_MAX_EVENTS_PER_STEP 100000
#define CORE_DEFAULT_CS_STEP 1e-3

static const char SERIAL_MAGIC[8] = {'F', 'M', 'U', 'K', 'F', 'S', 'T', '1'};

/* The message whole: formatted on the stack, or on the heap where it is longer (a message
 * may name a path of 4095 bytes before its reason); cut to 1024 bytes only when out of
 * memory. */
void core_log(Core *c, int status, const char *category, const char *fmt, ...) {
    char small[1024], *msg = small;
    va_list ap;
    int n;
    if (!c || !c->log) return;
    if (!c->logging_on && status == CORE_OK) return;
    small[0] = 0;
    va_start(ap, fmt);
    n = vsnprintf(small, sizeof small, fmt, ap);
    va_end(ap);
    if (n >= (int)sizeof small && (msg = (char *)malloc((size_t)n + 1)) != NULL) {
        va_start(ap, fmt);
        vsnprintf(msg, (size_t)n + 1, fmt, ap);
        va_end(ap);
    } else {
        msg = small;
    }
    c->log(c->log_env, c->name, status, category, msg);
    if (msg != small) free(msg);
}

#define FAIL(c, ...) do { core_log((c), CORE_ERROR, "logStatusError", __VA_ARGS__); return CORE_ERROR; } while (0)

static const char *real_name(unsigned int vr) {
    return vr < N_REALS ? REAL_NAMES[vr] : "?";
}

static void ensure_evaluated(Core *c) {
    if (c->dirty) {
        model_evaluate(c->s.r);
        c->dirty = 0;
    }
}

static void compute_indicators(Core *c, double *z) {
#if N_EVENT_INDICATORS > 0
    int i;
    ensure_evaluated(c);
    for (i = 0; i < N_EVENT_INDICATORS; i++) z[i] = c->s.r[EVENT_INDICATOR_VRS[i]];
#else
    (void)c;
    (void)z;
#endif
}

/* A new instance; resources: the FMU's resource folder as a path (NULL: the host gave none),
 * passed to the model's model_read_resources where it has one. NULL after a logged message
 * when that fails. */
Core *core_new(int is_cs, const char *name, const char *resources, CoreLogger log, void *log_env,
               int logging_on) {
    Core *c;
    FAULT_HOOK("instantiate");
    c = (Core *)calloc(1, sizeof(Core));
    if (!c) return NULL;
    c->is_cs = is_cs;
    c->log = log;
    c->log_env = log_env;
    c->logging_on = logging_on;
    c->name = (char *)malloc(strlen(name ? name : "") + 1);
    if (!c->name) {
        free(c);
        return NULL;
    }
    strcpy(c->name, name ? name : "");
    memcpy(c->start, REAL_START, sizeof c->start);
#if READS_RESOURCES
    {
        char msg[8192] = "";   /* room for a path of 4095 bytes and the reason */
        if (!resources || model_read_resources(resources, c->start, msg, sizeof msg)) {
            core_log(c, CORE_ERROR, "logStatusError", "instantiate: %s",
                     resources ? msg : "no resource location given; this model reads its resources");
            core_free(c);
            return NULL;
        }
    }
#else
    (void)resources;
#endif
    core_reset(c);
    return c;
}

void core_free(Core *c) {
    if (!c) return;
    free(c->name);
    free(c);
}

int core_reset(Core *c) {
    memcpy(c->s.r, c->start, sizeof(c->s.r));
    memset(c->s.z_prev, 0, sizeof(c->s.z_prev));
    c->s.next_time_defined = 0;
    c->s.next_time = 0.0;
    c->s.terminated_by_model = 0;
    c->s.z_stale = 1;
    c->phase = PHASE_INSTANTIATED;
    c->dirty = 1;
    return CORE_OK;
}

int core_enter_initialization(Core *c, double start_time) {
    if (c->phase != PHASE_INSTANTIATED)
        FAIL(c, "enter initialization mode: only allowed right after instantiation or reset");
    c->s.r[VR_time] = start_time;
    c->phase = PHASE_INITIALIZATION;
    c->dirty = 1;
    return CORE_OK;
}

static int run_event_update(Core *c, int *states_changed, int *terminate) {
#if HAS_EVENT_UPDATE
    ModelEvent ev;
    memset(&ev, 0, sizeof ev);
    ensure_evaluated(c);
    model_event_update(c->s.r, &ev);
    c->dirty = 1;
    c->s.next_time_defined = ev.next_time_defined;
    c->s.next_time = ev.next_time;
    if (ev.terminate) c->s.terminated_by_model = 1;
    if (states_changed) *states_changed = ev.states_changed;
    if (terminate) *terminate = ev.terminate;
#else
    (void)c;
    if (states_changed) *states_changed = 0;
    if (terminate) *terminate = 0;
#endif
    return CORE_OK;
}

int core_exit_initialization(Core *c) {
    if (c->phase != PHASE_INITIALIZATION)
        FAIL(c, "exit initialization mode: the FMU is not in initialization mode");
    c->dirty = 1;
    run_event_update(c, NULL, NULL);
    compute_indicators(c, c->s.z_prev);
    c->s.z_stale = 0;
    c->phase = c->is_cs ? PHASE_STEP : PHASE_EVENT;
    return CORE_OK;
}

int core_enter_event_mode(Core *c) {
    if (c->is_cs) FAIL(c, "enter event mode: this Co-Simulation instance has no event mode");
    c->phase = PHASE_EVENT;
    return CORE_OK;
}

int core_enter_continuous_mode(Core *c) {
    if (c->is_cs) FAIL(c, "enter continuous-time mode: not available in Co-Simulation");
    c->phase = PHASE_CONTINUOUS;
    return CORE_OK;
}

int core_terminate(Core *c) {
    c->phase = PHASE_TERMINATED;
    return CORE_OK;
}

int core_get_real(Core *c, const unsigned int vr[], size_t n, double v[]) {
    size_t i;
    for (i = 0; i < n; i++)
        if (vr[i] >= N_REALS)
            FAIL(c, "get Real: value reference %u is not defined (valid: 0 to %d)", vr[i], N_REALS - 1);
    ensure_evaluated(c);
    for (i = 0; i < n; i++) v[i] = c->s.r[vr[i]];
    return CORE_OK;
}

int core_set_real(Core *c, const unsigned int vr[], size_t n, const double v[]) {
    size_t i;
    for (i = 0; i < n; i++) {
        unsigned int k = vr[i];
        if (k >= N_REALS)
            FAIL(c, "set Real: value reference %u is not defined (valid: 0 to %d)", k, N_REALS - 1);
        switch (REAL_KIND[k]) {
        case KIND_INDEPENDENT:
            FAIL(c, "set Real: '%s' (value reference %u) is the independent variable; set it with SetTime",
                 real_name(k), k);
        case KIND_DERIVATIVE:
        case KIND_OUTPUT:
        case KIND_LOCAL:
            FAIL(c, "set Real: '%s' (value reference %u) is calculated by the FMU and cannot be set; "
                 "settable are states, inputs, parameters and discrete variables", real_name(k), k);
        case KIND_FIXED_PARAMETER:
            if (c->phase != PHASE_INSTANTIATED && c->phase != PHASE_INITIALIZATION)
                FAIL(c, "set Real: '%s' (value reference %u) is a fixed parameter: it can be set only "
                     "after instantiation or reset and in initialization mode", real_name(k), k);
            break;
        case KIND_PARAMETER:
            if (c->phase == PHASE_CONTINUOUS)
                FAIL(c, "set Real: '%s' (value reference %u) is a tunable parameter: Model Exchange "
                     "sets it in event mode, not in continuous-time mode", real_name(k), k);
            break;
        default:
            break;
        }
    }
    for (i = 0; i < n; i++) {
        unsigned int k = vr[i];
        if (REAL_KIND[k] == KIND_STATE) {
            if (CS_IGNORES_STATE_WRITES && c->is_cs && c->phase == PHASE_STEP) continue;
            c->s.z_stale = 1;
        }
        c->s.r[k] = v[i];
    }
    c->dirty = 1;
    return CORE_OK;
}

int core_no_variables(Core *c, const char *type_name, const unsigned int vr[], size_t n) {
    if (n == 0) return CORE_OK;
    FAIL(c, "this FMU has no %s variables (value reference %u requested); all its variables are Real",
         type_name, vr[0]);
}

int core_set_time(Core *c, double t) {
    c->s.r[VR_time] = t;
    c->dirty = 1;
    return CORE_OK;
}

static int check_nx(Core *c, const char *what, size_t n) {
    if (n != (size_t)N_STATES)
        FAIL(c, "%s: expected %d continuous states, got %lu", what, N_STATES, (unsigned long)n);
    return CORE_OK;
}

int core_set_states(Core *c, const double x[], size_t n) {
    size_t i;
    if (check_nx(c, "set continuous states", n)) return CORE_ERROR;
    for (i = 0; i < n; i++) c->s.r[STATE_VRS[i]] = x[i];
    c->s.z_stale = 1;
    c->dirty = 1;
    return CORE_OK;
}

int core_get_states(Core *c, double x[], size_t n) {
    size_t i;
    if (check_nx(c, "get continuous states", n)) return CORE_ERROR;
    for (i = 0; i < n; i++) x[i] = c->s.r[STATE_VRS[i]];
    return CORE_OK;
}

int core_get_derivatives(Core *c, double dx[], size_t n) {
    size_t i;
    FAULT_HOOK("get_derivatives");
    if (check_nx(c, "get derivatives", n)) return CORE_ERROR;
    ensure_evaluated(c);
    for (i = 0; i < n; i++) dx[i] = c->s.r[DERIVATIVE_VRS[i]];
    return CORE_OK;
}

int core_get_nominals(Core *c, double x[], size_t n) {
    size_t i;
    if (check_nx(c, "get nominals of continuous states", n)) return CORE_ERROR;
    for (i = 0; i < n; i++) x[i] = STATE_NOMINALS[i];
    return CORE_OK;
}

int core_get_event_indicators(Core *c, double z[], size_t n) {
    if (n != (size_t)N_EVENT_INDICATORS)
        FAIL(c, "get event indicators: expected %d, got %lu", N_EVENT_INDICATORS, (unsigned long)n);
    compute_indicators(c, z);
    return CORE_OK;
}

int core_update_discrete(Core *c, int *states_changed, int *terminate,
                         int *next_time_defined, double *next_time) {
    if (c->is_cs) FAIL(c, "update discrete states: not available in Co-Simulation");
    if (c->phase != PHASE_EVENT) FAIL(c, "update discrete states: the FMU is not in event mode");
    run_event_update(c, states_changed, terminate);
    *next_time_defined = c->s.next_time_defined;
    *next_time = c->s.next_time;
    return CORE_OK;
}

/* The model's completed-step hook at the current time and states. */
static void run_completed_step(Core *c, int *enter_event_mode, int *terminate) {
#if NEEDS_COMPLETED_STEP
    ModelStep st;
    memset(&st, 0, sizeof st);
    ensure_evaluated(c);
    model_completed_step(c->s.r, &st);
    c->dirty = 1;
    if (st.terminate) c->s.terminated_by_model = 1;
    *enter_event_mode = st.enter_event_mode;
    *terminate = st.terminate;
#else
    (void)c;
    *enter_event_mode = 0;
    *terminate = 0;
#endif
}

int core_completed_step(Core *c, int *enter_event_mode, int *terminate) {
    *enter_event_mode = 0;
    *terminate = 0;
#if COMPLETED_STEP_FAILS
    if (!c->is_cs) FAIL(c, "completed integrator step: not available (internal error)");
#endif
#if NEEDS_COMPLETED_STEP
    if (c->is_cs) FAIL(c, "completed integrator step: not available in Co-Simulation");
    if (c->phase != PHASE_CONTINUOUS)
        FAIL(c, "completed integrator step: the FMU is not in continuous-time mode");
#endif
    run_completed_step(c, enter_event_mode, terminate);
    return CORE_OK;
}

/* ---- Co-Simulation: fixed-step RK4 with event handling ------------------- */

static void derivatives_at(Core *c, double t, const double *x, double *dx) {
    int i;
    c->s.r[VR_time] = t;
    for (i = 0; i < N_STATES; i++) c->s.r[STATE_VRS[i]] = x[i];
    model_evaluate(c->s.r);
    for (i = 0; i < N_STATES; i++) dx[i] = c->s.r[DERIVATIVE_VRS[i]];
}

static void rk4(Core *c, double t, const double *x0, double h, double *x1) {
    double k1[N_STATES_ALLOC], k2[N_STATES_ALLOC], k3[N_STATES_ALLOC], k4[N_STATES_ALLOC];
    double xs[N_STATES_ALLOC];
    int i;
    derivatives_at(c, t, x0, k1);
    for (i = 0; i < N_STATES; i++) xs[i] = x0[i] + 0.5 * h * k1[i];
    derivatives_at(c, t + 0.5 * h, xs, k2);
    for (i = 0; i < N_STATES; i++) xs[i] = x0[i] + 0.5 * h * k2[i];
    derivatives_at(c, t + 0.5 * h, xs, k3);
    for (i = 0; i < N_STATES; i++) xs[i] = x0[i] + h * k3[i];
    derivatives_at(c, t + h, xs, k4);
    for (i = 0; i < N_STATES; i++) x1[i] = x0[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

static void put_states(Core *c, double t, const double *x) {
    int i;
    c->s.r[VR_time] = t;
    for (i = 0; i < N_STATES; i++) c->s.r[STATE_VRS[i]] = x[i];
    c->dirty = 1;
}

#if N_EVENT_INDICATORS > 0
static int crossed(const double *z0, const double *z1) {
    int i;
    for (i = 0; i < N_EVENT_INDICATORS; i++)
        if ((z0[i] > 0.0) != (z1[i] > 0.0)) return 1;
    return 0;
}

static void indicators_at(Core *c, double t, const double *x, double *z) {
    put_states(c, t, x);
    compute_indicators(c, z);
}
#endif

static double cs_step_size(Core *c) {
#ifdef VR_cs_step
    return c->s.r[VR_cs_step];
#else
    (void)c;
    return CORE_DEFAULT_CS_STEP;
#endif
}

int core_do_step(Core *c, double t0, double h, int *terminate, double *last_time) {
    double step = cs_step_size(c);
    double t, t_end, scale;
    double x0[N_STATES_ALLOC], x1[N_STATES_ALLOC];
    long events = 0;
    int i;

    *terminate = 0;
    *last_time = c->s.r[VR_time];
    if (!c->is_cs) FAIL(c, "doStep: this instance was created for Model Exchange");
    if (c->phase != PHASE_STEP) FAIL(c, "doStep: the FMU is not initialized (call exit initialization mode first)");
    if (!(step > 0.0) || !isfinite(step))
        FAIL(c, "doStep: parameter cs_step = %g must be positive and finite", step);
    if (!(h >= 0.0) || !isfinite(h))
        FAIL(c, "doStep: communicationStepSize = %g must be non-negative and finite", h);
    scale = fmax(1.0, fabs(t0));
    if (fabs(c->s.r[VR_time] - t0) > 1e-9 * scale)
        FAIL(c, "doStep: currentCommunicationPoint = %.17g but the FMU is at t = %.17g", t0, c->s.r[VR_time]);
    if (c->s.terminated_by_model)
        FAIL(c, "doStep: the model requested termination at t = %.17g", c->s.r[VR_time]);

    t = t0;
    t_end = t0 + h;
    scale = fmax(1.0, fabs(t_end));
    for (i = 0; i < N_STATES; i++) x0[i] = c->s.r[STATE_VRS[i]];
    if (c->s.z_stale) {
        put_states(c, t, x0);
        compute_indicators(c, c->s.z_prev);
        c->s.z_stale = 0;
    }

    while (t_end - t > 1e-12 * scale) {
        double dt = fmin(step, t_end - t);
        int time_event = 0, state_event = 0, step_event = 0;
        if (t_end - (t + dt) < 1e-9 * step) dt = t_end - t;
        if (c->s.next_time_defined && c->s.next_time <= t + dt) {
            dt = c->s.next_time > t ? c->s.next_time - t : 0.0;
            time_event = 1;
        }
        for (i = 0; i < N_STATES; i++) x0[i] = c->s.r[STATE_VRS[i]];
        if (dt > 0.0) rk4(c, t, x0, dt, x1);
        else memcpy(x1, x0, sizeof x1);
        for (i = 0; i < N_STATES; i++)
            if (!isfinite(x1[i]))
                FAIL(c, "doStep: state '%s' became %g at t = %.17g (cs_step = %g may be too large)",
                     real_name(STATE_VRS[i]), x1[i], t + dt, step);
#if N_EVENT_INDICATORS > 0
        if (dt > 0.0) {
            double z1[N_EVENT_INDICATORS];
            indicators_at(c, t + dt, x1, z1);
            if (crossed(c->s.z_prev, z1)) {
                double lo = 0.0, hi = dt;
                int it;
                for (it = 0; it < 200 && hi - lo > 4.0 * DBL_EPSILON * fmax(1.0, fabs(t)); it++) {
                    double mid = 0.5 * (lo + hi), xm[N_STATES_ALLOC], zm[N_EVENT_INDICATORS];
                    rk4(c, t, x0, mid, xm);
                    indicators_at(c, t + mid, xm, zm);
                    if (crossed(c->s.z_prev, zm)) hi = mid;
                    else lo = mid;
                }
                if (hi < dt) {
                    rk4(c, t, x0, hi, x1);
                    dt = hi;
                    time_event = 0;
                }
                state_event = 1;
            }
        }
#endif
        put_states(c, t + dt, x1);
        t += dt;
#if NEEDS_COMPLETED_STEP
        if (dt > 0.0) {
            int term = 0;
            run_completed_step(c, &step_event, &term);
            if (term) {
                *terminate = 1;
                *last_time = t;
                return CORE_OK;
            }
        }
#endif
        if (time_event || state_event || step_event) {
            int term = 0;
            if (++events > CORE_MAX_EVENTS_PER_STEP)
                FAIL(c, "doStep: more than %d events between t = %.17g and t = %.17g (chattering?)",
                     CORE_MAX_EVENTS_PER_STEP, t0, t_end);
            run_event_update(c, NULL, &term);
            if (term) {
                *terminate = 1;
                *last_time = t;
                return CORE_OK;
            }
        }
        compute_indicators(c, c->s.z_prev);
    }
    c->s.r[VR_time] = t_end;
    c->dirty = 1;
    *last_time = t_end;
    return CORE_OK;
}

/* ---- directional and adjoint derivatives -------------------------------- */

#if PROVIDES_DIRECTIONAL_DERIVATIVE
/* Row (derivative, then output) and column (state, then input) of each value
 * reference in the partials, -1 where none; tables built on first use. */
static int ROW_OF[N_REALS], COL_OF[N_REALS];
static int index_built = 0;

static void build_index(void) {
    int i;
    if (index_built) return;
    for (i = 0; i < N_REALS; i++) ROW_OF[i] = COL_OF[i] = -1;
    for (i = 0; i < N_STATES; i++) ROW_OF[DERIVATIVE_VRS[i]] = i;
    for (i = 0; i < N_OUTPUTS; i++) ROW_OF[OUTPUT_VRS[i]] = N_STATES + i;
    for (i = 0; i < N_STATES; i++) COL_OF[STATE_VRS[i]] = i;
    for (i = 0; i < N_INPUTS; i++) COL_OF[INPUT_VRS[i]] = N_STATES + i;
    index_built = 1;
}

static int row_of(unsigned int vr) { return vr < N_REALS ? ROW_OF[vr] : -1; }
static int col_of(unsigned int vr) { return vr < N_REALS ? COL_OF[vr] : -1; }
#endif

/* sens = J seed (adjoint: J^T seed) over the partials J of model_partials; only the
 * seed's nonzero entries are visited, so a unit seed costs one column (row). */
int core_directional(Core *c, const unsigned int unknown[], size_t nu,
                     const unsigned int known[], size_t nk,
                     const double seed[], double sens[], int adjoint) {
#if PROVIDES_DIRECTIONAL_DERIVATIVE && DIRECTIONAL_DERIVATIVE_FAILS
    (void)unknown; (void)nu; (void)known; (void)nk; (void)seed; (void)sens; (void)adjoint;
    FAIL(c, "directional derivative: not implemented for this model (internal error)");
#elif PROVIDES_DIRECTIONAL_DERIVATIVE
    enum { NROW = N_STATES + N_OUTPUTS, NCOL = N_STATES + N_INPUTS };
    double J[(NROW > 0 ? NROW : 1) * (NCOL > 0 ? NCOL : 1)];
    size_t a, b;
    build_index();
    for (a = 0; a < nu; a++)
        if (row_of(unknown[a]) < 0)
            FAIL(c, "directional derivative: unknown '%s' (value reference %u) is not a state derivative or output",
                 real_name(unknown[a]), unknown[a]);
    for (b = 0; b < nk; b++)
        if (col_of(known[b]) < 0)
            FAIL(c, "directional derivative: known '%s' (value reference %u) is not a continuous state or input",
                 real_name(known[b]), known[b]);
    ensure_evaluated(c);
#if PARTIALS_BY_COLUMN
    if (!adjoint) {   /* one nonzero seed entry: evaluate that column only */
        size_t nz = 0, which = 0;
        for (b = 0; b < nk; b++)
            if (seed[b] != 0.0) { nz++; which = b; }
        if (nz <= 1) {
            double Jcol[NROW > 0 ? NROW : 1];
            for (a = 0; a < nu; a++) sens[a] = 0.0;
            if (nz == 0) return CORE_OK;
            memset(Jcol, 0, sizeof Jcol);
            model_partials_column(c->s.r, col_of(known[which]), Jcol);
            for (a = 0; a < nu; a++) sens[a] = Jcol[row_of(unknown[a])] * seed[which];
            return CORE_OK;
        }
    }
#endif
    memset(J, 0, sizeof J);
    model_partials(c->s.r, J);
    if (!adjoint) {
        for (a = 0; a < nu; a++) sens[a] = 0.0;
        for (b = 0; b < nk; b++) {
            const int col = col_of(known[b]);
            if (seed[b] == 0.0) continue;
            for (a = 0; a < nu; a++) sens[a] += J[row_of(unknown[a]) * NCOL + col] * seed[b];
        }
    } else {
        for (b = 0; b < nk; b++) sens[b] = 0.0;
        for (a = 0; a < nu; a++) {
            const int row = row_of(unknown[a]);
            if (seed[a] == 0.0) continue;
            for (b = 0; b < nk; b++) sens[b] += J[row * NCOL + col_of(known[b])] * seed[a];
        }
    }
    return CORE_OK;
#else
    (void)unknown; (void)nu; (void)known; (void)nk; (void)seed; (void)sens; (void)adjoint;
    FAIL(c, "directional derivatives are not provided by this FMU (providesDirectionalDerivative is false)");
#endif
}

/* ---- FMU state ---------------------------------------------------------- */

static uint32_t token_hash(void) {
    const char *p = INSTANTIATION_TOKEN;
    uint32_t h = 2166136261u;
    while (*p) h = (h ^ (unsigned char)*p++) * 16777619u;
    return h;
}

#define SERIAL_HEADER (sizeof SERIAL_MAGIC + 2 * sizeof(uint32_t))

int core_get_fmu_state(Core *c, void **state) {
    FAULT_HOOK("get_fmu_state");
#if CAN_GET_AND_SET_FMU_STATE && FMU_STATE_FAILS
    (void)state;
    FAIL(c, "get FMU state: the model's state cannot be captured (internal error)");
#elif CAN_GET_AND_SET_FMU_STATE
    if (!*state) *state = malloc(sizeof(CoreState));
    if (!*state) FAIL(c, "get FMU state: out of memory");
    memcpy(*state, &c->s, sizeof(CoreState));
    return CORE_OK;
#else
    (void)state;
    FAIL(c, "get FMU state: not supported by this FMU (canGetAndSetFMUstate is false)");
#endif
}

int core_set_fmu_state(Core *c, const void *state) {
#if CAN_GET_AND_SET_FMU_STATE
    if (!state) FAIL(c, "set FMU state: the state is NULL");
    memcpy(&c->s, state, sizeof(CoreState));
    c->dirty = 1;
    return CORE_OK;
#else
    (void)state;
    FAIL(c, "set FMU state: not supported by this FMU (canGetAndSetFMUstate is false)");
#endif
}

int core_free_fmu_state(Core *c, void **state) {
    (void)c;
    if (state && *state) {
        free(*state);
        *state = NULL;
    }
    return CORE_OK;
}

size_t core_serialized_size(void) {
    return SERIAL_HEADER + sizeof(CoreState);
}

int core_serialize(Core *c, const void *state, unsigned char *buf, size_t size) {
#if CAN_SERIALIZE_FMU_STATE
    uint32_t hdr[2];
    if (!state) FAIL(c, "serialize FMU state: the state is NULL");
    if (size < core_serialized_size())
        FAIL(c, "serialize FMU state: buffer of %lu bytes, need %lu", (unsigned long)size,
             (unsigned long)core_serialized_size());
    hdr[0] = token_hash();
    hdr[1] = (uint32_t)sizeof(CoreState);
    memcpy(buf, SERIAL_MAGIC, sizeof SERIAL_MAGIC);
    memcpy(buf + sizeof SERIAL_MAGIC, hdr, sizeof hdr);
    memcpy(buf + SERIAL_HEADER, state, sizeof(CoreState));
    return CORE_OK;
#else
    (void)state; (void)buf; (void)size;
    FAIL(c, "serialize FMU state: not supported by this FMU (canSerializeFMUstate is false)");
#endif
}

int core_deserialize(Core *c, const unsigned char *buf, size_t size, void **state) {
#if CAN_SERIALIZE_FMU_STATE
    uint32_t hdr[2];
    if (size != core_serialized_size() || memcmp(buf, SERIAL_MAGIC, sizeof SERIAL_MAGIC) != 0)
        FAIL(c, "deserialize FMU state: %lu bytes are not a state serialized by this FMU", (unsigned long)size);
    memcpy(hdr, buf + sizeof SERIAL_MAGIC, sizeof hdr);
    if (hdr[0] != token_hash() || hdr[1] != (uint32_t)sizeof(CoreState))
        FAIL(c, "deserialize FMU state: the state was serialized by a different FMU");
    if (!*state) *state = malloc(sizeof(CoreState));
    if (!*state) FAIL(c, "deserialize FMU state: out of memory");
    memcpy(*state, buf + SERIAL_HEADER, sizeof(CoreState));
    return CORE_OK;
#else
    (void)buf; (void)size; (void)state;
    FAIL(c, "deserialize FMU state: not supported by this FMU (canSerializeFMUstate is false)");
#endif
}
