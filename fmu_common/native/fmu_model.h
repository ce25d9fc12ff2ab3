/*
 * The model interface of our native co-simulation FMUs (FMI 2.0 and 3.0 over one model).
 *
 * A model provides:
 *   - config.h (generated from its variable table): FMU_MODEL_NAME, FMU_INSTANTIATION_TOKEN,
 *     FMU_N_VARIABLES and one VR_<name> constant per variable;
 *   - variables.c (generated): the table fmu_variables[FMU_N_VARIABLES];
 *   - fmu_model: its size and its initialize/step functions, and optional hooks for a model that owns
 *     heap data (fmu->model_data: instantiate/free/reset) and saves more than its block in FMU states
 *     (state_size/get_state/set_state), and the hint that says how to get another value of a constant.
 * The FMI layer (fmu_instance.c, fmi2Functions.c, fmi3Functions.c) owns the instance: every
 * variable's value (a double per value reference, Integer and Boolean included), the FMI state
 * machine, logging and FMU states. A model keeps its own data in one plain block of
 * fmu_model.size bytes (no pointers), which FMU states copy and serialize as it is, followed by the bytes
 * of its get_state hook, if any. String variables are constants (their text in the table); a constant
 * (FMU_CONSTANT: a parameter fixed when the FMU was built) is never set: the call is refused with the
 * model's constant_hint.
 */
#ifndef FMU_MODEL_H
#define FMU_MODEL_H

#include <stddef.h>
#include <stdint.h>

#include "config.h"

/* Status codes, numerically equal in FMI 2.0 and 3.0. */
typedef enum { FMU_OK = 0, FMU_WARNING = 1, FMU_DISCARD = 2, FMU_ERROR = 3, FMU_FATAL = 4 } FmuStatus;

typedef enum { FMU_REAL, FMU_INTEGER, FMU_BOOLEAN, FMU_STRING } FmuType; /* String: constants only */
typedef enum { FMU_PARAMETER, FMU_INPUT, FMU_OUTPUT, FMU_LOCAL } FmuCausality;
typedef enum { FMU_CONTINUOUS, FMU_DISCRETE, FMU_FIXED, FMU_TUNABLE, FMU_CONSTANT } FmuVariability;
typedef enum { FMU_INITIAL_NONE, FMU_EXACT, FMU_APPROX, FMU_CALCULATED } FmuInitial;

/* One variable; its value reference is its index in fmu_variables. */
typedef struct {
    const char *name;
    FmuType type;
    FmuCausality causality;
    FmuVariability variability;
    FmuInitial initial;
    double start;
    const char *unit; /* "" if none */
    const char *text; /* a String's value; NULL for the other types */
} FmuVariable;

extern const FmuVariable fmu_variables[FMU_N_VARIABLES];

/* FMI calling-sequence states (FMI 2.0 section 4.2.4; FMI 3.0: step mode, step discarded). */
typedef enum {
    FMU_INSTANTIATED = 1 << 0,
    FMU_INITIALIZATION = 1 << 1,
    FMU_STEP_COMPLETE = 1 << 2,
    FMU_STEP_FAILED = 1 << 3,
    FMU_TERMINATED = 1 << 4,
    FMU_ERROR_STATE = 1 << 5
} FmuState;

typedef struct FmuInstance FmuInstance;

/* Message sink of the FMI version in use: (instance, status, category, text). */
typedef void (*FmuLog)(FmuInstance *fmu, FmuStatus status, const char *category, const char *text);

struct FmuInstance {
    char instance_name[128];
    int fmi_version; /* 2 or 3 */
    FmuLog log;
    void *host_logger;      /* the host's logger callback (FMI 2.0 or 3.0 type) */
    void *host_environment; /* its componentEnvironment / instanceEnvironment */
    int logging_on;
    FmuState state;
    double start_time; /* [s] */
    double time;       /* [s] where the next doStep must start */
    double values[FMU_N_VARIABLES];
    unsigned char *model; /* fmu_model.size bytes, zeroed at instantiation and reset */
    void *model_data;     /* the model's own heap data (its instantiate hook), not part of FMU states */
};

typedef struct {
    size_t size; /* bytes of the model's data block */
    /* fmiExitInitializationMode: check the parameters (FMU_ERROR naming a bad one), build the
       model, compute the initial outputs. fmu->start_time is set. */
    FmuStatus (*initialize)(FmuInstance *fmu);
    /* fmiDoStep over [t, t + h] [s] (already checked: t is the FMU's time, h > 0, finite). */
    FmuStatus (*step)(FmuInstance *fmu, double t, double h);
    /* Optional hooks (NULL: none). */
    /* fmiInstantiate, after the layer set the start values: allocate fmu->model_data (FMU_ERROR: out of
       memory, logged) */
    FmuStatus (*instantiate)(FmuInstance *fmu);
    /* fmiFreeInstance: free fmu->model_data */
    void (*free)(FmuInstance *fmu);
    /* fmiReset, after the layer reset the values and the block */
    void (*reset)(FmuInstance *fmu);
    /* FMU states: bytes the model saves beyond its block (may depend on its parameters), their writer,
       and their reader, given the values the state restores; the reader returns NULL if it restored
       them, else why not (then nothing changed) */
    size_t (*state_size)(FmuInstance *fmu);
    void (*get_state)(FmuInstance *fmu, unsigned char *bytes);
    const char *(*set_state)(FmuInstance *fmu, const double values[], const unsigned char *bytes, size_t size);
    /* Why a constant cannot be set to `value` (its text) and how to get an FMU with that value: appended
       to the refusal message */
    void (*constant_hint)(const FmuVariable *v, const char *value, char *text, size_t size);
} FmuModel;

extern const FmuModel fmu_model;

/* Log through the host's logger: printf-style, prefixed with the model name. */
void fmu_log(FmuInstance *fmu, FmuStatus status, const char *format, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* Name of an FMI state in the FMI version of the instance ("stepComplete", "Step Mode", ...). */
const char *fmu_state_name(const FmuInstance *fmu);

/* FMI-version-independent implementation of the FMI calls (fmu_instance.c). Each checks the
   calling sequence, logs why a call is refused and returns FMU_ERROR for an illegal call. */
FmuInstance *fmu_instantiate(int fmi_version, const char *name, const char *token, FmuLog log, void *host_logger,
                             void *host_environment, int logging_on);
void fmu_free(FmuInstance *fmu);
FmuStatus fmu_reset(FmuInstance *fmu, const char *call);
FmuStatus fmu_setup(FmuInstance *fmu, const char *call, double start_time, int stop_defined, double stop_time);
FmuStatus fmu_enter_initialization(FmuInstance *fmu, const char *call);
FmuStatus fmu_exit_initialization(FmuInstance *fmu, const char *call);
FmuStatus fmu_do_step(FmuInstance *fmu, const char *call, double t, double h);
FmuStatus fmu_terminate(FmuInstance *fmu, const char *call);
/* values as doubles; type is the type the call handles */
FmuStatus fmu_get(FmuInstance *fmu, const char *call, FmuType type, const uint32_t vr[], size_t n, double out[]);
FmuStatus fmu_set(FmuInstance *fmu, const char *call, FmuType type, const uint32_t vr[], size_t n,
                  const double in[]);
/* FMU states: an opaque heap copy of the instance's values, FMI state and model block */
FmuStatus fmu_get_state(FmuInstance *fmu, const char *call, void **state);
FmuStatus fmu_set_state(FmuInstance *fmu, const char *call, const void *state);
FmuStatus fmu_free_state(FmuInstance *fmu, const char *call, void **state);
FmuStatus fmu_serialized_size(FmuInstance *fmu, const char *call, const void *state, size_t *size);
FmuStatus fmu_serialize(FmuInstance *fmu, const char *call, const void *state, unsigned char *bytes, size_t size);
FmuStatus fmu_deserialize(FmuInstance *fmu, const char *call, const unsigned char *bytes, size_t size, void **state);
/* String variables (constants): get their text, set is refused */
FmuStatus fmu_get_string(FmuInstance *fmu, const char *call, const uint32_t vr[], size_t n, const char *out[]);
FmuStatus fmu_set_string(FmuInstance *fmu, const char *call, const uint32_t vr[], size_t n, const char *const in[]);
/* values of another C type (int, int32_t, bool): store(out, i, value) / load(in, i) convert one value */
typedef void (*FmuStore)(void *out, size_t i, double value);
typedef double (*FmuLoad)(const void *in, size_t i);
FmuStatus fmu_get_as(FmuInstance *fmu, const char *call, FmuType type, const uint32_t vr[], size_t n, void *out,
                     FmuStore store);
FmuStatus fmu_set_as(FmuInstance *fmu, const char *call, FmuType type, const uint32_t vr[], size_t n,
                     const void *in, FmuLoad load);
/* log an illegal call or bad value (printf-style), enter the error state, return FMU_ERROR */
FmuStatus fmu_refuse(FmuInstance *fmu, const char *format, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 2, 3)))
#endif
    ;
/* a call this co-simulation FMU does not support (Model Exchange, clocks, ...) */
FmuStatus fmu_unsupported(FmuInstance *fmu, const char *call);


/* The six FMU-state calls of FMI version X (fmi2 or fmi3) over the functions above: C is its instance type,
   S its spelling of "FMUstate" (the call names are X Get S, X Set S, ...), DESERIALIZE of "Deserialize". */
#define FMU_STATE_CALLS(X, C, S, DESERIALIZE)                                                                   \
    X##Status X##Get##S(C instance, X##S *state)                                                                \
    {                                                                                                           \
        return (X##Status)fmu_get_state((FmuInstance *)instance, #X "Get" #S, state);                           \
    }                                                                                                           \
    X##Status X##Set##S(C instance, X##S state)                                                                 \
    {                                                                                                           \
        return (X##Status)fmu_set_state((FmuInstance *)instance, #X "Set" #S, state);                           \
    }                                                                                                           \
    X##Status X##Free##S(C instance, X##S *state)                                                               \
    {                                                                                                           \
        return (X##Status)fmu_free_state((FmuInstance *)instance, #X "Free" #S, state);                         \
    }                                                                                                           \
    X##Status X##Serialized##S##Size(C instance, X##S state, size_t *size)                                      \
    {                                                                                                           \
        return (X##Status)fmu_serialized_size((FmuInstance *)instance, #X "Serialized" #S "Size", state, size); \
    }                                                                                                           \
    X##Status X##Serialize##S(C instance, X##S state, X##Byte bytes[], size_t size)                             \
    {                                                                                                           \
        return (X##Status)fmu_serialize((FmuInstance *)instance, #X "Serialize" #S, state,                      \
                                        (unsigned char *)bytes, size);                                          \
    }                                                                                                           \
    X##Status X##DESERIALIZE##S(C instance, const X##Byte bytes[], size_t size, X##S *state)                    \
    {                                                                                                           \
        return (X##Status)fmu_deserialize((FmuInstance *)instance, #X #DESERIALIZE #S,                          \
                                          (const unsigned char *)bytes, size, state);                           \
    }

#endif
