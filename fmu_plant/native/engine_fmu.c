/*
 * RCCIEngine's model interface (fmu_model.h) over the engine (engine.h): the FMU adapter of
 * fmu_plant/rcci_engine_fmu.py in C.
 *
 * Timing (fmu_common/slave.py): one cycle lasts 120/N_e s; cycle k ends at t0 + k * period. The
 * inputs of a cycle are latched at the first doStep that begins in it; a doStep completes every
 * cycle whose end lies in its interval, so a short step (say 1 ms) holds the outputs.
 * Inputs: NaN/inf SOI or FQ -> the step is discarded (the message names input, value and cycle);
 * outside the injector window -> clamped, with one warning per excursion (status Warning).
 * Parameters are checked at exit initialization: a bad one -> Error naming it.
 */
#include <math.h>

#include "engine.h"
#include "fmu_model.h"

/* relative tolerance, in cycles, when deciding whether a cycle end lies inside a step */
#define CYCLE_TOLERANCE 1e-6

typedef struct {
    EngineModel engine;
    double t0, period;         /* [s] cycle clock */
    int latched;               /* inputs of the cycle in progress are latched */
    double latched_in[2];      /* SOI [CAD bTDC], FQ [mg/cycle] */
    int clamping[2];           /* SOI, FQ currently outside the window (warned) */
    int warned;                /* a clamping warning was logged in this call */
} EngineFmu;

static const char *INPUT_NAMES[2] = {"SOI", "FQ"};
static const double INPUT_LOW[2] = {SOI_MIN, FQ_MIN}, INPUT_HIGH[2] = {SOI_MAX, FQ_MAX};

static EngineFmu *engine_of(FmuInstance *fmu) { return (EngineFmu *)fmu->model; }

/* rcci_engine_fmu.py _read_inputs: finite inputs clamped to the injector window; 0 if one is not finite */
static int read_inputs(FmuInstance *fmu, double out[2])
{
    EngineFmu *e = engine_of(fmu);
    static const int vr[2] = {VR_SOI, VR_FQ};
    long cycle = (long)fmu->values[VR_cycle] + 1;
    int i;
    for (i = 0; i < 2; i++) {
        double value = fmu->values[vr[i]], clamped;
        if (!isfinite(value)) {
            fmu_log(fmu, FMU_DISCARD, "input %s = %g at cycle %ld: not a finite number", INPUT_NAMES[i], value,
                    cycle);
            return 0;
        }
        clamped = fmin(fmax(value, INPUT_LOW[i]), INPUT_HIGH[i]);
        if (clamped != value) {
            if (!e->clamping[i]) {
                fmu_log(fmu, FMU_WARNING, "input %s = %g outside [%g, %g] at cycle %ld: clamped to %g (warned once "
                        "per excursion)", INPUT_NAMES[i], value, INPUT_LOW[i], INPUT_HIGH[i], cycle, clamped);
                e->warned = 1;
            }
            e->clamping[i] = 1;
        } else {
            e->clamping[i] = 0;
        }
        out[i] = clamped;
    }
    return 1;
}

static void publish(FmuInstance *fmu, const EngineCycle *r)
{
    fmu->values[VR_CA50] = r->CA50;
    fmu->values[VR_IMEP] = r->IMEP;
    fmu->values[VR_T_soc] = r->T_soc;
    fmu->values[VR_P_soc] = r->P_soc;
    fmu->values[VR_SOC] = r->SOC;
    fmu->values[VR_misfire] = r->misfire ? 1.0 : 0.0;
}

static FmuStatus initialize(FmuInstance *fmu)
{
    EngineFmu *e = engine_of(fmu);
    EngineSettings s;
    EngineCycle steady;
    double in[2];
    char message[256];
    const double *v = fmu->values;
    s.PR = v[VR_PR], s.T_in = v[VR_T_in], s.P_in = v[VR_P_in], s.N_e = v[VR_N_e];
    s.cv_CA50 = v[VR_cv_CA50], s.cv_IMEP = v[VR_cv_IMEP];
    s.noise_CA50 = v[VR_noise_CA50], s.noise_IMEP = v[VR_noise_IMEP], s.seed = v[VR_seed];
    if (engine_check_settings(&s, message, sizeof message) != NULL) {
        fmu_log(fmu, FMU_ERROR, "invalid parameter: %s (state %s)", message, fmu_state_name(fmu));
        return FMU_ERROR;
    }
    e->warned = 0;
    if (!read_inputs(fmu, in)) {
        fmu_log(fmu, FMU_ERROR, "the initial inputs SOI = %g, FQ = %g must be finite numbers", v[VR_SOI], v[VR_FQ]);
        return FMU_ERROR;
    }
    engine_init(&e->engine, &s, in[0], in[1], &steady);
    publish(fmu, &steady);
    e->t0 = fmu->start_time;
    e->period = 120.0 / s.N_e;
    e->latched = 0;
    fmu->values[VR_cycle] = 0.0;
    return e->warned ? FMU_WARNING : FMU_OK;
}

/* cycles completed at t_end [s]: a whole number >= 0 */
static double cycles_due(const EngineFmu *e, double t_end)
{
    double k = floor((t_end - e->t0) / e->period + CYCLE_TOLERANCE);
    return k > 0.0 ? k : 0.0;
}

/* rcci_engine_fmu.py advance: run the cycles that end in [t, t + h] */
static FmuStatus step(FmuInstance *fmu, double t, double h)
{
    EngineFmu *e = engine_of(fmu);
    double t_end = t + h;
    double due = cycles_due(e, t_end);
    int i;
    e->warned = 0;
    if (due > 2147483647.0)
        return fmu_refuse(fmu, "fmi%dDoStep to t = %.17g s: more than 2^31 - 1 cycles (the Integer output cycle)",
                          fmu->fmi_version, t_end);
    if (!e->latched) /* the cycle in progress starts with this step */
        e->latched = read_inputs(fmu, e->latched_in);
    while (fmu->values[VR_cycle] < due) {
        EngineCycle r;
        if (!e->latched)
            return FMU_DISCARD; /* read_inputs logged which input is bad */
        engine_step(&e->engine, e->latched_in[0], e->latched_in[1], &r);
        publish(fmu, &r);
        fmu->values[VR_cycle] += 1.0;
        e->latched = read_inputs(fmu, e->latched_in); /* the next cycle starts inside this step */
    }
    if (fabs(t_end - (e->t0 + fmu->values[VR_cycle] * e->period)) <= 1e-9 * fmax(1.0, fabs(t_end)))
        e->latched = 0; /* the step ended on a cycle boundary: the next step latches */
    for (i = 0; i < FMU_N_VARIABLES; i++)
        if (fmu_variables[i].causality == FMU_OUTPUT && !isfinite(fmu->values[i])) {
            fmu_log(fmu, FMU_DISCARD, "non-finite output %s = %g at t = %.17g s, cycle %ld (parameters or inputs "
                    "outside what the model can compute)", fmu_variables[i].name, fmu->values[i], t_end,
                    (long)fmu->values[VR_cycle]);
            return FMU_DISCARD;
        }
    return e->warned ? FMU_WARNING : FMU_OK;
}

const FmuModel fmu_model = {.size = sizeof(EngineFmu), .initialize = initialize, .step = step};
