/*
 * FMI 3.0 wrapper: Model Exchange and Co-Simulation in one binary, over the
 * version-independent instance in core.c. Only Float64 variables exist;
 * Scheduled Execution, clocks and configuration mode are not offered.
 *
 * Non-standard behaviour (as in Dymola's FMUs): in Co-Simulation,
 * fmi3SetFloat64 on a continuous state at a communication point sets that
 * state, and the next fmi3DoStep starts from it (see core.c).
 */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "core.h"

typedef struct {
    Core *core;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log_message;
} Instance3;

static void forward_log(void *env, const char *name, int status, const char *category, const char *message) {
    Instance3 *inst = (Instance3 *)env;
    (void)name;
    if (inst->log_message) inst->log_message(inst->env, (fmi3Status)status, category, message);
}

#define CORE(c) (((Instance3 *)(c))->core)
#define CHECK(c) do { if (!(c)) return fmi3Error; } while (0)

static fmi3Status unsupported(fmi3Instance instance, const char *what) {
    CHECK(instance);
    core_log(CORE(instance), CORE_ERROR, "logStatusError", "%s: not supported by this FMU", what);
    return fmi3Error;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)nCategories; (void)categories;
    CHECK(instance);
    CORE(instance)->logging_on = loggingOn;
    return fmi3OK;
}

static fmi3Instance instantiate(fmi3String instanceName, fmi3String token, fmi3String resourcePath,
                                int is_cs, int supported, fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                fmi3LogMessageCallback logMessage) {
    Instance3 *inst;
    if (!token || strcmp(token, INSTANTIATION_TOKEN) != 0) {
        if (logMessage)
            logMessage(env, fmi3Error, "logStatusError",
                       "instantiate: instantiationToken does not match this FMU's modelDescription.xml");
        return NULL;
    }
    if (!supported) {
        if (logMessage)
            logMessage(env, fmi3Error, "logStatusError",
                       is_cs ? "fmi3InstantiateCoSimulation: this FMU does not support Co-Simulation"
                             : "fmi3InstantiateModelExchange: this FMU does not support Model Exchange");
        return NULL;
    }
    inst = (Instance3 *)calloc(1, sizeof(Instance3));
    if (!inst) return NULL;
    inst->env = env;
    inst->log_message = logMessage;
    inst->core = core_new(is_cs, instanceName, resourcePath, forward_log, inst, loggingOn);
    if (!inst->core) {
        free(inst);
        return NULL;
    }
    return inst;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)visible;
    return instantiate(instanceName, instantiationToken, resourcePath, 0, HAS_MODEL_EXCHANGE, loggingOn, instanceEnvironment,
                       logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    if (eventModeUsed) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: eventModeUsed is not supported (hasEventMode is false); "
                       "events are handled inside fmi3DoStep");
        return NULL;
    }
    return instantiate(instanceName, instantiationToken, resourcePath, 1, HAS_CO_SIMULATION, loggingOn, instanceEnvironment,
                       logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: this FMU does not support Scheduled Execution");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (!instance) return;
    core_free(CORE(instance));
    free(instance);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    CHECK(instance);
    return (fmi3Status)core_enter_initialization(CORE(instance), startTime);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    CHECK(instance);
    return (fmi3Status)core_exit_initialization(CORE(instance));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    CHECK(instance);
    return (fmi3Status)core_enter_event_mode(CORE(instance));
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    CHECK(instance);
    return (fmi3Status)core_terminate(CORE(instance));
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    CHECK(instance);
    return (fmi3Status)core_reset(CORE(instance));
}

/* ---- getters and setters ------------------------------------------------- */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    CHECK(instance);
    if (nValues != nValueReferences) {
        core_log(CORE(instance), CORE_ERROR, "logStatusError",
                 "fmi3GetFloat64: nValues = %lu must equal nValueReferences = %lu (all variables are scalars)",
                 (unsigned long)nValues, (unsigned long)nValueReferences);
        return fmi3Error;
    }
    return (fmi3Status)core_get_real(CORE(instance), valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
    CHECK(instance);
    if (nValues != nValueReferences) {
        core_log(CORE(instance), CORE_ERROR, "logStatusError",
                 "fmi3SetFloat64: nValues = %lu must equal nValueReferences = %lu (all variables are scalars)",
                 (unsigned long)nValues, (unsigned long)nValueReferences);
        return fmi3Error;
    }
    return (fmi3Status)core_set_real(CORE(instance), valueReferences, nValueReferences, values);
}

#define NO_VARIABLES_GET(NAME, T)                                                                   \
    fmi3Status fmi3Get##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],     \
                             size_t nValueReferences, T values[], size_t nValues) {                \
        (void)values; (void)nValues;                                                                \
        CHECK(instance);                                                                            \
        return (fmi3Status)core_no_variables(CORE(instance), #NAME, valueReferences, nValueReferences); \
    }
#define NO_VARIABLES_SET(NAME, T)                                                                   \
    fmi3Status fmi3Set##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],     \
                             size_t nValueReferences, const T values[], size_t nValues) {          \
        (void)values; (void)nValues;                                                                \
        CHECK(instance);                                                                            \
        return (fmi3Status)core_no_variables(CORE(instance), #NAME, valueReferences, nValueReferences); \
    }

NO_VARIABLES_GET(Float32, fmi3Float32)
NO_VARIABLES_GET(Int8, fmi3Int8)
NO_VARIABLES_GET(UInt8, fmi3UInt8)
NO_VARIABLES_GET(Int16, fmi3Int16)
NO_VARIABLES_GET(UInt16, fmi3UInt16)
NO_VARIABLES_GET(Int32, fmi3Int32)
NO_VARIABLES_GET(UInt32, fmi3UInt32)
NO_VARIABLES_GET(Int64, fmi3Int64)
NO_VARIABLES_GET(UInt64, fmi3UInt64)
NO_VARIABLES_GET(Boolean, fmi3Boolean)
NO_VARIABLES_GET(String, fmi3String)
NO_VARIABLES_SET(Float32, fmi3Float32)
NO_VARIABLES_SET(Int8, fmi3Int8)
NO_VARIABLES_SET(UInt8, fmi3UInt8)
NO_VARIABLES_SET(Int16, fmi3Int16)
NO_VARIABLES_SET(UInt16, fmi3UInt16)
NO_VARIABLES_SET(Int32, fmi3Int32)
NO_VARIABLES_SET(UInt32, fmi3UInt32)
NO_VARIABLES_SET(Int64, fmi3Int64)
NO_VARIABLES_SET(UInt64, fmi3UInt64)
NO_VARIABLES_SET(Boolean, fmi3Boolean)
NO_VARIABLES_SET(String, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueSizes; (void)values; (void)nValues;
    CHECK(instance);
    return (fmi3Status)core_no_variables(CORE(instance), "Binary", valueReferences, nValueReferences);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)valueSizes; (void)values; (void)nValues;
    CHECK(instance);
    return (fmi3Status)core_no_variables(CORE(instance), "Binary", valueReferences, nValueReferences);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[]) {
    (void)values;
    CHECK(instance);
    return (fmi3Status)core_no_variables(CORE(instance), "Clock", valueReferences, nValueReferences);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[]) {
    (void)values;
    CHECK(instance);
    return (fmi3Status)core_no_variables(CORE(instance), "Clock", valueReferences, nValueReferences);
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference; (void)nDependencies;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    return unsupported(instance, "fmi3GetVariableDependencies");
}

/* ---- FMU state ----------------------------------------------------------- */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK(instance);
    return (fmi3Status)core_get_fmu_state(CORE(instance), FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    CHECK(instance);
    return (fmi3Status)core_set_fmu_state(CORE(instance), FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK(instance);
    return (fmi3Status)core_free_fmu_state(CORE(instance), FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)FMUState;
    CHECK(instance);
    *size = core_serialized_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    CHECK(instance);
    return (fmi3Status)core_serialize(CORE(instance), FMUState, (unsigned char *)serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    CHECK(instance);
    return (fmi3Status)core_deserialize(CORE(instance), (const unsigned char *)serializedState, size, FMUState);
}

/* ---- derivatives --------------------------------------------------------- */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    CHECK(instance);
    if (nSeed != nKnowns || nSensitivity != nUnknowns) {
        core_log(CORE(instance), CORE_ERROR, "logStatusError",
                 "fmi3GetDirectionalDerivative: need nSeed == nKnowns and nSensitivity == nUnknowns");
        return fmi3Error;
    }
    return (fmi3Status)core_directional(CORE(instance), unknowns, nUnknowns, knowns, nKnowns, seed, sensitivity, 0);
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    CHECK(instance);
    if (nSeed != nUnknowns || nSensitivity != nKnowns) {
        core_log(CORE(instance), CORE_ERROR, "logStatusError",
                 "fmi3GetAdjointDerivative: need nSeed == nUnknowns and nSensitivity == nKnowns");
        return fmi3Error;
    }
    return (fmi3Status)core_directional(CORE(instance), unknowns, nUnknowns, knowns, nKnowns, seed, sensitivity, 1);
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)valueReferences; (void)orders; (void)values; (void)nValues;
    CHECK(instance);
    if (nValueReferences == 0) return fmi3OK;
    return unsupported(instance, "fmi3GetOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

/* ---- configuration mode and clocks: not offered -------------------------- */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterConfigurationMode");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3ExitConfigurationMode");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions; (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return unsupported(instance, "fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return unsupported(instance, "fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)valueReferences; (void)nValueReferences; (void)intervals;
    return unsupported(instance, "fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return unsupported(instance, "fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return unsupported(instance, "fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return unsupported(instance, "fmi3SetShiftFraction");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    CHECK(instance);
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    int changed = 0, terminate = 0, defined = 0;
    double next = 0.0;
    fmi3Status status;
    CHECK(instance);
    status = (fmi3Status)core_update_discrete(CORE(instance), &changed, &terminate, &defined, &next);
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = terminate ? fmi3True : fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = changed ? fmi3True : fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = defined ? fmi3True : fmi3False;
    if (nextEventTime) *nextEventTime = next;
    return status;
}

/* ---- Model Exchange ------------------------------------------------------ */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    CHECK(instance);
    return (fmi3Status)core_enter_continuous_mode(CORE(instance));
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    int enter = 0, terminate = 0;
    fmi3Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK(instance);
    status = (fmi3Status)core_completed_step(CORE(instance), &enter, &terminate);
    *enterEventMode = enter ? fmi3True : fmi3False;
    *terminateSimulation = terminate ? fmi3True : fmi3False;
    return status;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    CHECK(instance);
    return (fmi3Status)core_set_time(CORE(instance), time);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    CHECK(instance);
    return (fmi3Status)core_set_states(CORE(instance), continuousStates, nContinuousStates);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    CHECK(instance);
    return (fmi3Status)core_get_derivatives(CORE(instance), derivatives, nContinuousStates);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    CHECK(instance);
    return (fmi3Status)core_get_event_indicators(CORE(instance), eventIndicators, nEventIndicators);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    CHECK(instance);
    return (fmi3Status)core_get_states(CORE(instance), continuousStates, nContinuousStates);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    CHECK(instance);
    return (fmi3Status)core_get_nominals(CORE(instance), nominals, nContinuousStates);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    CHECK(instance);
    *nEventIndicators = N_EVENT_INDICATORS;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    CHECK(instance);
    *nContinuousStates = N_STATES;
    return fmi3OK;
}

/* ---- Co-Simulation ------------------------------------------------------- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    CHECK(instance);
    if (!CORE(instance)->is_cs) return unsupported(instance, "fmi3EnterStepMode in Model Exchange");
    CORE(instance)->phase = PHASE_STEP;
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    int terminate = 0;
    double last = 0.0;
    fmi3Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK(instance);
    status = (fmi3Status)core_do_step(CORE(instance), currentCommunicationPoint, communicationStepSize, &terminate,
                                      &last);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = terminate ? fmi3True : fmi3False;
    if (earlyReturn) *earlyReturn = terminate ? fmi3True : fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = last;
    return status;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition");
}
