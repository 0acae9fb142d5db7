/*
 * fmukf's exported estimator as an FMI 3.0 Co-Simulation FMU: the FMI 3 face of the shared
 * estimator (estimator.h: the filter and the nested plant; fmu_state.h: the FMU state).
 * Float64 variables only; no event mode, clocks, intermediate update, early return or
 * configuration mode (each answers fmi3Error with a message).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "estimator.h"
#include "fmu_state.h"
#include "messages.h"
#include "fmi3Functions.h"

typedef struct {
    Est *e;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log_message;
} Fmu3;

static void host_log(void *env, int status, const char *category, const char *message) {
    Fmu3 *f = (Fmu3 *)env;
    if (f->log_message) f->log_message(f->env, (fmi3Status)status, category, message);
}

#define EST(c) (((Fmu3 *)(c))->e)
#define LOG(c) (&EST(c)->log)
#define ST(s) ((fmi3Status)(s))
/* An instance the host must give: NULL is fmi3Error (there is no logger to say why). */
#define LIVE(c) do { if (!(c)) return fmi3Error; } while (0)

/* 1, after a message naming `call`, when n values are asked for but vr or v is NULL. */
static int null_arrays(fmi3Instance c, const char *call, size_t n, const void *vr,
                       const void *v) {
    if (n == 0 || (vr && v)) return 0;
    est_log(LOG(c), EST_ERROR, "%s: the %s array is NULL with %zu values", call,
            vr ? "value" : "value-reference", n);
    return 1;
}

/* 1, after a message naming `call`, when the pointer p it writes through is NULL. */
static int null_out(fmi3Instance c, const char *call, const void *p, const char *what) {
    if (p) return 0;
    est_log(LOG(c), EST_ERROR, "%s: %s is NULL", call, what);
    return 1;
}

static fmi3Status unsupported(fmi3Instance c, const char *what) {
    LIVE(c);
    est_log(LOG(c), EST_ERROR, "%s: not supported by the estimator FMU", what);
    return fmi3Error;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n,
                               const fmi3String categories[]) {
    LIVE(c);
    return ST(est_debug_logging(LOG(c), on, n, categories, "fmi3SetDebugLogging"));
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean logging, fmi3Boolean event_mode, fmi3Boolean early_return,
    const fmi3ValueReference required[], size_t n_required, fmi3InstanceEnvironment env,
    fmi3LogMessageCallback log_message, fmi3IntermediateUpdateCallback intermediate) {
    Fmu3 *f = calloc(1, sizeof(Fmu3));
    (void)visible; (void)early_return; (void)required; (void)intermediate;
    if (!f) return NULL;
    f->env = env;
    f->log_message = log_message;
    if (event_mode || n_required) {
        host_log(f, fmi3Error, "logStatusError", event_mode
                 ? "fmi3InstantiateCoSimulation: the estimator has no event mode "
                   "(hasEventMode is false)"
                 : "fmi3InstantiateCoSimulation: the estimator offers no intermediate variables");
        free(f);
        return NULL;
    }
    f->e = est_new(name, token, resources, 0, logging, host_log, f);
    if (!f->e) { free(f); return NULL; }
    return f;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resources,
                                          fmi3Boolean visible, fmi3Boolean logging,
                                          fmi3InstanceEnvironment env,
                                          fmi3LogMessageCallback log_message) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging;
    if (log_message)
        log_message(env, fmi3Error, "logStatusError",
                    "fmi3InstantiateModelExchange: the estimator is a Co-Simulation FMU only");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log_message,
    fmi3ClockUpdateCallback clock_update, fmi3LockPreemptionCallback lock,
    fmi3UnlockPreemptionCallback unlock) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging;
    (void)clock_update; (void)lock; (void)unlock;
    if (log_message)
        log_message(env, fmi3Error, "logStatusError",
                    "fmi3InstantiateScheduledExecution: the estimator is a Co-Simulation FMU only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) {
    if (!c) return;
    est_free(EST(c));
    free(c);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tol_defined, fmi3Float64 tol,
                                       fmi3Float64 start, fmi3Boolean stop_defined,
                                       fmi3Float64 stop) {
    LIVE(c);
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    return ST(est_enter_init(EST(c), start));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    LIVE(c);
    return ST(est_exit_init(EST(c)));
}

fmi3Status fmi3Terminate(fmi3Instance c) {
    LIVE(c);
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance c) {
    LIVE(c);
    return ST(est_reset(EST(c)));
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no_prior,
                      fmi3Boolean *event_handling_needed, fmi3Boolean *terminate,
                      fmi3Boolean *early_return, fmi3Float64 *last_successful_time) {
    int s;
    LIVE(c);
    s = est_do_step(EST(c), t, h, "fmi3DoStep");
    (void)no_prior;
    if (event_handling_needed) *event_handling_needed = fmi3False;
    if (terminate) *terminate = fmi3False;
    if (early_return) *early_return = fmi3False;
    /* the end of the last communication step done: t + h after this one, else unchanged */
    if (last_successful_time) *last_successful_time = EST(c)->t_comm;
    return ST(s);
}

/* ---- Float64 variables (all of them scalars) ---- */

static fmi3Status scalars(fmi3Instance c, const char *call, size_t nvr, size_t n) {
    if (nvr == n) return fmi3OK;
    est_log(LOG(c), EST_ERROR, "%s: nValues = %zu must equal nValueReferences = %zu (all "
            "variables are scalars)", call, n, nvr);
    return fmi3Error;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 v[], size_t n) {
    LIVE(c);
    if (scalars(c, "fmi3GetFloat64", nvr, n) || null_arrays(c, "fmi3GetFloat64", nvr, vr, v)) return fmi3Error;
    return ST(est_get(EST(c), vr, nvr, v));
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 v[], size_t n) {
    LIVE(c);
    if (scalars(c, "fmi3SetFloat64", nvr, n) || null_arrays(c, "fmi3SetFloat64", nvr, vr, v)) return fmi3Error;
    return ST(est_set(EST(c), vr, nvr, v));
}

/* ---- the other types: the estimator has no variables of them ---- */

static fmi3Status none(fmi3Instance c, const char *type, size_t nvr) {
    LIVE(c);
    if (nvr == 0) return fmi3OK;
    est_log(LOG(c), EST_ERROR, "the estimator has no %s variables", type);
    return fmi3Error;
}

#define NO_TYPE(T)                                                                            \
    fmi3Status fmi3Get##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,          \
                          fmi3##T v[], size_t n) {                                            \
        (void)vr; (void)v; (void)n; return none(c, #T, nvr);                                  \
    }                                                                                         \
    fmi3Status fmi3Set##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,          \
                          const fmi3##T v[], size_t n) {                                      \
        (void)vr; (void)v; (void)n; return none(c, #T, nvr);                                  \
    }
NO_TYPE(Float32) NO_TYPE(Int8) NO_TYPE(UInt8) NO_TYPE(Int16) NO_TYPE(UInt16) NO_TYPE(Int32)
NO_TYPE(UInt32) NO_TYPE(Int64) NO_TYPE(UInt64) NO_TYPE(Boolean) NO_TYPE(String)

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                         size_t sizes[], fmi3Binary v[], size_t n) {
    LIVE(c);
    (void)vr; (void)sizes; (void)v; (void)n; return none(c, "Binary", nvr);
}
fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                         const size_t sizes[], const fmi3Binary v[], size_t n) {
    LIVE(c);
    (void)vr; (void)sizes; (void)v; (void)n; return none(c, "Binary", nvr);
}
fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock v[]) {
    LIVE(c);
    (void)vr; (void)v; return none(c, "Clock", nvr);
}
fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock v[]) {
    LIVE(c);
    (void)vr; (void)v; return none(c, "Clock", nvr);
}

/* ---- FMU state ---- */

fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *state) {
    LIVE(c);
    if (null_out(c, "fmi3GetFMUState", state, "the FMU state pointer")) return fmi3Error;
    return ST(est_state_get(EST(c), state));
}

fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState state) {
    LIVE(c);
    return ST(est_state_set(EST(c), state));
}

fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *state) {
    LIVE(c);
    est_state_free(EST(c), state);
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState state, size_t *size) {
    LIVE(c);
    if (null_out(c, "fmi3SerializedFMUStateSize", size, "the size pointer")) return fmi3Error;
    return ST(est_state_size(EST(c), state, size, "fmi3SerializedFMUStateSize"));
}

fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState state, fmi3Byte data[],
                                 size_t size) {
    LIVE(c);
    return ST(est_serialize(EST(c), state, data, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte data[], size_t size,
                                   fmi3FMUState *state) {
    LIVE(c);
    if (null_out(c, "fmi3DeserializeFMUState", state, "the FMU state pointer")) return fmi3Error;
    return ST(est_deserialize(EST(c), data, size, state));
}

/* ---- not provided ---- */

fmi3Status fmi3EnterEventMode(fmi3Instance c) { return unsupported(c, "fmi3EnterEventMode"); }
fmi3Status fmi3EnterStepMode(fmi3Instance c) { return unsupported(c, "fmi3EnterStepMode"); }
fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) {
    LIVE(c);
    return unsupported(c, "fmi3EnterConfigurationMode");
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) {
    LIVE(c);
    return unsupported(c, "fmi3ExitConfigurationMode");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) {
    LIVE(c);
    return unsupported(c, "fmi3EvaluateDiscreteStates");
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *need_update,
                                    fmi3Boolean *terminate, fmi3Boolean *nominals_changed,
                                    fmi3Boolean *values_changed, fmi3Boolean *next_defined,
                                    fmi3Float64 *next) {
    LIVE(c);
    (void)need_update; (void)terminate; (void)nominals_changed; (void)values_changed;
    (void)next_defined; (void)next;
    return unsupported(c, "fmi3UpdateDiscreteStates");
}
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr, size_t *n) {
    LIVE(c);
    (void)vr; (void)n;
    return unsupported(c, "fmi3GetNumberOfVariableDependencies");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent,
                                       size_t elements_dependent[], fmi3ValueReference independents[],
                                       size_t elements_independents[], fmi3DependencyKind kinds[],
                                       size_t n) {
    LIVE(c);
    (void)dependent; (void)elements_dependent; (void)independents; (void)elements_independents;
    (void)kinds; (void)n;
    return unsupported(c, "fmi3GetVariableDependencies");
}
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference unknowns[],
                                        size_t n_unknowns, const fmi3ValueReference knowns[],
                                        size_t n_knowns, const fmi3Float64 seed[], size_t n_seed,
                                        fmi3Float64 sensitivity[], size_t n_sensitivity) {
    LIVE(c);
    (void)unknowns; (void)n_unknowns; (void)knowns; (void)n_knowns; (void)seed; (void)n_seed;
    (void)sensitivity; (void)n_sensitivity;
    return unsupported(c, "fmi3GetDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference unknowns[],
                                    size_t n_unknowns, const fmi3ValueReference knowns[],
                                    size_t n_knowns, const fmi3Float64 seed[], size_t n_seed,
                                    fmi3Float64 sensitivity[], size_t n_sensitivity) {
    LIVE(c);
    (void)unknowns; (void)n_unknowns; (void)knowns; (void)n_knowns; (void)seed; (void)n_seed;
    (void)sensitivity; (void)n_sensitivity;
    return unsupported(c, "fmi3GetAdjointDerivative");
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Int32 orders[], fmi3Float64 v[], size_t n) {
    LIVE(c);
    (void)vr; (void)nvr; (void)orders; (void)v; (void)n;
    return unsupported(c, "fmi3GetOutputDerivatives");
}
fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier q[]) {
    LIVE(c);
    (void)vr; (void)nvr; (void)intervals; (void)q;
    return unsupported(c, "fmi3GetIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier q[]) {
    LIVE(c);
    (void)vr; (void)nvr; (void)counters; (void)resolutions; (void)q;
    return unsupported(c, "fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                               fmi3Float64 shifts[]) {
    LIVE(c);
    (void)vr; (void)nvr; (void)shifts;
    return unsupported(c, "fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    LIVE(c);
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    return unsupported(c, "fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 intervals[]) {
    LIVE(c);
    (void)vr; (void)nvr; (void)intervals;
    return unsupported(c, "fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    LIVE(c);
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    return unsupported(c, "fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    LIVE(c);
    (void)vr; (void)nvr; (void)shifts;
    return unsupported(c, "fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    LIVE(c);
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    return unsupported(c, "fmi3SetShiftFraction");
}

/* ---- Model Exchange and Scheduled Execution: not this FMU's interfaces (exported because
 * importers such as FMPy resolve every FMI 3 function at load) ---- */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) {
    LIVE(c);
    return unsupported(c, "fmi3EnterContinuousTimeMode");
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean no_prior,
                                       fmi3Boolean *enter_event_mode, fmi3Boolean *terminate) {
    LIVE(c);
    (void)no_prior; (void)enter_event_mode; (void)terminate;
    return unsupported(c, "fmi3CompletedIntegratorStep");
}
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) {
    LIVE(c);
    (void)t;
    return unsupported(c, "fmi3SetTime");
}
fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n) {
    LIVE(c);
    (void)x; (void)n;
    return unsupported(c, "fmi3SetContinuousStates");
}
#define NO_ARRAY(F)                                                                           \
    fmi3Status F(fmi3Instance c, fmi3Float64 v[], size_t n) {                                 \
        (void)v; (void)n; return unsupported(c, #F);                                          \
    }
NO_ARRAY(fmi3GetContinuousStateDerivatives) NO_ARRAY(fmi3GetEventIndicators)
NO_ARRAY(fmi3GetContinuousStates) NO_ARRAY(fmi3GetNominalsOfContinuousStates)
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) {
    LIVE(c);
    (void)n;
    return unsupported(c, "fmi3GetNumberOfEventIndicators");
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) {
    LIVE(c);
    (void)n;
    return unsupported(c, "fmi3GetNumberOfContinuousStates");
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clock, fmi3Float64 t) {
    LIVE(c);
    (void)clock; (void)t;
    return unsupported(c, "fmi3ActivateModelPartition");
}
