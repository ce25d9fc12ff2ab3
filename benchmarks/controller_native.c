/* Timed in C: the native PSSC step (rcci_law_step) against a bare DAQP solve of the same QPs.
 *
 *   controller_native DATA REPEATS
 *
 * DATA (written by benchmarks/controller_native.py, little-endian doubles after two ints): per cycle the
 * step's arguments (CA50, IMEP, CA50_ref, IMEP_ref, 10 + 10 previews), the Python controller's command
 * (SOI, FQ) and the QP vectors DAQP was given (f, bupper, blower).  Passes over the sequence, interleaved
 * so that machine load hits every path alike (pass 0 is a warm-up and checks the commands):
 *   law   rcci_law_step from a reset instance (filter, trajectory, QP vectors, DAQP, output, and the two
 *         clock reads of its solve_time output);
 *   warm  a persistent DAQP workspace on the design's H and A: copy the recorded vectors, update, solve
 *         (what the law's solve does: the working set kept from cycle to cycle);
 *   cold  daqp_quadprog on the same QP (setup + solve, a new workspace every cycle);
 *   plus  rcci_law_step of the PSSC+ preset (rcci_law_design_plus: tracking and move costs, offset-free
 *         filter, steady-state map) on the same measurements and targets.
 * Each of law and warm is timed twice: per call (median) and per pass (the pass's time / cycles, the median
 * over the passes: no clock read per call).  Also the cost of one clock read.
 * Prints the times [us] and each path's largest |command - the Python controller's| (pass 0). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>

#include "api.h"
#include "utils.h"
#include "design.h"
#include "design_plus.h"

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static int by_value(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median_us(double *v, int n)
{
    qsort(v, (size_t)n, sizeof(double), by_value);
    return 1e6 * (n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]));
}

/* the q-quantile [us] of v (sorted by median_us) */
static double quantile_us(const double *v, int n, double q)
{
    return 1e6 * v[(int)(q * (n - 1))];
}

/* |first move of z - the Python controller's command| (SOI, FQ; the commands are inside the box) */
static double command_error(const RcciLawDesign *d, const double *z, const double *a)
{
    return fmax(fabs(z[d->iu_soi] + d->u0[d->iu_soi] - a[24]), fabs(z[d->iu_fq] + d->u0[d->iu_fq] - a[25]));
}

int main(int argc, char **argv)
{
    const RcciLawDesign *d = &rcci_law_design;
    int head[2], cycles, nvec, row, repeats, r, k, nb = d->nb, nz = d->nz;
    double *data, *t_law, *t_plus, *t_solve, *pass_law, *pass_warm, *t_warm, *t_cold, du[3] = {0.0, 0.0, 0.0};
    FILE *fp;
    const char *err = NULL;
    RcciLaw *law, *plus;
    DAQPWorkspace work;
    DAQPProblem qp;
    DAQPResult res;
    DAQPSettings settings;
    double *v, *H, *A, *z, *lam, *z_warm, setup_time;
    int *sense;
    if (argc != 3 || (fp = fopen(argv[1], "rb")) == NULL || fread(head, sizeof(int), 2, fp) != 2) {
        fprintf(stderr, "usage: %s DATA REPEATS\n", argv[0]);
        return 2;
    }
    cycles = head[0];
    nvec = head[1];
    repeats = atoi(argv[2]);
    row = 4 + 2 * RCCI_LAW_MAX_PREVIEW + 2 + nvec;
    if (d->law != 0 || nvec != d->nf + 2 * nb) {
        fprintf(stderr, "the data does not fit the design (a PSSC with %d QP vector entries)\n", d->nf + 2 * nb);
        return 2;
    }
    data = malloc(sizeof(double) * (size_t)cycles * row);
    if (fread(data, sizeof(double), (size_t)cycles * row, fp) != (size_t)cycles * row) return 2;
    fclose(fp);
    t_law = malloc(sizeof(double) * (size_t)cycles * repeats);
    t_solve = malloc(sizeof(double) * (size_t)cycles * repeats);
    t_plus = malloc(sizeof(double) * (size_t)cycles * repeats);
    pass_law = malloc(sizeof(double) * (size_t)repeats);
    pass_warm = malloc(sizeof(double) * (size_t)repeats);
    t_warm = malloc(sizeof(double) * (size_t)cycles * repeats);
    t_cold = malloc(sizeof(double) * (size_t)cycles * repeats);
    law = rcci_law_new(d, &err);
    plus = law != NULL ? rcci_law_new(&rcci_law_design_plus, &err) : NULL;
    if (plus == NULL) {
        fprintf(stderr, "rcci_law_new: %s\n", err);
        return 1;
    }
    /* the bare workspace, set up as the law's (PSSC._setup_solver) */
    v = calloc((size_t)nvec, sizeof(double));
    H = malloc(sizeof(double) * (size_t)nz * nz);
    A = malloc(sizeof(double) * (size_t)d->mg * nz);
    z = calloc((size_t)nz, sizeof(double));
    z_warm = calloc((size_t)nz, sizeof(double));
    lam = calloc((size_t)nb, sizeof(double));
    sense = calloc((size_t)nb, sizeof(int));
    memcpy(H, d->H, sizeof(double) * (size_t)nz * nz);
    memcpy(A, d->Ag, sizeof(double) * (size_t)d->mg * nz);
    memcpy(v, d->call, sizeof(double) * (size_t)nvec);
    qp.n = nz, qp.m = nb, qp.ms = d->nU, qp.H = H, qp.f = v, qp.A = A, qp.bupper = v + d->nf;
    qp.blower = v + d->nf + nb, qp.sense = sense, qp.break_points = NULL, qp.nh = 0, qp.problem_type = 0;
    memset(&work, 0, sizeof work);
    allocate_daqp_settings(&work);
    if (setup_daqp_main(&qp, &work, &setup_time, 0) < 0) return 1;
    daqp_default_settings(&settings);
    memset(&res, 0, sizeof res);
    for (r = 0; r <= repeats; r++) {
        double t_pass;
        rcci_law_reset(law);
        t_pass = now();
        for (k = 0; k < cycles; k++) {          /* law, whole pass (no clock per call) */
            const double *a = data + (size_t)k * row;
            RcciLawOutput o;
            rcci_law_step(law, a[0], a[1], a[2], a[3], a + 4, a + 4 + RCCI_LAW_MAX_PREVIEW, RCCI_LAW_MAX_PREVIEW, &o);
        }
        if (r) pass_law[r - 1] = (now() - t_pass) / cycles;
        t_pass = now();
        for (k = 0; k < cycles; k++) {          /* warm, whole pass */
            const double *a = data + (size_t)k * row;
            memcpy(v, a + 26, sizeof(double) * (size_t)nvec);
            daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d, &work, &qp);
            res.x = z_warm, res.lam = lam;
            daqp_solve(&res, &work);
        }
        if (r) pass_warm[r - 1] = (now() - t_pass) / cycles;
        rcci_law_reset(law);
        for (k = 0; k < cycles; k++) {          /* law */
            const double *a = data + (size_t)k * row;
            RcciLawOutput o;
            double t0 = now();
            rcci_law_step(law, a[0], a[1], a[2], a[3], a + 4, a + 4 + RCCI_LAW_MAX_PREVIEW, RCCI_LAW_MAX_PREVIEW, &o);
            if (r) t_law[(r - 1) * cycles + k] = now() - t0, t_solve[(r - 1) * cycles + k] = o.solve_time;
            else du[0] = fmax(du[0], fmax(fabs(o.SOI - a[24]), fabs(o.FQ - a[25])));
        }
        for (k = 0; k < cycles; k++) {          /* warm */
            const double *a = data + (size_t)k * row;
            double t0 = now();
            memcpy(v, a + 26, sizeof(double) * (size_t)nvec);
            daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d, &work, &qp);
            res.x = z_warm, res.lam = lam;
            daqp_solve(&res, &work);
            if (r) t_warm[(r - 1) * cycles + k] = now() - t0;
            else du[1] = fmax(du[1], command_error(d, z_warm, a));
        }
        rcci_law_reset(plus);
        for (k = 0; k < cycles; k++) {          /* plus */
            const double *a = data + (size_t)k * row;
            RcciLawOutput o;
            double t0 = now();
            rcci_law_step(plus, a[0], a[1], a[2], a[3], a + 4, a + 4 + RCCI_LAW_MAX_PREVIEW, RCCI_LAW_MAX_PREVIEW, &o);
            if (r) t_plus[(r - 1) * cycles + k] = now() - t0;
        }
        for (k = 0; k < cycles; k++) {          /* cold */
            const double *a = data + (size_t)k * row;
            DAQPProblem q = qp;
            double t0;
            int i;
            memcpy(v, a + 26, sizeof(double) * (size_t)nvec);
            for (i = 0; i < nb; i++) sense[i] = 0;
            q.sense = sense;
            t0 = now();
            res.x = z, res.lam = lam;
            daqp_quadprog(&res, &q, &settings);
            if (r) t_cold[(r - 1) * cycles + k] = now() - t0;
            if (!r) du[2] = fmax(du[2], command_error(d, z, a));
        }
    }
    printf("cycles %d, repeats %d\n", cycles, repeats);
    printf("law_solve_time_us %.3f\n", median_us(t_solve, cycles * repeats));
    printf("law_pass_mean_us %.3f\nbare_warm_pass_mean_us %.3f\n", median_us(pass_law, repeats),
           median_us(pass_warm, repeats));
    {
        double t0 = now(), t = 0.0;
        for (k = 0; k < 100000; k++) t += now();
        printf("clock_read_ns %.1f\n", (now() - t0) / 100000 * 1e9 + 0.0 * t);
    }
    printf("law_step_us %.3f\nbare_warm_us %.3f\nbare_cold_us %.3f\n", median_us(t_law, cycles * repeats),
           median_us(t_warm, cycles * repeats), median_us(t_cold, cycles * repeats));
    printf("plus_step_us %.3f\n", median_us(t_plus, cycles * repeats));
    printf("law_step_p90_us %.3f\nlaw_step_p99_us %.3f\nbare_warm_p90_us %.3f\nbare_warm_p99_us %.3f\n",
           quantile_us(t_law, cycles * repeats, 0.9), quantile_us(t_law, cycles * repeats, 0.99),
           quantile_us(t_warm, cycles * repeats, 0.9), quantile_us(t_warm, cycles * repeats, 0.99));
    printf("max_du_law_vs_python %.3g\nmax_du_warm_vs_python %.3g\nmax_du_cold_vs_python %.3g\n", du[0], du[1], du[2]);
    rcci_law_free(law);
    rcci_law_free(plus);
    free_daqp_workspace(&work);
    free_daqp_ldp(&work);
    return 0;
}
