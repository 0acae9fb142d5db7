/*
 * FMI 2.0 wrapper: Model Exchange and Co-Simulation in one binary, over the
 * version-independent instance in core.c. Only Real variables exist.
 *
 * Non-standard behaviour (as in Dymola's FMUs): in Co-Simulation,
 * fmi2SetReal on a continuous state at a communication point sets that state,
 * and the next fmi2DoStep starts from it (see core.c).
 */
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "fmi2Functions.h"
#include "core.h"

typedef struct {
    Core *core;
    fmi2CallbackFunctions cb;
} Instance2;

static void forward_log(void *env, const char *name, int status, const char *category, const char *message) {
    Instance2 *inst = (Instance2 *)env;
    if (inst->cb.logger)
        /* the FMI 2 logger takes a printf format: pass the formatted text as an argument */
        inst->cb.logger(inst->cb.componentEnvironment, name, (fmi2Status)status, category, "%s", message);
}

#define CORE(c) (((Instance2 *)(c))->core)
#define CHECK(c) do { if (!(c)) return fmi2Error; } while (0)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories; (void)categories;
    CHECK(c);
    CORE(c)->logging_on = loggingOn;
    return fmi2OK;
}

#if READS_RESOURCES
static int hex_value(char ch) {
    return ch >= '0' && ch <= '9' ? ch - '0' : ch >= 'a' && ch <= 'f' ? ch - 'a' + 10
         : ch >= 'A' && ch <= 'F' ? ch - 'A' + 10 : -1;
}

/* The path of the local file URI uri (file:///path, file:/path, file://localhost/path; RFC
 * 8089), percent escapes decoded, into out (cap bytes); NULL if uri is not one. */
static const char *uri_path(const char *uri, char *out, size_t cap) {
    const char *p = uri;
    size_t k = 0;
    if (!uri || strncasecmp(p, "file:", 5)) return NULL;
    p += 5;
    if (!strncmp(p, "//", 2)) {
        p += 2;
        if (!strncasecmp(p, "localhost", 9)) p += 9;
    }
    if (*p != '/') return NULL;
    for (; *p; p++) {
        int ch = (unsigned char)*p;
        if (ch == '%') {
            const int hi = hex_value(p[1]), lo = hi < 0 ? -1 : hex_value(p[2]);
            if (lo < 0 || (hi == 0 && lo == 0)) return NULL;
            ch = hi * 16 + lo;
            p += 2;
        } else if (ch == '?' || ch == '#') {
            return NULL;
        }
        if (k + 1 >= cap) return NULL;
        out[k++] = (char)ch;
    }
    out[k] = 0;
    return out;
}
#endif

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance2 *inst;
    const char *resources = NULL;
#if READS_RESOURCES
    char folder[4096];
#endif
    (void)fmuResourceLocation; (void)visible;
    if (!functions) return NULL;
    if (!fmuGUID || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              "fmi2Instantiate: GUID does not match this FMU's modelDescription.xml");
        return NULL;
    }
    if ((fmuType == fmi2ModelExchange && !HAS_MODEL_EXCHANGE) || (fmuType == fmi2CoSimulation && !HAS_CO_SIMULATION)) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              fmuType == fmi2ModelExchange
                                  ? "fmi2Instantiate: this FMU does not support Model Exchange"
                                  : "fmi2Instantiate: this FMU does not support Co-Simulation");
        return NULL;
    }
#if READS_RESOURCES
    resources = uri_path(fmuResourceLocation, folder, sizeof folder);
    if (!resources) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              "fmi2Instantiate: fmuResourceLocation %s is not a local file URI "
                              "(file:///path, percent-encoded) of at most %d bytes",
                              fmuResourceLocation ? fmuResourceLocation : "(null)", (int)sizeof folder - 1);
        return NULL;
    }
#endif
    inst = (Instance2 *)calloc(1, sizeof(Instance2));
    if (!inst) return NULL;
    inst->cb = *functions;
    inst->core = core_new(fmuType == fmi2CoSimulation, instanceName, resources, forward_log, inst,
                          loggingOn);
    if (!inst->core) {
        free(inst);
        return NULL;
    }
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    core_free(CORE(c));
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    CHECK(c);
    return (fmi2Status)core_set_time(CORE(c), startTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)core_enter_initialization(CORE(c), CORE(c)->s.r[VR_time]);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)core_exit_initialization(CORE(c));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)core_terminate(CORE(c));
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)core_reset(CORE(c));
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    CHECK(c);
    return (fmi2Status)core_get_real(CORE(c), vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    (void)value;
    CHECK(c);
    return (fmi2Status)core_no_variables(CORE(c), "Integer", vr, nvr);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)value;
    CHECK(c);
    return (fmi2Status)core_no_variables(CORE(c), "Boolean", vr, nvr);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)value;
    CHECK(c);
    return (fmi2Status)core_no_variables(CORE(c), "String", vr, nvr);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    CHECK(c);
    return (fmi2Status)core_set_real(CORE(c), vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    (void)value;
    CHECK(c);
    return (fmi2Status)core_no_variables(CORE(c), "Integer", vr, nvr);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    (void)value;
    CHECK(c);
    return (fmi2Status)core_no_variables(CORE(c), "Boolean", vr, nvr);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)value;
    CHECK(c);
    return (fmi2Status)core_no_variables(CORE(c), "String", vr, nvr);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK(c);
    return (fmi2Status)core_get_fmu_state(CORE(c), FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK(c);
    return (fmi2Status)core_set_fmu_state(CORE(c), FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK(c);
    return (fmi2Status)core_free_fmu_state(CORE(c), FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    CHECK(c);
    *size = core_serialized_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    CHECK(c);
    return (fmi2Status)core_serialize(CORE(c), FMUstate, (unsigned char *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    CHECK(c);
    return (fmi2Status)core_deserialize(CORE(c), (const unsigned char *)serializedState, size, FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    CHECK(c);
    return (fmi2Status)core_directional(CORE(c), vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown, 0);
}

/* ---- Model Exchange ------------------------------------------------------ */

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)core_enter_event_mode(CORE(c));
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    int changed = 0, terminate = 0, defined = 0;
    double next = 0.0;
    fmi2Status status;
    CHECK(c);
    status = (fmi2Status)core_update_discrete(CORE(c), &changed, &terminate, &defined, &next);
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = terminate ? fmi2True : fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = changed ? fmi2True : fmi2False;
    eventInfo->nextEventTimeDefined = defined ? fmi2True : fmi2False;
    eventInfo->nextEventTime = next;
    return status;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)core_enter_continuous_mode(CORE(c));
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    int enter = 0, terminate = 0;
    fmi2Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK(c);
    status = (fmi2Status)core_completed_step(CORE(c), &enter, &terminate);
    *enterEventMode = enter ? fmi2True : fmi2False;
    *terminateSimulation = terminate ? fmi2True : fmi2False;
    return status;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    CHECK(c);
    return (fmi2Status)core_set_time(CORE(c), time);
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    CHECK(c);
    return (fmi2Status)core_set_states(CORE(c), x, nx);
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    CHECK(c);
    return (fmi2Status)core_get_derivatives(CORE(c), derivatives, nx);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    CHECK(c);
    return (fmi2Status)core_get_event_indicators(CORE(c), eventIndicators, ni);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    CHECK(c);
    return (fmi2Status)core_get_states(CORE(c), x, nx);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    CHECK(c);
    return (fmi2Status)core_get_nominals(CORE(c), x_nominal, nx);
}

/* ---- Co-Simulation ------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    CHECK(c);
    if (nvr == 0) return fmi2OK;
    core_log(CORE(c), CORE_ERROR, "logStatusError",
             "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs is false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    CHECK(c);
    if (nvr == 0) return fmi2OK;
    core_log(CORE(c), CORE_ERROR, "logStatusError",
             "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder is 0)");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    int terminate = 0;
    double last = 0.0;
    fmi2Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK(c);
    status = (fmi2Status)core_do_step(CORE(c), currentCommunicationPoint, communicationStepSize, &terminate, &last);
    if (status == fmi2OK && terminate) {
        /* FMI 2.0 section 4.2.2: a step cut short by the model's termination returns
         * fmi2Discard; fmi2GetBooleanStatus(fmi2Terminated) and
         * fmi2GetRealStatus(fmi2LastSuccessfulTime) then tell why and where. */
        core_log(CORE(c), CORE_DISCARD, "logStatusDiscard",
                 "fmi2DoStep: the model requested termination at t = %.17g, before the end of the "
                 "communication step at t = %.17g", last, currentCommunicationPoint + communicationStepSize);
        return fmi2Discard;
    }
    return status;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    CHECK(c);
    core_log(CORE(c), CORE_ERROR, "logStatusError", "fmi2CancelStep: doStep never runs asynchronously");
    return fmi2Error;
}

/* ---- status (FMI 2.0 section 4.2.3) ----
 * fmi2DoStep is synchronous (canRunAsynchronuously is not declared): it never returns
 * fmi2Pending, so there is no asynchronous step whose fmi2DoStepStatus or fmi2PendingStatus
 * could be told. fmi2LastSuccessfulTime is the time the slave reached: the end of the last
 * communication step, or where the model asked to terminate inside one (fmi2DoStep then
 * returned fmi2Discard); fmi2Terminated tells whether it did. A status the slave cannot give
 * is fmi2Discard, with a message. */

static const char *kind_name(fmi2StatusKind s) {
    static const char *names[] = {"fmi2DoStepStatus", "fmi2PendingStatus",
                                  "fmi2LastSuccessfulTime", "fmi2Terminated"};
    return (unsigned)s < 4 ? names[s] : NULL;
}

/* fmi2Discard after a message: kind s asked of `call`, which answers the kind `defined` (NULL:
 * FMI 2 defines no status for `call`); s == defined here only for the asynchronous kinds. */
static fmi2Status no_status(fmi2Component c, const char *call, fmi2StatusKind s, const char *defined) {
    const char *name = kind_name(s);
    if (!name)
        core_log(CORE(c), CORE_DISCARD, "logStatusDiscard", "%s: status kind %d is not one of FMI 2's (0 to 3)",
                 call, (int)s);
    else if (defined && !strcmp(name, defined))
        core_log(CORE(c), CORE_DISCARD, "logStatusDiscard", "%s(%s): fmi2DoStep runs synchronously and never "
                 "returns fmi2Pending, so there is no asynchronous step to report on", call, name);
    else if (defined)
        core_log(CORE(c), CORE_DISCARD, "logStatusDiscard", "%s(%s): not a status of %s (it answers %s)", call,
                 name, call, defined);
    else
        core_log(CORE(c), CORE_DISCARD, "logStatusDiscard", "%s(%s): FMI 2 defines no status for %s", call, name,
                 call);
    return fmi2Discard;
}

static fmi2Status null_value(fmi2Component c, const char *call) {
    core_log(CORE(c), CORE_ERROR, "logStatusError", "%s: the value pointer is NULL", call);
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)value;
    CHECK(c);
    return no_status(c, "fmi2GetStatus", s, "fmi2DoStepStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK(c);
    if (!value) return null_value(c, "fmi2GetRealStatus");
    if (s != fmi2LastSuccessfulTime) return no_status(c, "fmi2GetRealStatus", s, "fmi2LastSuccessfulTime");
    *value = CORE(c)->s.r[VR_time];
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)value;
    CHECK(c);
    return no_status(c, "fmi2GetIntegerStatus", s, NULL);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK(c);
    if (!value) return null_value(c, "fmi2GetBooleanStatus");
    if (s != fmi2Terminated) return no_status(c, "fmi2GetBooleanStatus", s, "fmi2Terminated");
    *value = CORE(c)->s.terminated_by_model ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)value;
    CHECK(c);
    return no_status(c, "fmi2GetStringStatus", s, "fmi2PendingStatus");
}
