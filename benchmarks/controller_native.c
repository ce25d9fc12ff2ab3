/* Timed in C: the native PSSC step (rcci_law_step) against a bare DAQP solve of the same QPs.
 *
 *   controller_native DATA REPEATS [law|plus|warm]
 *
 * With a path named: REPEATS passes of that path alone and nothing timed (for a profiler, e.g. valgrind's
 * callgrind counting the instructions of rcci_law_step and of DAQP's update and solve).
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
 * over the passes: no clock read per call), the latter both in wall-clock time and in the thread's CPU time
 * (which leaves out the time slices of other processes on a shared machine).  Each path reads its inputs
 * from an array of its own, in cycle order (law: the step's arguments; warm and cold: the QP vectors).  Also
 * the cost of one clock read.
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

/* the thread's CPU time [s] */
static double cpu_now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* a pass's time per cycle: wall-clock and the thread's CPU time [s] */
typedef struct {
    double wall, cpu;
} PassTime;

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

#define ARGS (4 + 2 * RCCI_LAW_MAX_PREVIEW + 2)   /* per cycle: the step's arguments, the Python command */

/* |first move of z - the Python controller's command| (SOI, FQ; the commands are inside the box) */
static double command_error(const RcciLawDesign *d, const double *z, const double *a)
{
    return fmax(fabs(z[d->iu_soi] + d->u0[d->iu_soi] - a[ARGS - 2]),
                fabs(z[d->iu_fq] + d->u0[d->iu_fq] - a[ARGS - 1]));
}

/* The recorded sequence (args: ARGS per cycle, vecs: nvec per cycle) and the bare DAQP workspace, set up as
 * the law's (PSSC._setup_solver) */
typedef struct {
    const RcciLawDesign *d;
    int cycles, nvec;
    double *args, *vecs, *v, *H, *A, *z, *lam;
    int *sense;
    DAQPWorkspace work;
    DAQPProblem qp;
    DAQPSettings settings;
} Bench;

static int bench_open(Bench *b, const char *path)
{
    const RcciLawDesign *d = &rcci_law_design;
    int head[2], nz = d->nz, nb = d->nb, k;
    double setup_time;
    FILE *fp = fopen(path, "rb");
    memset(b, 0, sizeof *b);
    b->d = d;
    if (fp == NULL || fread(head, sizeof(int), 2, fp) != 2) return 0;
    b->cycles = head[0], b->nvec = head[1];
    if (d->law != 0 || b->nvec != d->nf + 2 * nb) {
        fprintf(stderr, "the data does not fit the design (a PSSC with %d QP vector entries)\n", d->nf + 2 * nb);
        return 0;
    }
    b->args = malloc(sizeof(double) * (size_t)b->cycles * ARGS);
    b->vecs = malloc(sizeof(double) * (size_t)b->cycles * b->nvec);
    for (k = 0; k < b->cycles; k++)   /* a row of the file: the arguments, then the vectors */
        if (fread(b->args + (size_t)k * ARGS, sizeof(double), ARGS, fp) != ARGS
            || fread(b->vecs + (size_t)k * b->nvec, sizeof(double), (size_t)b->nvec, fp) != (size_t)b->nvec)
            return 0;
    fclose(fp);
    b->v = calloc((size_t)b->nvec, sizeof(double));
    b->H = malloc(sizeof(double) * (size_t)nz * nz);
    b->A = malloc(sizeof(double) * (size_t)d->mg * nz);
    b->z = calloc((size_t)nz, sizeof(double));
    b->lam = calloc((size_t)nb, sizeof(double));
    b->sense = calloc((size_t)nb, sizeof(int));
    memcpy(b->H, d->H, sizeof(double) * (size_t)nz * nz);
    memcpy(b->A, d->Ag, sizeof(double) * (size_t)d->mg * nz);
    memcpy(b->v, d->call, sizeof(double) * (size_t)b->nvec);
    b->qp.n = nz, b->qp.m = nb, b->qp.ms = d->nU, b->qp.H = b->H, b->qp.f = b->v, b->qp.A = b->A;
    b->qp.bupper = b->v + d->nf, b->qp.blower = b->v + d->nf + nb, b->qp.sense = b->sense;
    b->qp.break_points = NULL, b->qp.nh = 0, b->qp.problem_type = 0;
    allocate_daqp_settings(&b->work);
    daqp_default_settings(&b->settings);
    return setup_daqp_main(&b->qp, &b->work, &setup_time, 0) >= 0;
}

static void bench_close(Bench *b)
{
    free_daqp_workspace(&b->work);
    free_daqp_ldp(&b->work);
    free(b->args), free(b->vecs), free(b->v), free(b->H), free(b->A), free(b->z), free(b->lam), free(b->sense);
}

/* One pass of rcci_law_step from a reset instance: per-call times into t (NULL: none), the solve_time
 * outputs into st (NULL: none); returns the largest |command - Python's|.  *mean: the pass's time / cycles. */
static double pass_law(const Bench *b, RcciLaw *law, double *t, double *st, PassTime *mean)
{
    double du = 0.0, t_pass, c_pass;
    int k;
    rcci_law_reset(law);
    t_pass = now(), c_pass = cpu_now();
    for (k = 0; k < b->cycles; k++) {
        const double *a = b->args + (size_t)k * ARGS;
        RcciLawOutput o;
        double t0 = t != NULL ? now() : 0.0;
        rcci_law_step(law, a[0], a[1], a[2], a[3], a + 4, a + 4 + RCCI_LAW_MAX_PREVIEW, RCCI_LAW_MAX_PREVIEW, &o);
        if (t != NULL) t[k] = now() - t0;
        if (st != NULL) st[k] = o.solve_time;
        du = fmax(du, fmax(fabs(o.SOI - a[ARGS - 2]), fabs(o.FQ - a[ARGS - 1])));
    }
    mean->cpu = (cpu_now() - c_pass) / b->cycles, mean->wall = (now() - t_pass) / b->cycles;
    return du;
}

/* One pass of bare DAQP on the recorded vectors: warm (the persistent workspace: update + solve) or cold
 * (daqp_quadprog: setup + solve); times as pass_law's */
static double pass_bare(Bench *b, int warm, double *t, PassTime *mean)
{
    double du = 0.0, t_pass = now(), c_pass = cpu_now();
    DAQPResult res;
    int k, i;
    memset(&res, 0, sizeof res);
    res.x = b->z, res.lam = b->lam;
    for (k = 0; k < b->cycles; k++) {
        const double *a = b->args + (size_t)k * ARGS;
        DAQPProblem q = b->qp;
        double t0 = t != NULL ? now() : 0.0;
        memcpy(b->v, b->vecs + (size_t)k * b->nvec, sizeof(double) * (size_t)b->nvec);
        if (warm) {
            daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d, &b->work, &b->qp);
            daqp_solve(&res, &b->work);
        } else {
            for (i = 0; i < b->d->nb; i++) b->sense[i] = 0;
            daqp_quadprog(&res, &q, &b->settings);
        }
        if (t != NULL) t[k] = now() - t0;
        du = fmax(du, command_error(b->d, b->z, a));
    }
    mean->cpu = (cpu_now() - c_pass) / b->cycles, mean->wall = (now() - t_pass) / b->cycles;
    return du;
}

/* REPEATS passes of the path named (law, plus or warm) after a warm-up one: 0, or 2 for another name */
static int profile_path(Bench *b, RcciLaw *law, RcciLaw *plus, const char *path, int repeats)
{
    PassTime ignore;
    int r;
    if (strcmp(path, "law") != 0 && strcmp(path, "plus") != 0 && strcmp(path, "warm") != 0) return 2;
    for (r = 0; r <= repeats; r++) {
        if (strcmp(path, "warm") == 0)
            pass_bare(b, 1, NULL, &ignore);
        else
            pass_law(b, strcmp(path, "law") == 0 ? law : plus, NULL, NULL, &ignore);
    }
    return 0;
}

int main(int argc, char **argv)
{
    Bench b;
    const char *err = NULL;
    RcciLaw *law, *plus;
    double *t[5], *mean[4], du[3];   /* per call: law, solve_time, plus, warm, cold; per pass: law, warm x wall, cpu */
    PassTime ignore, pt[2];
    int repeats, r, i, n;
    if ((argc != 3 && argc != 4) || !bench_open(&b, argv[1])) {
        fprintf(stderr, "usage: %s DATA REPEATS [law|plus|warm]\n", argv[0]);
        return 2;
    }
    repeats = atoi(argv[2]);
    n = b.cycles * repeats;
    law = rcci_law_new(&rcci_law_design, &err);
    plus = law != NULL ? rcci_law_new(&rcci_law_design_plus, &err) : NULL;
    if (plus == NULL) {
        fprintf(stderr, "rcci_law_new: %s\n", err);
        return 1;
    }
    if (argc == 4) {
        int status = profile_path(&b, law, plus, argv[3], repeats);
        if (status != 0) fprintf(stderr, "usage: %s DATA REPEATS [law|plus|warm]\n", argv[0]);
        rcci_law_free(law), rcci_law_free(plus), bench_close(&b);
        return status;
    }
    for (i = 0; i < 5; i++) t[i] = malloc(sizeof(double) * (size_t)n);
    for (i = 0; i < 4; i++) mean[i] = malloc(sizeof(double) * (size_t)repeats);
    du[0] = pass_law(&b, law, NULL, NULL, &ignore);          /* pass 0: warm-up and the commands' check */
    du[1] = pass_bare(&b, 1, NULL, &ignore);
    du[2] = pass_bare(&b, 0, NULL, &ignore);
    pass_law(&b, plus, NULL, NULL, &ignore);
    for (r = 0; r < repeats; r++) {
        double *at[5];
        for (i = 0; i < 5; i++) at[i] = t[i] + (size_t)r * b.cycles;
        pass_law(&b, law, NULL, NULL, pt);                      /* whole passes, no clock per call */
        pass_bare(&b, 1, NULL, pt + 1);
        mean[0][r] = pt[0].wall, mean[1][r] = pt[1].wall, mean[2][r] = pt[0].cpu, mean[3][r] = pt[1].cpu;
        pass_law(&b, law, at[0], at[1], &ignore);               /* per call */
        pass_bare(&b, 1, at[3], &ignore);
        pass_law(&b, plus, at[2], NULL, &ignore);
        pass_bare(&b, 0, at[4], &ignore);
    }
    printf("cycles %d, repeats %d\n", b.cycles, repeats);
    printf("law_step_us %.3f\nlaw_solve_time_us %.3f\nplus_step_us %.3f\nbare_warm_us %.3f\nbare_cold_us %.3f\n",
           median_us(t[0], n), median_us(t[1], n), median_us(t[2], n), median_us(t[3], n), median_us(t[4], n));
    printf("law_step_p90_us %.3f\nlaw_step_p99_us %.3f\nbare_warm_p90_us %.3f\nbare_warm_p99_us %.3f\n",
           quantile_us(t[0], n, 0.9), quantile_us(t[0], n, 0.99), quantile_us(t[3], n, 0.9), quantile_us(t[3], n, 0.99));
    printf("law_pass_mean_us %.3f\nbare_warm_pass_mean_us %.3f\nlaw_pass_cpu_us %.3f\nbare_warm_pass_cpu_us %.3f\n",
           median_us(mean[0], repeats), median_us(mean[1], repeats), median_us(mean[2], repeats),
           median_us(mean[3], repeats));
    printf("max_du_law_vs_python %.3g\nmax_du_warm_vs_python %.3g\nmax_du_cold_vs_python %.3g\n", du[0], du[1], du[2]);
    {
        double t0 = now(), sum = 0.0;
        int k;
        for (k = 0; k < 100000; k++) sum += now();
        printf("clock_read_ns %.1f\n", (now() - t0) / 100000 * 1e9 + 0.0 * sum);
    }
    rcci_law_free(law);
    rcci_law_free(plus);
    bench_close(&b);
    for (i = 0; i < 5; i++) free(t[i]);
    for (i = 0; i < 4; i++) free(mean[i]);
    return 0;
}
