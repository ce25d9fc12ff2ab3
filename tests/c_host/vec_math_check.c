/*
 * vec_math.h against libm: the largest error in ulps of libm's result over the arguments the engine
 * passes (exp and expm1: -745 to 710, dense in -60 to 60 and in -2 to 2; vm_expm1_small: -0.01 to 0.01;
 * log: positive normal and subnormal numbers, dense in 1e2 to 1e9), libm's answer on the values outside
 * the polynomials' range, vec_rows against the plain sum in the same order (bit for bit), and (x86_64)
 * the same bits from the SSE2 and AVX2 variants. Prints "exp <ulps> expm1 <ulps> expm1_small <ulps>
 * log <ulps> rows <mismatches> special <mismatches> variants <mismatches>".
 */
#include "vec_math.h"

#include <stdio.h>
#include <stdlib.h>

#define N 4096
#define ROWS 9

typedef void ArrayFunction(const double *x, double *y, int n);

static double ulps(double got, double want)
{
    if (got == want || (isnan(got) && isnan(want)))
        return 0.0;
    return fabs(got - want) / (nextafter(fabs(want), INFINITY) - fabs(want));
}

static unsigned long long state = 88172645463325252ull;

static double uniform(double lo, double hi) /* xorshift64 */
{
    state ^= state << 13, state ^= state >> 7, state ^= state << 17;
    return lo + (hi - lo) * ((double)(state >> 11) / 9007199254740992.0);
}

static int same_bits(const double *a, const double *b, int n)
{
    return memcmp(a, b, (size_t)n * sizeof *a) == 0;
}

/* the largest error of f against libm's g over x[0..n) */
static double worst_ulps(ArrayFunction *f, double (*g)(double), const double *x, int n)
{
    static double y[N];
    double worst = 0.0;
    int i;
    f(x, y, n);
    for (i = 0; i < n; i++)
        worst = fmax(worst, ulps(y[i], g(x[i])));
    return worst;
}

/* 1 if the variants a and b differ on x[0..n) */
static int variants_differ(ArrayFunction *a, ArrayFunction *b, const double *x, int n)
{
    static double y[N], z[N];
    a(x, y, n), b(x, z, n);
    return !same_bits(y, z, n);
}

/* elements of f(x) that are not libm's g(x) on the n special values x */
static int special_mismatches(ArrayFunction *f, double (*g)(double), const double *x, int n)
{
    double y[16];
    int i, mismatches = 0;
    f(x, y, n);
    for (i = 0; i < n; i++)
        mismatches += ulps(y[i], g(x[i])) != 0.0;
    return mismatches;
}

/* the special values x (all outside |x| <= 0.01, NaN included) that vm_expm1_small_outside does not flag */
static int small_outside_misses(const double *x, int n)
{
    int i, misses = 0;
    for (i = 0; i < n; i++)
        misses += vm_expm1_small_outside(x[i]) != 1;
    return misses + (vm_expm1_small_outside(0.0100000000000001) != 1) + (vm_expm1_small_outside(-0.01) != 0);
}

/* vec_rows on random rows: elements differing from the plain sum in the same order, and variants differing */
static int rows_mismatches(int *variants)
{
    static double rows[ROWS * N], y[N];
    double w[ROWS];
    int i, k, mismatches = 0;
    for (k = 0; k < ROWS; k++)
        w[k] = uniform(-2.0, 2.0);
    for (i = 0; i < ROWS * N; i++)
        rows[i] = uniform(-20.0, 20.0);
    vec_rows(w, ROWS, rows, N, y, N - 3); /* a length that is not a multiple of the vector width */
    for (i = 0; i < N - 3; i++) {
        double s = 0.0;
        for (k = 0; k < ROWS; k++)
            s += w[k] * rows[k * N + i];
        mismatches += memcmp(&s, &y[i], sizeof s) != 0;
    }
#if defined(__GNUC__) && defined(__x86_64__)
    if (__builtin_cpu_supports("avx2")) {
        static double z[N];
        vec_rows_sse2(w, ROWS, rows, N, y, N), vec_rows_avx2(w, ROWS, rows, N, z, N);
        *variants += !same_bits(y, z, N);
    }
#endif
    return mismatches;
}

int main(void)
{
    static double x[N];
    static const double exp_special[] = {-800.0, -745.5, -720.0, 709.5, 800.0, NAN, INFINITY, -INFINITY};
    static const double log_special[] = {0.0, -0.0, -1.0, 4.9e-324, 1e-310, DBL_MAX, NAN, INFINITY, -INFINITY};
    double worst_exp = 0.0, worst_expm1 = 0.0, worst_small = 0.0, worst_log = 0.0;
    int round, i, special = 0, variants = 0, rows;
    for (round = 0; round < 300; round++) {
        double lo = round % 3 == 0 ? -745.0 : round % 3 == 1 ? -60.0 : -2.0;
        for (i = 0; i < N; i++)
            x[i] = uniform(lo, -lo * 710.0 / 745.0);
        worst_exp = fmax(worst_exp, worst_ulps(vec_exp, exp, x, N));
        worst_expm1 = fmax(worst_expm1, worst_ulps(vec_expm1, expm1, x, N));
#if defined(__GNUC__) && defined(__x86_64__)
        if (__builtin_cpu_supports("avx2"))
            variants += variants_differ(vec_exp_sse2, vec_exp_avx2, x, N) +
                        variants_differ(vec_expm1_sse2, vec_expm1_avx2, x, N);
#endif
        for (i = 0; i < N; i++) {
            double r = uniform(-0.01, 0.01);
            worst_small = fmax(worst_small, ulps(vm_expm1_small(r), expm1(r)));
            special += (int)vm_expm1_small_outside(r);
        }
        for (i = 0; i < N; i++)
            x[i] = round % 2 ? exp(uniform(log(1e2), log(1e9))) : exp(uniform(-744.0, 709.0));
        worst_log = fmax(worst_log, worst_ulps(vec_log, log, x, N));
#if defined(__GNUC__) && defined(__x86_64__)
        if (__builtin_cpu_supports("avx2"))
            variants += variants_differ(vec_log_sse2, vec_log_avx2, x, N);
#endif
    }
    special = special_mismatches(vec_exp, exp, exp_special, 8) + special_mismatches(vec_expm1, expm1, exp_special, 8) +
              small_outside_misses(exp_special, 8) +
              special_mismatches(vec_log, log, log_special, 9);
    rows = rows_mismatches(&variants);
    printf("exp %.3f expm1 %.3f expm1_small %.3f log %.3f rows %d special %d variants %d\n", worst_exp, worst_expm1,
           worst_small, worst_log, rows, special, variants);
    return 0;
}
