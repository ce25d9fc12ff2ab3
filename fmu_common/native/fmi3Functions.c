/* FMI 3.0 co-simulation entry points over the model interface (fmu_model.h). */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmu_model.h"

#define FMU(instance) ((FmuInstance *)(instance))
#define UNSUPPORTED(instance, call) ((fmi3Status)fmu_unsupported(FMU(instance), call))

static void log_fmi3(FmuInstance *fmu, FmuStatus status, const char *category, const char *text)
{
    fmi3LogMessageCallback logger = (fmi3LogMessageCallback)fmu->host_logger;
    if (logger != NULL)
        logger((fmi3InstanceEnvironment)fmu->host_environment, (fmi3Status)status, category, text);
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    (void)nCategories; (void)categories;
    if (instance == NULL)
        return fmi3Error;
    FMU(instance)->logging_on = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)resourcePath; (void)visible; (void)eventModeUsed; (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables; (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    return fmu_instantiate(3, instanceName, instantiationToken, log_fmi3, (void *)logMessage, instanceEnvironment,
                           loggingOn);
}

void fmi3FreeInstance(fmi3Instance instance) { fmu_free(FMU(instance)); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    (void)toleranceDefined; (void)tolerance;
    if (fmu_setup(FMU(instance), "fmi3EnterInitializationMode", startTime, stopTimeDefined, stopTime) != FMU_OK)
        return fmi3Error;
    return (fmi3Status)fmu_enter_initialization(FMU(instance), "fmi3EnterInitializationMode");
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    return (fmi3Status)fmu_exit_initialization(FMU(instance), "fmi3ExitInitializationMode");
}

fmi3Status fmi3Terminate(fmi3Instance instance) { return (fmi3Status)fmu_terminate(FMU(instance), "fmi3Terminate"); }
fmi3Status fmi3Reset(fmi3Instance instance) { return (fmi3Status)fmu_reset(FMU(instance), "fmi3Reset"); }

/* -- typed get/set: FMI 3.0 passes nValues, one per value reference (scalar variables) ----- */
static fmi3Status value_count(fmi3Instance instance, const char *call, size_t nvr, size_t nValues)
{
    if (instance == NULL)
        return fmi3Error;
    if (nValues != nvr)
        return (fmi3Status)fmu_refuse(FMU(instance), "%s: nValues = %lu for %lu scalar variables", call,
                                      (unsigned long)nValues, (unsigned long)nvr);
    return fmi3OK;
}

/* Float64 values; value reference FMU_N_VARIABLES is the independent variable time [s] */
fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    size_t i;
    if (value_count(instance, "fmi3GetFloat64", nValueReferences, nValues) != fmi3OK ||
        fmu_get(FMU(instance), "fmi3GetFloat64", FMU_REAL, NULL, 0, NULL) != FMU_OK) /* the state allows it */
        return fmi3Error;
    if (nValueReferences > 0 && (valueReferences == NULL || values == NULL))
        return (fmi3Status)fmu_refuse(FMU(instance), "fmi3GetFloat64: null value-reference or value array");
    for (i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] == FMU_N_VARIABLES)
            values[i] = FMU(instance)->time;
        else if (fmu_get(FMU(instance), "fmi3GetFloat64", FMU_REAL, &valueReferences[i], 1, &values[i]) != FMU_OK)
            return fmi3Error;
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    if (value_count(instance, "fmi3SetFloat64", nValueReferences, nValues) != fmi3OK)
        return fmi3Error;
    return (fmi3Status)fmu_set(FMU(instance), "fmi3SetFloat64", FMU_REAL, valueReferences, nValueReferences, values);
}

static void store_int32(void *out, size_t i, double value) { ((fmi3Int32 *)out)[i] = (fmi3Int32)value; }
static void store_boolean(void *out, size_t i, double value) { ((fmi3Boolean *)out)[i] = value != 0.0; }
static double load_int32(const void *in, size_t i) { return (double)((const fmi3Int32 *)in)[i]; }
static double load_boolean(const void *in, size_t i) { return ((const fmi3Boolean *)in)[i] ? 1.0 : 0.0; }

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues)
{
    if (value_count(instance, "fmi3GetInt32", nValueReferences, nValues) != fmi3OK)
        return fmi3Error;
    return (fmi3Status)fmu_get_as(FMU(instance), "fmi3GetInt32", FMU_INTEGER, valueReferences, nValueReferences,
                                  values, store_int32);
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Boolean values[], size_t nValues)
{
    if (value_count(instance, "fmi3GetBoolean", nValueReferences, nValues) != fmi3OK)
        return fmi3Error;
    return (fmi3Status)fmu_get_as(FMU(instance), "fmi3GetBoolean", FMU_BOOLEAN, valueReferences, nValueReferences,
                                  values, store_boolean);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues)
{
    if (value_count(instance, "fmi3SetInt32", nValueReferences, nValues) != fmi3OK)
        return fmi3Error;
    return (fmi3Status)fmu_set_as(FMU(instance), "fmi3SetInt32", FMU_INTEGER, valueReferences, nValueReferences,
                                  values, load_int32);
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Boolean values[], size_t nValues)
{
    if (value_count(instance, "fmi3SetBoolean", nValueReferences, nValues) != fmi3OK)
        return fmi3Error;
    return (fmi3Status)fmu_set_as(FMU(instance), "fmi3SetBoolean", FMU_BOOLEAN, valueReferences, nValueReferences,
                                  values, load_boolean);
}

/* -- FMU states --------------------------------------------------------------------------- */
FMU_STATE_CALLS(fmi3, fmi3Instance, FMUState, Deserialize)

/* -- co-simulation ------------------------------------------------------------------------ */
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime)
{
    FmuStatus status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (instance != NULL && !(eventHandlingNeeded && terminateSimulation && earlyReturn && lastSuccessfulTime))
        return UNSUPPORTED(instance, "fmi3DoStep with a null output pointer");
    status = fmu_do_step(FMU(instance), "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    if (instance != NULL) {
        *eventHandlingNeeded = fmi3False;
        *earlyReturn = fmi3False;
        *terminateSimulation = status == FMU_DISCARD ? fmi3True : fmi3False;
        *lastSuccessfulTime = FMU(instance)->time;
    }
    return (fmi3Status)status;
}

/* -- not provided by this co-simulation FMU (other interface types, clocks, derivatives) ---- */
fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)instanceEnvironment; (void)logMessage;
    return NULL; /* co-simulation only */
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)instanceEnvironment; (void)logMessage; (void)clockUpdate; (void)lockPreemption;
    (void)unlockPreemption;
    return NULL; /* co-simulation only */
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    return UNSUPPORTED(instance, "fmi3EnterEventMode");
}

/* get and set of the types this FMU has no variable of */
#define UNSUPPORTED_GET_SET(T)                                                                                  \
    fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference valueReferences[],                  \
                          size_t nValueReferences, fmi3##T values[], size_t nValues)                          \
    {                                                                                                           \
        (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;                             \
        return UNSUPPORTED(instance, "fmi3Get" #T);                                                             \
    }                                                                                                           \
    fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference valueReferences[],                  \
                          size_t nValueReferences, const fmi3##T values[], size_t nValues)                    \
    {                                                                                                           \
        (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;                             \
        return UNSUPPORTED(instance, "fmi3Set" #T);                                                             \
    }

UNSUPPORTED_GET_SET(Float32)
UNSUPPORTED_GET_SET(Int8)
UNSUPPORTED_GET_SET(UInt8)
UNSUPPORTED_GET_SET(Int16)
UNSUPPORTED_GET_SET(UInt16)
UNSUPPORTED_GET_SET(UInt32)
UNSUPPORTED_GET_SET(Int64)
UNSUPPORTED_GET_SET(UInt64)

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         fmi3String values[], size_t nValues)
{
    if (value_count(instance, "fmi3GetString", nValueReferences, nValues) != fmi3OK)
        return fmi3Error;
    return (fmi3Status)fmu_get_string(FMU(instance), "fmi3GetString", valueReferences, nValueReferences, values);
}

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    (void)valueReferences; (void)nValueReferences; (void)valueSizes; (void)values; (void)nValues;
    return UNSUPPORTED(instance, "fmi3GetBinary");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[])
{
    (void)valueReferences; (void)nValueReferences; (void)values;
    return UNSUPPORTED(instance, "fmi3GetClock");
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const fmi3String values[], size_t nValues)
{
    if (value_count(instance, "fmi3SetString", nValueReferences, nValues) != fmi3OK)
        return fmi3Error;
    return (fmi3Status)fmu_set_string(FMU(instance), "fmi3SetString", valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    (void)valueReferences; (void)nValueReferences; (void)valueSizes; (void)values; (void)nValues;
    return UNSUPPORTED(instance, "fmi3SetBinary");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[])
{
    (void)valueReferences; (void)nValueReferences; (void)values;
    return UNSUPPORTED(instance, "fmi3SetClock");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t* nDependencies)
{
    (void)valueReference; (void)nDependencies;
    return UNSUPPORTED(instance, "fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    return UNSUPPORTED(instance, "fmi3GetVariableDependencies");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                        size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    return UNSUPPORTED(instance, "fmi3GetDirectionalDerivative");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    return UNSUPPORTED(instance, "fmi3GetAdjointDerivative");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    return UNSUPPORTED(instance, "fmi3EnterConfigurationMode");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    return UNSUPPORTED(instance, "fmi3ExitConfigurationMode");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
    return UNSUPPORTED(instance, "fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions; (void)qualifiers;
    return UNSUPPORTED(instance, "fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return UNSUPPORTED(instance, "fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return UNSUPPORTED(instance, "fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    (void)valueReferences; (void)nValueReferences; (void)intervals;
    return UNSUPPORTED(instance, "fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return UNSUPPORTED(instance, "fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return UNSUPPORTED(instance, "fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return UNSUPPORTED(instance, "fmi3SetShiftFraction");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    return UNSUPPORTED(instance, "fmi3EvaluateDiscreteStates");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate,
                                    fmi3Boolean* terminateSimulation,
                                    fmi3Boolean* nominalsOfContinuousStatesChanged,
                                    fmi3Boolean* valuesOfContinuousStatesChanged, fmi3Boolean* nextEventTimeDefined,
                                    fmi3Float64* nextEventTime)
{
    (void)discreteStatesNeedUpdate; (void)terminateSimulation; (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged; (void)nextEventTimeDefined; (void)nextEventTime;
    return UNSUPPORTED(instance, "fmi3UpdateDiscreteStates");
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    return UNSUPPORTED(instance, "fmi3EnterContinuousTimeMode");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean* enterEventMode, fmi3Boolean* terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return UNSUPPORTED(instance, "fmi3CompletedIntegratorStep");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    (void)time;
    return UNSUPPORTED(instance, "fmi3SetTime");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    return UNSUPPORTED(instance, "fmi3SetContinuousStates");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    (void)derivatives; (void)nContinuousStates;
    return UNSUPPORTED(instance, "fmi3GetContinuousStateDerivatives");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    (void)eventIndicators; (void)nEventIndicators;
    return UNSUPPORTED(instance, "fmi3GetEventIndicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    return UNSUPPORTED(instance, "fmi3GetContinuousStates");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates)
{
    (void)nominals; (void)nContinuousStates;
    return UNSUPPORTED(instance, "fmi3GetNominalsOfContinuousStates");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* nEventIndicators)
{
    (void)nEventIndicators;
    return UNSUPPORTED(instance, "fmi3GetNumberOfEventIndicators");
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* nContinuousStates)
{
    (void)nContinuousStates;
    return UNSUPPORTED(instance, "fmi3GetNumberOfContinuousStates");
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    return UNSUPPORTED(instance, "fmi3EnterStepMode");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    return UNSUPPORTED(instance, "fmi3GetOutputDerivatives");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    (void)clockReference; (void)activationTime;
    return UNSUPPORTED(instance, "fmi3ActivateModelPartition");
}

