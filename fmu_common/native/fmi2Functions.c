/* FMI 2.0 co-simulation entry points over the model interface (fmu_model.h). */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmu_model.h"

#define FMU(c) ((FmuInstance *)(c))

/* The host's logger takes a printf format: '%' in our text is written as "%%". */
static void log_fmi2(FmuInstance *fmu, FmuStatus status, const char *category, const char *text)
{
    char escaped[2048];
    size_t i = 0;
    fmi2CallbackLogger logger = (fmi2CallbackLogger)fmu->host_logger;
    if (logger == NULL)
        return;
    for (; *text && i + 2 < sizeof escaped; text++) {
        if (*text == '%')
            escaped[i++] = '%';
        escaped[i++] = *text;
    }
    escaped[i] = '\0';
    logger((fmi2ComponentEnvironment)fmu->host_environment, fmu->instance_name, (fmi2Status)status, category,
           escaped);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    (void)nCategories;
    (void)categories;
    if (c == NULL)
        return fmi2Error;
    FMU(c)->logging_on = loggingOn != fmi2False;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    FmuInstance probe;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->logger == NULL)
        return NULL;
    if (fmuType != fmi2CoSimulation) {
        memset(&probe, 0, sizeof probe);
        probe.fmi_version = 2;
        probe.log = log_fmi2;
        probe.host_logger = (void *)functions->logger;
        probe.host_environment = functions->componentEnvironment;
        strncpy(probe.instance_name, instanceName ? instanceName : "", sizeof probe.instance_name - 1);
        fmu_log(&probe, FMU_ERROR, "fmi2Instantiate: fmuType %d: this FMU supports co-simulation only",
                (int)fmuType);
        return NULL;
    }
    return fmu_instantiate(2, instanceName, fmuGUID, log_fmi2, (void *)functions->logger,
                           functions->componentEnvironment, loggingOn != fmi2False);
}

void fmi2FreeInstance(fmi2Component c) { fmu_free(FMU(c)); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    (void)toleranceDefined;
    (void)tolerance;
    return (fmi2Status)fmu_setup(FMU(c), "fmi2SetupExperiment", startTime, stopTimeDefined != fmi2False, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    return (fmi2Status)fmu_enter_initialization(FMU(c), "fmi2EnterInitializationMode");
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    return (fmi2Status)fmu_exit_initialization(FMU(c), "fmi2ExitInitializationMode");
}

fmi2Status fmi2Terminate(fmi2Component c) { return (fmi2Status)fmu_terminate(FMU(c), "fmi2Terminate"); }
fmi2Status fmi2Reset(fmi2Component c) { return (fmi2Status)fmu_reset(FMU(c), "fmi2Reset"); }

/* -- typed get/set ------------------------------------------------------------------------ */
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    return (fmi2Status)fmu_get(FMU(c), "fmi2GetReal", FMU_REAL, vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    return (fmi2Status)fmu_set(FMU(c), "fmi2SetReal", FMU_REAL, vr, nvr, value);
}

static void store_int(void *out, size_t i, double value) { ((int *)out)[i] = (int)value; }
static double load_int(const void *in, size_t i) { return (double)((const int *)in)[i]; }

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    return (fmi2Status)fmu_get_as(FMU(c), "fmi2GetInteger", FMU_INTEGER, vr, nvr, value, store_int);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    return (fmi2Status)fmu_get_as(FMU(c), "fmi2GetBoolean", FMU_BOOLEAN, vr, nvr, value, store_int);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    return (fmi2Status)fmu_set_as(FMU(c), "fmi2SetInteger", FMU_INTEGER, vr, nvr, value, load_int);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    return (fmi2Status)fmu_set_as(FMU(c), "fmi2SetBoolean", FMU_BOOLEAN, vr, nvr, value, load_int);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    return (fmi2Status)fmu_get_string(FMU(c), "fmi2GetString", vr, nvr, value);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    return (fmi2Status)fmu_set_string(FMU(c), "fmi2SetString", vr, nvr, value);
}

/* -- FMU states --------------------------------------------------------------------------- */
FMU_STATE_CALLS(fmi2, fmi2Component, FMUstate, DeSerialize)

/* -- co-simulation ------------------------------------------------------------------------ */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    return (fmi2Status)fmu_do_step(FMU(c), "fmi2DoStep", currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s;
    (void)value;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetStatus (doStep never returns fmi2Pending)");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    if (c == NULL || value == NULL || s != fmi2LastSuccessfulTime)
        return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetRealStatus (only fmi2LastSuccessfulTime)");
    *value = FMU(c)->time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    (void)value;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    (void)s;
    (void)value;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetBooleanStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    (void)value;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetStringStatus");
}

fmi2Status fmi2CancelStep(fmi2Component c) { return (fmi2Status)fmu_unsupported(FMU(c), "fmi2CancelStep"); }

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2SetRealInputDerivatives (canInterpolateInputs=false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetRealOutputDerivatives (maxOutputDerivativeOrder=0)");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetDirectionalDerivative");
}

/* -- Model Exchange: not provided by this co-simulation FMU --------------------------------- */
fmi2Status fmi2EnterEventMode(fmi2Component c) { return (fmi2Status)fmu_unsupported(FMU(c), "fmi2EnterEventMode"); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{
    (void)info;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2NewDiscreteStates");
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2EnterContinuousTimeMode");
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    (void)enterEventMode;
    (void)terminateSimulation;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2CompletedIntegratorStep");
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    (void)time;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2SetTime");
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    (void)x;
    (void)nx;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2SetContinuousStates");
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    (void)derivatives;
    (void)nx;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetDerivatives");
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    (void)eventIndicators;
    (void)ni;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetEventIndicators");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    (void)x;
    (void)nx;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetContinuousStates");
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    (void)x_nominal;
    (void)nx;
    return (fmi2Status)fmu_unsupported(FMU(c), "fmi2GetNominalsOfContinuousStates");
}
