/*
 * fmukf's exported estimator as an FMI 2.0 Co-Simulation FMU: the FMI 2 face of the shared
 * estimator (estimator.h: the filter and the nested plant; fmu_state.h: the FMU state).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "estimator.h"
#include "fmu_state.h"
#include "messages.h"
#include "fmi2Functions.h"

typedef struct {
    Est *e;
    fmi2CallbackFunctions cb;   /* a copy: the host's struct may be gone after instantiate */
    char name[256];
    double start;
} Fmu2;

static void host_log(void *env, int status, const char *category, const char *message) {
    Fmu2 *f = (Fmu2 *)env;
    if (f->cb.logger)
        f->cb.logger(f->cb.componentEnvironment, f->name, (fmi2Status)status, category, "%s",
                     message);
}

#define EST(c) (((Fmu2 *)(c))->e)
#define LOG(c) (&EST(c)->log)
#define ST(s) ((fmi2Status)(s))
/* An instance the host must give: NULL is fmi2Error (there is no logger to say why). */
#define LIVE(c) do { if (!(c)) return fmi2Error; } while (0)

/* 1, after a message naming `call`, when n values are asked for but vr or v is NULL. */
static int null_arrays(fmi2Component c, const char *call, size_t n, const void *vr,
                       const void *v) {
    if (n == 0 || (vr && v)) return 0;
    est_log(LOG(c), EST_ERROR, "%s: the %s array is NULL with %zu values", call,
            vr ? "value" : "value-reference", n);
    return 1;
}

/* 1, after a message naming `call`, when the pointer p it writes through is NULL. */
static int null_out(fmi2Component c, const char *call, const void *p, const char *what) {
    if (p) return 0;
    est_log(LOG(c), EST_ERROR, "%s: %s is NULL", call, what);
    return 1;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    Fmu2 *f = calloc(1, sizeof(Fmu2));
    (void)visible;
    if (!f) return NULL;
    if (cb) memcpy(&f->cb, cb, sizeof f->cb);
    snprintf(f->name, sizeof f->name, "%s", name ? name : "fmukf");
    if (type != fmi2CoSimulation) {
        host_log(f, fmi2Error, "logStatusError", "the estimator is a Co-Simulation FMU only");
        free(f);
        return NULL;
    }
    f->e = est_new(f->name, guid, resources, 1, logging, host_log, f);
    if (!f->e) { free(f); return NULL; }
    return f;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    est_free(EST(c));
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop) {
    LIVE(c);
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    ((Fmu2 *)c)->start = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    LIVE(c);
    return ST(est_enter_init(EST(c), ((Fmu2 *)c)->start));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    LIVE(c);
    return ST(est_exit_init(EST(c)));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    LIVE(c);
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    LIVE(c);
    ((Fmu2 *)c)->start = 0.0;
    return ST(est_reset(EST(c)));
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    LIVE(c);
    (void)no_prior;
    return ST(est_do_step(EST(c), t, h, "fmi2DoStep"));
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    LIVE(c);
    est_log(LOG(c), EST_ERROR, "fmi2CancelStep: fmi2DoStep runs synchronously, there is no "
            "step in progress to cancel");
    return fmi2Error;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    LIVE(c);
    if (null_arrays(c, "fmi2GetReal", n, vr, v)) return fmi2Error;
    return ST(est_get(EST(c), vr, n, v));
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    LIVE(c);
    if (null_arrays(c, "fmi2SetReal", n, vr, v)) return fmi2Error;
    return ST(est_set(EST(c), vr, n, v));
}

static fmi2Status none(fmi2Component c, const char *what, size_t n) {
    if (n == 0) return fmi2OK;
    est_log(LOG(c), EST_ERROR, "the estimator has no %s variables", what);
    return fmi2Error;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    LIVE(c);
    (void)vr; (void)v; return none(c, "Integer", n);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    LIVE(c);
    (void)vr; (void)v; return none(c, "Integer", n);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    LIVE(c);
    (void)vr; (void)v; return none(c, "Boolean", n);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    LIVE(c);
    (void)vr; (void)v; return none(c, "Boolean", n);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    LIVE(c);
    (void)vr; (void)v; return none(c, "String", n);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    LIVE(c);
    (void)vr; (void)v; return none(c, "String", n);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    LIVE(c);
    return ST(est_debug_logging(LOG(c), on, n, cats, "fmi2SetDebugLogging"));
}

/* ---- FMU state ---- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    LIVE(c);
    if (null_out(c, "fmi2GetFMUstate", state, "the FMU state pointer")) return fmi2Error;
    return ST(est_state_get(EST(c), state));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    LIVE(c);
    return ST(est_state_set(EST(c), state));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    LIVE(c);
    est_state_free(EST(c), state);
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    LIVE(c);
    if (null_out(c, "fmi2SerializedFMUstateSize", size, "the size pointer")) return fmi2Error;
    return ST(est_state_size(EST(c), state, size, "fmi2SerializedFMUstateSize"));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte data[], size_t size) {
    LIVE(c);
    return ST(est_serialize(EST(c), state, (unsigned char *)data, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte data[], size_t size,
                                   fmi2FMUstate *state) {
    LIVE(c);
    if (null_out(c, "fmi2DeSerializeFMUstate", state, "the FMU state pointer")) return fmi2Error;
    return ST(est_deserialize(EST(c), (const unsigned char *)data, size, state));
}

/* ---- not provided ---- */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t na,
                                        const fmi2ValueReference b[], size_t nb,
                                        const fmi2Real dv[], fmi2Real out[]) {
    LIVE(c);
    (void)a; (void)na; (void)b; (void)nb; (void)dv; (void)out;
    est_log(LOG(c), EST_ERROR, "no directional derivatives");
    return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer o[], const fmi2Real v[]) {
    LIVE(c);
    (void)vr; (void)n; (void)o; (void)v;
    est_log(LOG(c), EST_ERROR, "no input derivatives");
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer o[], fmi2Real v[]) {
    LIVE(c);
    (void)vr; (void)n; (void)o; (void)v;
    est_log(LOG(c), EST_ERROR, "no output derivatives");
    return fmi2Error;
}
/* ---- Model Exchange: not this FMU's interface (fmi2Instantiate refuses it), exported
 * because importers such as fmuloader resolve every FMI 2 function at load; each answers
 * fmi2Error with a message ---- */

static fmi2Status not_me(fmi2Component c, const char *call) {
    LIVE(c);
    est_log(LOG(c), EST_ERROR, "%s: the estimator is a Co-Simulation FMU, it has no Model "
            "Exchange interface", call);
    return fmi2Error;
}
fmi2Status fmi2EnterEventMode(fmi2Component c) { return not_me(c, "fmi2EnterEventMode"); }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    (void)info;
    return not_me(c, "fmi2NewDiscreteStates");
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    return not_me(c, "fmi2EnterContinuousTimeMode");
}
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean no_prior,
                                       fmi2Boolean *enter_event_mode, fmi2Boolean *terminate) {
    (void)no_prior; (void)enter_event_mode; (void)terminate;
    return not_me(c, "fmi2CompletedIntegratorStep");
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) {
    (void)t;
    return not_me(c, "fmi2SetTime");
}
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    (void)x; (void)n;
    return not_me(c, "fmi2SetContinuousStates");
}
#define NO_ME_ARRAY(F)                                                                        \
    fmi2Status F(fmi2Component c, fmi2Real v[], size_t n) {                                   \
        (void)v; (void)n; return not_me(c, #F);                                               \
    }
NO_ME_ARRAY(fmi2GetDerivatives) NO_ME_ARRAY(fmi2GetEventIndicators)
NO_ME_ARRAY(fmi2GetContinuousStates) NO_ME_ARRAY(fmi2GetNominalsOfContinuousStates)

/* ---- status (FMI 2.0 section 4.2.3) ----
 * The slave's fmi2DoStep is synchronous (canRunAsynchronuously is not declared): it never
 * returns fmi2Pending, so there is no asynchronous step whose fmi2DoStepStatus or
 * fmi2PendingStatus could be told; it never returns fmi2Discard either, so it never asks to
 * terminate (fmi2Terminated: fmi2False). fmi2LastSuccessfulTime is the end of the last
 * communication step done. A status the slave cannot give is fmi2Discard, with a message. */

static const char *kind_name(fmi2StatusKind s) {
    static const char *names[] = {"fmi2DoStepStatus", "fmi2PendingStatus",
                                  "fmi2LastSuccessfulTime", "fmi2Terminated"};
    return (unsigned)s < 4 ? names[s] : NULL;
}

/* fmi2Discard after a message: kind s asked of `call`, which answers the kind `defined` (NULL:
 * FMI 2 defines no status for `call`); s == defined here only for the asynchronous kinds. */
static fmi2Status no_status(fmi2Component c, const char *call, fmi2StatusKind s,
                            const char *defined) {
    const char *name = kind_name(s);
    if (!name)
        est_log(LOG(c), EST_DISCARD, "%s: status kind %d is not one of FMI 2's (0 to 3)", call,
                (int)s);
    else if (defined && !strcmp(name, defined))
        est_log(LOG(c), EST_DISCARD, "%s(%s): fmi2DoStep runs synchronously and never returns "
                "fmi2Pending, so there is no asynchronous step to report on", call, name);
    else if (defined)
        est_log(LOG(c), EST_DISCARD, "%s(%s): not a status of %s (it answers %s)", call, name,
                call, defined);
    else
        est_log(LOG(c), EST_DISCARD, "%s(%s): FMI 2 defines no status for %s", call, name, call);
    return fmi2Discard;
}

static fmi2Status null_value(fmi2Component c, const char *call) {
    est_log(LOG(c), EST_ERROR, "%s: the value pointer is NULL", call);
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    LIVE(c);
    (void)v;
    return no_status(c, "fmi2GetStatus", s, "fmi2DoStepStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    LIVE(c);
    if (!v) return null_value(c, "fmi2GetRealStatus");
    if (s != fmi2LastSuccessfulTime)
        return no_status(c, "fmi2GetRealStatus", s, "fmi2LastSuccessfulTime");
    *v = EST(c)->t_comm;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    LIVE(c);
    (void)v;
    return no_status(c, "fmi2GetIntegerStatus", s, NULL);
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    LIVE(c);
    if (!v) return null_value(c, "fmi2GetBooleanStatus");
    if (s != fmi2Terminated) return no_status(c, "fmi2GetBooleanStatus", s, "fmi2Terminated");
    *v = fmi2False;
    return fmi2OK;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    LIVE(c);
    (void)v;
    return no_status(c, "fmi2GetStringStatus", s, "fmi2PendingStatus");
}
