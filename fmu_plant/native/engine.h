/*
 * The cycle-by-cycle RCCI engine of fmu_plant/engine.py in C: same equations, parameters and
 * numerical method (fixed 1-CAD grid, exact per-interval first law, Picard sweeps, Chebyshev
 * table of the motored trace), same random stream (numpy's default_rng(seed).standard_normal).
 * engine.py and MODEL.md document every equation; tests hold this code to engine.py.
 * No FMI here; one EngineModel is a plain block of data (no pointers).
 */
#ifndef ENGINE_H
#define ENGINE_H

#include <stddef.h>

#include "numpy_random.h"

#define ENGINE_N_INTERVALS 264 /* (theta_evo - theta_ivc) / dtheta */
#define ENGINE_N_NODES (ENGINE_N_INTERVALS + 1)
#define ENGINE_MOT_DEG 8 /* Chebyshev degree of the motored-trace table in T_ivc */

#define SOI0 40.0      /* [CAD bTDC] nominal start of injection */
#define FQ0 19.0       /* [mg/cycle] nominal fuel quantity */
#define SOI_MIN 0.0    /* [CAD bTDC] */
#define SOI_MAX 90.0   /* [CAD bTDC] */
#define FQ_MIN 0.0     /* [mg/cycle] */
#define FQ_MAX 60.0    /* [mg/cycle] */

typedef struct {
    double PR;   /* [%] premixed ratio */
    double T_in; /* [K] intake manifold temperature */
    double P_in; /* [kPa] intake manifold pressure */
    double N_e;  /* [rpm] engine speed */
    double cv_CA50, cv_IMEP;       /* [CAD], [kPa] open-loop std. devs of cyclic variability */
    double noise_CA50, noise_IMEP; /* [CAD], [kPa] measurement-noise std. devs */
    double seed;                   /* integer >= 0 */
} EngineSettings;

/* One cycle's results (engine.py CycleResult, the fields the FMU publishes and the state). */
typedef struct {
    double CA50, IMEP;           /* [CAD aTDC], [kPa] reported (with measurement noise) */
    double CA50_true, IMEP_true; /* [CAD aTDC], [kPa] */
    double T_soc, P_soc, SOC;    /* [K], [kPa], [CAD aTDC] */
    int misfire;
    double T_res; /* [K] residual temperature passed to the next cycle */
} EngineCycle;

typedef struct {
    EngineSettings settings;
    /* grid and geometry [m^3, CAD, ...] */
    double theta[ENGINE_N_NODES], V[ENGINE_N_NODES];
    double lnVm[ENGINE_N_INTERVALS], dlnV[ENGINE_N_INTERVALS], dlnVm1[ENGINE_N_INTERVALS];
    double dV[ENGINE_N_INTERVALS], ln_hA[ENGINE_N_INTERVALS];
    /* (V_j / V_j+1)^G300 (rounded, and the rest a300_lo) and Vm^(G300 - 1) / V_j+1^G300, G300 the gamma
       fit at 0 K (engine.c) */
    double a300[ENGINE_N_INTERVALS], a300_lo[ENGINE_N_INTERVALS], b300[ENGINE_N_INTERVALS];
    double V_d, V_ivc, P_ivc, Sp, LHV, AFR_st, frac50, lnA_base, ln6N_patm, P_exh_Pa;
    int i_late;
    /* motored trace: Chebyshev coefficients in T_ivc of ln p (nodes), wall heat (intervals) and ln(m R) */
    double mot_lo, mot_hi;
    double cLP[ENGINE_MOT_DEG + 1][ENGINE_N_NODES], c_lnmR[ENGINE_MOT_DEG + 1];
    double cQW[ENGINE_MOT_DEG + 1][ENGINE_N_INTERVALS];
    /* variability amplitudes: T_ivc [K], ln knock threshold [-], relative efficiency [-] */
    double sigma_Tivc, sigma_lnth, sigma_eta;
    /* state */
    double T_res; /* [K] */
    long cycle;
    pcg64_state rng;
} EngineModel;

/* Check settings (as engine.py's validate); NULL if valid, else the message naming the bad one. */
const char *engine_check_settings(const EngineSettings *s, char *message, size_t size);

/* Build the model (settings already checked), reset to the steady state at (SOI, FQ). */
void engine_init(EngineModel *m, const EngineSettings *s, double SOI, double FQ, EngineCycle *steady);

/* Residual state to the noise-free steady state at (SOI, FQ), generator re-seeded (engine.py reset). */
void engine_reset(EngineModel *m, double SOI, double FQ, EngineCycle *steady);

/* One engine cycle at inputs within the injector window (engine.py step). */
void engine_step(EngineModel *m, double SOI, double FQ, EngineCycle *out);

#endif
