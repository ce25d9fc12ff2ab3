/*
 * vec_math.h against libm: the largest error in ulps of libm's result over the arguments the engine
 * passes (exp: -745 to 710, dense in -60 to 60; log: positive normal and subnormal numbers, dense in
 * 1e2 to 1e9), libm's answer on the values outside the polynomials' range, and (x86_64) the same bits
 * from the SSE2 and AVX2 variants. Prints "exp <ulps> log <ulps> special <mismatches> variants <mismatches>".
 */
#include "vec_math.h"

#include <stdio.h>
#include <stdlib.h>

#define N 4096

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

int main(void)
{
    static double x[N], y[N];
    static const double exp_special[] = {-800.0, -745.5, -720.0, 709.5, 800.0, NAN, INFINITY, -INFINITY};
    static const double log_special[] = {0.0, -0.0, -1.0, 4.9e-324, 1e-310, DBL_MAX, NAN, INFINITY, -INFINITY};
    double worst_exp = 0.0, worst_log = 0.0;
    int round, i, special = 0, variants = 0;
    for (round = 0; round < 200; round++) {
        for (i = 0; i < N; i++)
            x[i] = round % 2 ? uniform(-60.0, 60.0) : uniform(-745.0, 710.0);
        vec_exp(x, y, N);
        for (i = 0; i < N; i++)
            worst_exp = fmax(worst_exp, ulps(y[i], exp(x[i])));
#if defined(__GNUC__) && defined(__x86_64__)
        if (__builtin_cpu_supports("avx2")) {
            static double z[N];
            vec_exp_sse2(x, y, N), vec_exp_avx2(x, z, N);
            variants += !same_bits(y, z, N);
        }
#endif
        for (i = 0; i < N; i++)
            x[i] = round % 2 ? exp(uniform(log(1e2), log(1e9))) : exp(uniform(-744.0, 709.0));
        vec_log(x, y, N);
        for (i = 0; i < N; i++)
            worst_log = fmax(worst_log, ulps(y[i], log(x[i])));
#if defined(__GNUC__) && defined(__x86_64__)
        if (__builtin_cpu_supports("avx2")) {
            static double z[N];
            vec_log_sse2(x, y, N), vec_log_avx2(x, z, N);
            variants += !same_bits(y, z, N);
        }
#endif
    }
    vec_exp(exp_special, y, 8);
    for (i = 0; i < 8; i++)
        special += ulps(y[i], exp(exp_special[i])) != 0.0;
    vec_log(log_special, y, 9);
    for (i = 0; i < 9; i++)
        special += ulps(y[i], log(log_special[i])) != 0.0;
    printf("exp %.3f log %.3f special %d variants %d\n", worst_exp, worst_log, special, variants);
    return 0;
}
