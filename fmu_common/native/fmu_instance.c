/*
 * FMI-version-independent part of our native FMUs: instance, calling-sequence checks,
 * variable access, FMU states (see fmu_model.h).
 *
 * An illegal call (wrong state, unknown value reference, wrong type, a bad argument) is logged
 * and answered with FMU_ERROR; the instance is then in the error state, from which only get,
 * reset, free and the FMU-state calls are allowed (FMI 2.0 section 2.1.3, FMI 3.0 section 2.3.1).
 * A doStep the model cannot compute (FMU_DISCARD) leaves it in stepFailed / Step Discarded.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmu_model.h"

#define ANY_STATE (FMU_INSTANTIATED | FMU_INITIALIZATION | FMU_STEP_COMPLETE | FMU_STEP_FAILED | FMU_TERMINATED | \
                   FMU_ERROR_STATE)
#define READABLE (FMU_INITIALIZATION | FMU_STEP_COMPLETE | FMU_STEP_FAILED | FMU_TERMINATED | FMU_ERROR_STATE)
#define WRITABLE (FMU_INSTANTIATED | FMU_INITIALIZATION | FMU_STEP_COMPLETE)
/* relative tolerance (floor 1 s) on "the step starts at the FMU's time" (as fmu_common/fmi2.py) */
#define TIME_TOLERANCE 1e-9
#define MAX_BATCH 64 /* values converted per chunk by fmu_get_as / fmu_set_as */
#define STATE_MAGIC 0x52434349464d5531ULL /* "RCCIFMU1" */

/* An FMU state: this header, then the model block, then model_state_size bytes of the model's
   get_state hook. */
typedef struct {
    uint64_t magic;
    uint64_t token_hash;
    int32_t state;
    int32_t reserved;
    uint64_t model_state_size;
    double start_time, time;
    double values[FMU_N_VARIABLES];
} StateHeader;

static const char *TYPE_NAMES[4][2] = {{"Real", "Float64"}, {"Integer", "Int32"}, {"Boolean", "Boolean"},
                                       {"String", "String"}};

/* FNV-1a 64 of a byte range */
static uint64_t fnv1a(const unsigned char *bytes, size_t n, uint64_t hash)
{
    size_t i;
    for (i = 0; i < n; i++) {
        hash ^= bytes[i];
        hash *= 0x100000001b3ULL;
    }
    return hash;
}

static uint64_t token_hash(void)
{
    const char *token = FMU_INSTANTIATION_TOKEN;
    return fnv1a((const unsigned char *)token, strlen(token), 0xcbf29ce484222325ULL);
}

void fmu_log(FmuInstance *fmu, FmuStatus status, const char *format, ...)
{
    static const char *categories[] = {"logAll", "logStatusWarning", "logStatusDiscard", "logStatusError",
                                       "logStatusFatal"};
    char text[1024];
    int n;
    va_list args;
    if (fmu == NULL || fmu->log == NULL || (status < FMU_DISCARD && !fmu->logging_on))
        return;
    n = snprintf(text, sizeof text, "%s: ", FMU_MODEL_NAME);
    va_start(args, format);
    vsnprintf(text + n, sizeof text - (size_t)n, format, args);
    va_end(args);
    fmu->log(fmu, status, categories[status], text);
}

const char *fmu_state_name(const FmuInstance *fmu)
{
    static const char *fmi2[] = {"instantiated", "initializationMode", "stepComplete", "stepFailed", "terminated",
                                 "error"};
    static const char *fmi3[] = {"Instantiated", "Initialization Mode", "Step Mode", "Step Discarded", "Terminated",
                                 "error"};
    int i = 0;
    while (i < 5 && !((int)fmu->state & (1 << i)))
        i++;
    return fmu->fmi_version == 3 ? fmi3[i] : fmi2[i];
}

FmuStatus fmu_refuse(FmuInstance *fmu, const char *format, ...)
{
    char text[900];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    fmu_log(fmu, FMU_ERROR, "%s (state %s); the FMU is now in the error state: only get, reset, free and the "
            "FMU-state calls are allowed", text, fmu_state_name(fmu));
    fmu->state = FMU_ERROR_STATE;
    return FMU_ERROR;
}

/* Is `call` allowed in the current state? Refuses (FMU_ERROR) if not, else FMU_OK. */
static FmuStatus allowed(FmuInstance *fmu, const char *call, int states)
{
    if (fmu == NULL)
        return FMU_ERROR;
    if (!((int)fmu->state & states))
        return fmu_refuse(fmu, "%s is not allowed in state %s (FMI %d.0 calling sequence)", call,
                      fmu_state_name(fmu), fmu->fmi_version);
    return FMU_OK;
}

static void start_values(FmuInstance *fmu)
{
    size_t i;
    for (i = 0; i < FMU_N_VARIABLES; i++)
        fmu->values[i] = fmu_variables[i].start;
    memset(fmu->model, 0, fmu_model.size);
    fmu->start_time = fmu->time = 0.0;
    fmu->state = FMU_INSTANTIATED;
}

FmuInstance *fmu_instantiate(int fmi_version, const char *name, const char *token, FmuLog log, void *host_logger,
                             void *host_environment, int logging_on)
{
    FmuInstance probe, *fmu;
    memset(&probe, 0, sizeof probe);
    probe.fmi_version = fmi_version;
    probe.log = log;
    probe.host_logger = host_logger;
    probe.host_environment = host_environment;
    probe.logging_on = logging_on;
    snprintf(probe.instance_name, sizeof probe.instance_name, "%s", name ? name : "");
    probe.state = FMU_INSTANTIATED;
    if (token == NULL || strcmp(token, FMU_INSTANTIATION_TOKEN) != 0) {
        fmu_log(&probe, FMU_ERROR, "instantiation token %s is not this FMU's %s (a modelDescription.xml of "
                "another build?)", token ? token : "(null)", FMU_INSTANTIATION_TOKEN);
        return NULL;
    }
    fmu = (FmuInstance *)malloc(sizeof *fmu);
    if (fmu != NULL) {
        memcpy(fmu, &probe, sizeof probe);
        fmu->model = (unsigned char *)calloc(1, fmu_model.size);
    }
    if (fmu == NULL || fmu->model == NULL) {
        fmu_log(&probe, FMU_ERROR, "out of memory (%lu bytes)", (unsigned long)(sizeof *fmu + fmu_model.size));
        free(fmu);
        return NULL;
    }
    start_values(fmu);
    if (fmu_model.instantiate != NULL && fmu_model.instantiate(fmu) != FMU_OK) {
        free(fmu->model);
        free(fmu);
        return NULL;
    }
    return fmu;
}

void fmu_free(FmuInstance *fmu)
{
    if (fmu == NULL)
        return;
    if (fmu_model.free != NULL)
        fmu_model.free(fmu);
    free(fmu->model);
    free(fmu);
}

FmuStatus fmu_reset(FmuInstance *fmu, const char *call)
{
    if (allowed(fmu, call, ANY_STATE) != FMU_OK)
        return FMU_ERROR;
    start_values(fmu);
    if (fmu_model.reset != NULL)
        fmu_model.reset(fmu);
    return FMU_OK;
}

FmuStatus fmu_setup(FmuInstance *fmu, const char *call, double start_time, int stop_defined, double stop_time)
{
    if (allowed(fmu, call, FMU_INSTANTIATED) != FMU_OK)
        return FMU_ERROR;
    if (!isfinite(start_time))
        return fmu_refuse(fmu, "%s: start time %g s is not a finite number", call, start_time);
    if (stop_defined && !(isfinite(stop_time) && stop_time >= start_time))
        return fmu_refuse(fmu, "%s: stop time %g s is not a finite number >= the start time %g s", call, stop_time,
                      start_time);
    fmu->start_time = fmu->time = start_time;
    return FMU_OK;
}

FmuStatus fmu_enter_initialization(FmuInstance *fmu, const char *call)
{
    if (allowed(fmu, call, FMU_INSTANTIATED) != FMU_OK)
        return FMU_ERROR;
    fmu->state = FMU_INITIALIZATION;
    return FMU_OK;
}

FmuStatus fmu_exit_initialization(FmuInstance *fmu, const char *call)
{
    FmuStatus status;
    if (allowed(fmu, call, FMU_INITIALIZATION) != FMU_OK)
        return FMU_ERROR;
    fmu->time = fmu->start_time;
    status = fmu_model.initialize(fmu);
    if (status > FMU_WARNING) {
        fmu->state = FMU_ERROR_STATE; /* the model logged which parameter is bad */
        return FMU_ERROR;
    }
    fmu->state = FMU_STEP_COMPLETE;
    return status;
}

FmuStatus fmu_do_step(FmuInstance *fmu, const char *call, double t, double h)
{
    FmuStatus status;
    if (allowed(fmu, call, FMU_STEP_COMPLETE) != FMU_OK)
        return FMU_ERROR;
    if (!(isfinite(t) && isfinite(h) && h > 0.0))
        return fmu_refuse(fmu, "%s: invalid step: t = %.17g s, h = %.17g s (t finite, h finite and > 0)", call, t, h);
    if (fabs(t - fmu->time) > TIME_TOLERANCE * fmax(1.0, fmax(fabs(t), fabs(fmu->time))))
        return fmu_refuse(fmu, "%s at t = %.17g s, but the FMU is at t = %.17g s (a step starts where the last one "
                      "ended; go back with the FMU-state calls)", call, t, fmu->time);
    status = fmu_model.step(fmu, t, h);
    if (status <= FMU_WARNING)
        fmu->time = t + h;
    else if (status == FMU_DISCARD)
        fmu->state = FMU_STEP_FAILED;
    else
        fmu->state = FMU_ERROR_STATE;
    return status;
}

FmuStatus fmu_terminate(FmuInstance *fmu, const char *call)
{
    if (allowed(fmu, call, FMU_STEP_COMPLETE | FMU_STEP_FAILED) != FMU_OK)
        return FMU_ERROR;
    fmu->state = FMU_TERMINATED;
    return FMU_OK;
}

/* The variable of value reference vr, if it exists and has the call's type; refuses otherwise. */
static const FmuVariable *variable(FmuInstance *fmu, const char *call, FmuType type, uint32_t vr)
{
    int v3 = fmu->fmi_version == 3;
    if (vr >= FMU_N_VARIABLES) {
        fmu_refuse(fmu, "%s: value reference %lu: no such variable", call, (unsigned long)vr);
        return NULL;
    }
    if (fmu_variables[vr].type != type) {
        fmu_refuse(fmu, "%s: value reference %lu is %s, a %s, not a %s", call, (unsigned long)vr,
               fmu_variables[vr].name, TYPE_NAMES[fmu_variables[vr].type][v3], TYPE_NAMES[type][v3]);
        return NULL;
    }
    return &fmu_variables[vr];
}

/* The checks every get and set makes first: the call is allowed in this state, and its arrays exist. */
static FmuStatus array_call(FmuInstance *fmu, const char *call, int states, const uint32_t vr[], size_t n,
                            const void *values)
{
    if (allowed(fmu, call, states) != FMU_OK)
        return FMU_ERROR;
    if (n > 0 && (vr == NULL || values == NULL))
        return fmu_refuse(fmu, "%s: null value-reference or value array", call);
    return FMU_OK;
}

FmuStatus fmu_get(FmuInstance *fmu, const char *call, FmuType type, const uint32_t vr[], size_t n, double out[])
{
    size_t i;
    if (array_call(fmu, call, READABLE, vr, n, out) != FMU_OK)
        return FMU_ERROR;
    for (i = 0; i < n; i++) {
        if (variable(fmu, call, type, vr[i]) == NULL)
            return FMU_ERROR;
        out[i] = fmu->values[vr[i]];
    }
    return FMU_OK;
}

/* May v be set in the current state? (FMI 2.0 section 4.2.4 table; FMI 3.0 section 2.3) */
static int may_set(const FmuInstance *fmu, const FmuVariable *v)
{
    if (v->causality == FMU_INPUT)
        return (int)fmu->state & WRITABLE;
    switch (fmu->state) {
    case FMU_INSTANTIATED:
        return v->initial == FMU_EXACT || v->initial == FMU_APPROX;
    case FMU_INITIALIZATION:
        return v->initial == FMU_EXACT;
    case FMU_STEP_COMPLETE:
        return v->causality == FMU_PARAMETER && v->variability == FMU_TUNABLE;
    default:
        return 0;
    }
}

/* Refuse setting the constant v to value (its text), with the model's hint. */
static FmuStatus refuse_constant(FmuInstance *fmu, const char *call, const FmuVariable *v, const char *value)
{
    char hint[600] = "";
    if (fmu_model.constant_hint != NULL)
        fmu_model.constant_hint(v, value, hint, sizeof hint);
    return fmu_refuse(fmu, "%s: %s = %s: %s is a constant of this FMU, fixed when it was built%s%s", call, v->name,
                      value, v->name, hint[0] ? "; " : "", hint);
}

/* a number as the text a user writes for it (17 digits for a Real, "true"/"false" for a Boolean) */
static void value_text(const FmuVariable *v, double value, char *text, size_t size)
{
    if (v->type == FMU_BOOLEAN)
        snprintf(text, size, "%s", value != 0.0 ? "true" : "false");
    else if (v->type == FMU_INTEGER)
        snprintf(text, size, "%.0f", value);
    else
        snprintf(text, size, "%.17g", value);
}

FmuStatus fmu_set(FmuInstance *fmu, const char *call, FmuType type, const uint32_t vr[], size_t n,
                  const double in[])
{
    size_t i;
    if (array_call(fmu, call, WRITABLE, vr, n, in) != FMU_OK)
        return FMU_ERROR;
    for (i = 0; i < n; i++) { /* all checked before any is set */
        const FmuVariable *v = variable(fmu, call, type, vr[i]);
        if (v == NULL)
            return FMU_ERROR;
        if (v->variability == FMU_CONSTANT) {
            char text[40];
            value_text(v, in[i], text, sizeof text);
            return refuse_constant(fmu, call, v, text);
        }
        if (!may_set(fmu, v))
            return fmu_refuse(fmu, "%s: %s = %.17g: %s may not be set in state %s", call, v->name, in[i], v->name,
                          fmu_state_name(fmu));
        if (type == FMU_BOOLEAN && in[i] != 0.0 && in[i] != 1.0)
            return fmu_refuse(fmu, "%s: %s = %.17g is not a Boolean (0 or 1)", call, v->name, in[i]);
    }
    for (i = 0; i < n; i++)
        fmu->values[vr[i]] = in[i];
    return FMU_OK;
}

FmuStatus fmu_get_string(FmuInstance *fmu, const char *call, const uint32_t vr[], size_t n, const char *out[])
{
    size_t i;
    if (array_call(fmu, call, READABLE, vr, n, out) != FMU_OK)
        return FMU_ERROR;
    for (i = 0; i < n; i++) {
        const FmuVariable *v = variable(fmu, call, FMU_STRING, vr[i]);
        if (v == NULL)
            return FMU_ERROR;
        out[i] = v->text;
    }
    return FMU_OK;
}

FmuStatus fmu_set_string(FmuInstance *fmu, const char *call, const uint32_t vr[], size_t n, const char *const in[])
{
    size_t i;
    if (array_call(fmu, call, WRITABLE, vr, n, in) != FMU_OK)
        return FMU_ERROR;
    for (i = 0; i < n; i++) {
        const FmuVariable *v = variable(fmu, call, FMU_STRING, vr[i]);
        if (v == NULL)
            return FMU_ERROR;
        return refuse_constant(fmu, call, v, in[i] ? in[i] : "(null)");
    }
    return FMU_OK;
}

FmuStatus fmu_get_as(FmuInstance *fmu, const char *call, FmuType type, const uint32_t vr[], size_t n, void *out,
                     FmuStore store)
{
    double buffer[MAX_BATCH];
    size_t done = 0, i, k;
    do {
        k = n - done < MAX_BATCH ? n - done : MAX_BATCH;
        if (fmu_get(fmu, call, type, vr ? vr + done : NULL, k, out ? buffer : NULL) != FMU_OK)
            return FMU_ERROR;
        for (i = 0; i < k; i++)
            store(out, done + i, buffer[i]);
        done += k;
    } while (done < n);
    return FMU_OK;
}

FmuStatus fmu_set_as(FmuInstance *fmu, const char *call, FmuType type, const uint32_t vr[], size_t n,
                     const void *in, FmuLoad load)
{
    double buffer[MAX_BATCH];
    size_t done = 0, i, k;
    do {
        k = n - done < MAX_BATCH ? n - done : MAX_BATCH;
        for (i = 0; in != NULL && i < k; i++)
            buffer[i] = load(in, done + i);
        if (fmu_set(fmu, call, type, vr ? vr + done : NULL, k, in ? buffer : NULL) != FMU_OK)
            return FMU_ERROR;
        done += k;
    } while (done < n);
    return FMU_OK;
}

/* -- FMU states ------------------------------------------------------------------------------ */
static size_t model_state_size(FmuInstance *fmu)
{
    return fmu_model.state_size != NULL ? fmu_model.state_size(fmu) : 0;
}

static size_t state_size(const StateHeader *s)
{
    return sizeof(StateHeader) + fmu_model.size + (size_t)s->model_state_size;
}

FmuStatus fmu_get_state(FmuInstance *fmu, const char *call, void **state)
{
    StateHeader *s;
    size_t extra, size;
    if (allowed(fmu, call, ANY_STATE) != FMU_OK)
        return FMU_ERROR;
    if (state == NULL)
        return fmu_refuse(fmu, "%s: null FMU-state pointer", call);
    extra = model_state_size(fmu);
    size = sizeof(StateHeader) + fmu_model.size + extra;
    s = (StateHeader *)*state;
    if (s != NULL && state_size(s) != size) { /* a state of other parameters: not the same size */
        free(s);
        s = *state = NULL;
    }
    if (s == NULL)
        s = (StateHeader *)malloc(size);
    if (s == NULL)
        return fmu_refuse(fmu, "%s: out of memory (%lu bytes)", call, (unsigned long)size);
    s->magic = STATE_MAGIC;
    s->token_hash = token_hash();
    s->state = (int32_t)fmu->state;
    s->reserved = 0;
    s->model_state_size = (uint64_t)extra;
    s->start_time = fmu->start_time;
    s->time = fmu->time;
    memcpy(s->values, fmu->values, sizeof s->values);
    memcpy((unsigned char *)(s + 1), fmu->model, fmu_model.size);
    if (extra > 0)
        fmu_model.get_state(fmu, (unsigned char *)(s + 1) + fmu_model.size);
    *state = s;
    return FMU_OK;
}

/* Is s one of this FMU's states? NULL if so, else why not. */
static const char *invalid_state(const StateHeader *s)
{
    if (s == NULL)
        return "null FMU state";
    if (s->magic != STATE_MAGIC || s->token_hash != token_hash())
        return "not an FMU state of this FMU";
    if (!(s->state & ANY_STATE) || (s->state & (s->state - 1)))
        return "corrupt FMU state (unknown calling-sequence state)";
    if (s->model_state_size > (uint64_t)1 << 30 || (s->model_state_size > 0 && fmu_model.set_state == NULL))
        return "corrupt FMU state (model state size)";
    return NULL;
}

FmuStatus fmu_set_state(FmuInstance *fmu, const char *call, const void *state)
{
    const StateHeader *s = (const StateHeader *)state;
    const char *why;
    if (allowed(fmu, call, ANY_STATE) != FMU_OK)
        return FMU_ERROR;
    why = invalid_state(s);
    if (why == NULL && fmu_model.set_state != NULL)
        why = fmu_model.set_state(fmu, s->values, (const unsigned char *)(s + 1) + fmu_model.size,
                                  (size_t)s->model_state_size);
    if (why != NULL)
        return fmu_refuse(fmu, "%s: %s", call, why);
    fmu->state = (FmuState)s->state;
    fmu->start_time = s->start_time;
    fmu->time = s->time;
    memcpy(fmu->values, s->values, sizeof fmu->values);
    memcpy(fmu->model, (const unsigned char *)(s + 1), fmu_model.size);
    return FMU_OK;
}

FmuStatus fmu_free_state(FmuInstance *fmu, const char *call, void **state)
{
    if (allowed(fmu, call, ANY_STATE) != FMU_OK)
        return FMU_ERROR;
    if (state == NULL)
        return fmu_refuse(fmu, "%s: null FMU-state pointer", call);
    free(*state);
    *state = NULL;
    return FMU_OK;
}

/* Serialized state: the state's bytes, then their FNV-1a 64 checksum. */
FmuStatus fmu_serialized_size(FmuInstance *fmu, const char *call, const void *state, size_t *size)
{
    const char *why;
    if (allowed(fmu, call, ANY_STATE) != FMU_OK)
        return FMU_ERROR;
    why = invalid_state((const StateHeader *)state);
    if (why != NULL || size == NULL)
        return fmu_refuse(fmu, "%s: %s", call, why ? why : "null size pointer");
    *size = state_size((const StateHeader *)state) + sizeof(uint64_t);
    return FMU_OK;
}

FmuStatus fmu_serialize(FmuInstance *fmu, const char *call, const void *state, unsigned char *bytes, size_t size)
{
    uint64_t sum;
    size_t n;
    const char *why;
    if (allowed(fmu, call, ANY_STATE) != FMU_OK)
        return FMU_ERROR;
    why = invalid_state((const StateHeader *)state);
    if (why != NULL)
        return fmu_refuse(fmu, "%s: %s", call, why);
    n = state_size((const StateHeader *)state);
    if (bytes == NULL || size < n + sizeof sum)
        return fmu_refuse(fmu, "%s: buffer of %lu bytes, %lu needed", call, (unsigned long)size,
                      (unsigned long)(n + sizeof sum));
    memcpy(bytes, state, n);
    sum = fnv1a(bytes, n, 0xcbf29ce484222325ULL);
    memcpy(bytes + n, &sum, sizeof sum);
    return FMU_OK;
}

FmuStatus fmu_deserialize(FmuInstance *fmu, const char *call, const unsigned char *bytes, size_t size, void **state)
{
    uint64_t sum;
    StateHeader header;
    size_t n = 0;
    const char *why;
    if (allowed(fmu, call, ANY_STATE) != FMU_OK)
        return FMU_ERROR;
    if (bytes != NULL && size >= sizeof header + sizeof sum) {
        memcpy(&header, bytes, sizeof header);
        why = invalid_state(&header);
        if (why == NULL)
            n = state_size(&header);
    }
    if (bytes == NULL || state == NULL || n == 0 || size != n + sizeof sum)
        return fmu_refuse(fmu, "%s: %lu bytes are not a serialized state of this FMU", call, (unsigned long)size);
    memcpy(&sum, bytes + n, sizeof sum);
    if (sum != fnv1a(bytes, n, 0xcbf29ce484222325ULL))
        return fmu_refuse(fmu, "%s: checksum mismatch: not a serialized state of this FMU, or corrupted", call);
    if (*state != NULL && state_size((const StateHeader *)*state) != n) {
        free(*state);
        *state = NULL;
    }
    if (*state == NULL)
        *state = malloc(n);
    if (*state == NULL)
        return fmu_refuse(fmu, "%s: out of memory (%lu bytes)", call, (unsigned long)n);
    memcpy(*state, bytes, n);
    return FMU_OK;
}

FmuStatus fmu_unsupported(FmuInstance *fmu, const char *call)
{
    if (fmu == NULL)
        return FMU_ERROR;
    return fmu_refuse(fmu, "%s is not supported: this is a co-simulation FMU", call);
}
