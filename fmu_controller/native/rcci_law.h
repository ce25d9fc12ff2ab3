/* The online law of the RCCI cycle controller in C99: Kalman filter (offset-free disturbance), DSMC
 * (Eq. 7 with preview), PSSC (Eq. 20 with preview, PSSC+ tracking and move costs) solved by DAQP, the
 * admissible-target projection, the steady-state map correction, the fallbacks and the status bits.
 *
 * It is fmu_controller/controller.py's CycleController.step, cycle for cycle; the design (every matrix
 * computed once) comes from fmu_controller/native_design.py as generated constants (RcciLawDesign).
 * No globals: every instance owns its state and its DAQP workspace.  Deviation variables inside,
 * absolute units at the interface, as in Python.
 */
#ifndef RCCI_LAW_H
#define RCCI_LAW_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Status bits (fmu_controller.controller.Status) */
#define RCCI_LAW_MEAS_REJECTED 1
#define RCCI_LAW_REF_REJECTED 2
#define RCCI_LAW_FALLBACK_SHIFTED 4
#define RCCI_LAW_FALLBACK_DSMC 8
#define RCCI_LAW_SATURATED 16
#define RCCI_LAW_ESTIMATE_RESET 32
#define RCCI_LAW_INTERNAL_ERROR 64

/* the largest loop delay [cycles] and preview the law takes (controller.py MAX_DELAY_CYCLES, MAX_PREVIEW) */
#define RCCI_LAW_MAX_DELAY_CYCLES 10
#define RCCI_LAW_MAX_PREVIEW 10

typedef struct {
    const char *name;   /* a DAQP setting as daqp.Model's settings name it, e.g. "primal_tol" */
    double value;
} RcciSolverOption;

/* The design: written by native_design.py; matrices row-major, deviation variables. */
typedef struct {
    int law;                          /* 0 PSSC, 1 DSMC */
    int n, m, na;                     /* states, inputs (= outputs = 2), filter states (n or n + 2) */
    int N, Nl;                        /* horizon; the law's horizon of targets (PSSC N, DSMC 1) */
    int preview, preview_used;        /* preview setting; min(preview, Nl - 1) */
    int delay_cycles, offset_free, steady_map, uses_last_input;
    int iy_ca50, iy_imep, iu_soi, iu_fq, ix_t, ix_p;   /* positions (ix_*: -1 if the model lacks it) */
    double x0_T_soc, x0_P_soc;        /* operating point of those states (NaN without) */
    const double *u0, *y0;            /* operating point: inputs (m), outputs (m) */
    const double *u_lo, *u_hi;        /* input box, deviation (m) */
    const double *u_min, *u_max;      /* input box, absolute (m) */
    const double *meas_lims, *ref_lims;   /* plausibility windows (CA50 lo, hi, IMEP lo, hi) */
    const double *kf_M;               /* steady Kalman gain (na x m) */
    const double *kf_C;               /* filter output matrix (m x na) */
    const double *kf_AB;              /* filter [A B] (na x (na + m)) */
    const double *A, *B;              /* model, for the prediction through pending commands */
    const double *dsmc_Mall;          /* DSMC u_eq = Mall [x; y_d] (m x (n + m)) */
    const double *dsmc_Md;            /* ... + Md (H(k) - H(k+1)) (m x m) */
    /* PSSC: min 1/2 z'Hz + f'z s.t. bl <= [z(0:nU); Ag z] <= bu, z = [U; y~; t] */
    int nz, nU, nf, nb, mg, nv;       /* variables, moves, len(f), bounds (nU + mg), rows of Ag, len(v) */
    const double *H, *Ag;             /* (nz x nz), (mg x nz) */
    const double *Mall, *call;        /* v = [f; bu; bl] = Mall [x; y_d] + call (nv x (n + m)) */
    const double *Md;                 /* f += Md delta (nf x Nl m) */
    const double *Mu;                 /* f += Mu u(k-1) (nf x m), with a move weight */
    const double *offset_weight;      /* c (m) */
    int n_Y_rows, n_Y_vertices;       /* admissible steady outputs Y = {y : F y <= f}, its polygon */
    const double *Y_F, *Y_f, *Y_V, *Y_W, *Y_invW;   /* (rows x 2), rows, vertices, edges, 1/edges (NaN) */
    /* the published admissible reference: the plant's reachable outputs on the map, a (CA50, IMEP) polygon */
    int n_R_vertices;                 /* 0: published as it is (DSMC, a model without a map) */
    const double *R_V, *R_W, *R_invW, *R_weight;   /* vertices, edges, 1/edges (NaN), weights (CA50, IMEP) */
    /* steady-state map: e(u) bilinear on the grid, clipped to it */
    int map_n0, map_n1;
    const double *map_grid0, *map_grid1, *map_inv_width0, *map_inv_width1;
    const double *map_cells;          /* ((n0 - 1) x (n1 - 1) x 4 x m): C0, C1, C2, C3 per cell */
    const double *map_lag;            /* lag weight w per output (m) */
    int n_solver_options;
    const RcciSolverOption *solver_options;
} RcciLawDesign;

typedef struct {
    double SOI, FQ;                   /* command for the next cycle [CAD bTDC], [mg/cycle] */
    double CA50_adm, IMEP_adm;        /* admissible reference (PSSC) / target (DSMC) */
    double T_soc_est, P_soc_est;      /* estimates (NaN: the model has no such state) */
    int status;                       /* RCCI_LAW_* bits, 0 normally */
    double solve_time;                /* s, law computation (vectors and QP; DSMC evaluation) */
} RcciLawOutput;

typedef struct RcciLaw RcciLaw;

/* A new instance at the operating point, or NULL (out of memory, a design that does not fit, DAQP setup
 * failed); *error (if given) gets a message then. */
RcciLaw *rcci_law_new(const RcciLawDesign *design, const char **error);
void rcci_law_free(RcciLaw *law);
/* Back to the operating point: estimate x0, command u0 clipped, no plan (DAQP's working set kept). */
void rcci_law_reset(RcciLaw *law);
/* What to publish before the first step. */
void rcci_law_initial_output(const RcciLaw *law, RcciLawOutput *out);
/* Measurement y(k) of the cycle just completed -> command u(k) for the next cycle.  *_ref: the targets of
 * the command's cycle; *_preview[j - 1] (j = 1 .. n_preview, may be NULL with n_preview = 0) those of
 * cycle k+1+j (used for j <= preview). */
void rcci_law_step(RcciLaw *law, double CA50, double IMEP, double CA50_ref, double IMEP_ref,
                   const double *CA50_preview, const double *IMEP_preview, int n_preview, RcciLawOutput *out);
/* Steps taken since the reset. */
long rcci_law_cycle(const RcciLaw *law);
/* Everything step() carries from cycle to cycle (CycleController.get_state): filter prior and posterior, last
 * command and the one before, last valid reference, plan and its position, admissible reference, pending
 * commands, cycle count, as rcci_law_state_size(law) bytes without pointers.  Both calls reset DAQP's
 * working set to a cold start (as PSSC.get_state/set_state: DAQP's factorization is not part of the state),
 * so the live instance and every restored one continue alike.  rcci_law_set_state returns 0 (nothing
 * changed) if the bytes are not a state of this design or hold a non-finite command, reference or plan. */
size_t rcci_law_state_size(const RcciLaw *law);
void rcci_law_get_state(RcciLaw *law, void *bytes);
int rcci_law_set_state(RcciLaw *law, const void *bytes);

#ifdef __cplusplus
}
#endif

#endif
