/*
 * exp, expm1 and log over arrays, and weighted sums of matrix rows, written so that compilers vectorize
 * the loops (no -ffast-math; on x86_64 with gcc or clang an AVX2 variant is chosen at run time where the
 * CPU has it, SSE2 otherwise); expm1 of small arguments for the caller's own vectorized loops.
 * exp, log and expm1 of small arguments are within 1 ulp of libm, expm1 within 2 ulp; elements outside
 * the range the polynomials cover (exp, expm1: [-708, 709]; log: positive normal numbers), NaN included,
 * are recomputed with libm, so every input gets libm's answer there.
 */
#ifndef VEC_MATH_H
#define VEC_MATH_H

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

static const double VM_LN2_HI = 6.93147180369123816490e-01; /* trailing 32 bits zero: k * LN2_HI is exact */
static const double VM_LN2_LO = 1.90821492927058770002e-10;

static uint64_t vm_bits(double d)
{
    uint64_t u;
    memcpy(&u, &d, sizeof u);
    return u;
}

static double vm_double(uint64_t u)
{
    double d;
    memcpy(&d, &u, sizeof d);
    return d;
}

/* exp (MINUS 0, LIBM exp, LOW -708) or expm1 (MINUS 1, LIBM expm1, LOW -inf) over an array: x = k ln2 + r,
   |r| <= ln2 / 2, q = exp(r) - 1 by its Taylor series to r^13 (Estrin's scheme), the result 2^k - MINUS + 2^k q (for exp the
   same bits as 2^k (1 + q), since 2^k is an exact scale; for expm1 2^k - 1 is exact, so only the sum
   rounds). Arguments in [LOW, 709] are computed here (expm1 of anything below -708 is -1, libm's result
   too), the others by libm. NAME and ATTR name the variant and its function attributes. */
#define VM_EXP_BODY(NAME, ATTR, MINUS, LIBM, LOW) \
static ATTR void NAME(const double *x, double *y, int n)                                      \
{                                                                                             \
    const double shift = 6755399441055744.0; /* 1.5 * 2^52: adding it rounds to an integer */ \
    const uint64_t shift_bits = vm_bits(shift);                                               \
    const uint64_t sign = (uint64_t)1 << 63, abs_708 = vm_bits(708.0), neg_inf = vm_bits(-INFINITY); \
    uint64_t outside = 0; /* 1 if the last loop is needed (integer tests: they vectorize) */   \
    int i;                                                                                    \
    for (i = 0; i < n; i++) {                                                                 \
        /* expm1 computes x < -708 as -708; exp leaves it, as x > 709 and NaN, to the last loop */  \
        double xi = LOW < -708.0 ? (x[i] > -708.0 ? x[i] : -708.0) : x[i];                    \
        uint64_t b = vm_bits(x[i]), beyond = (abs_708 - (b & ~sign)) >> 63; /* |x| > 708, NaN */ \
        outside |= LOW < -708.0 ? (beyond & ~(b >> 63)) | ((neg_inf - b) >> 63) : beyond;       \
        xi = LOW < -708.0 ? (xi < 709.0 ? xi : 709.0) : xi;                                   \
        double t = xi * 1.4426950408889634 + shift, kd = t - shift;                           \
        double r = (xi - kd * VM_LN2_HI) - kd * VM_LN2_LO, p;                                 \
        uint64_t k = vm_bits(t) - shift_bits; /* k as a two's-complement integer */           \
        double r2 = r * r, r4 = r2 * r2; /* Estrin's scheme: short dependency chains */       \
        p = ((0.5 + r * (1.0 / 6.0)) + r2 * (1.0 / 24.0 + r * (1.0 / 120.0))) +                \
            r4 * (((1.0 / 720.0 + r * (1.0 / 5040.0)) + r2 * (1.0 / 40320.0 + r * (1.0 / 362880.0))) + \
                  r4 * ((1.0 / 3628800.0 + r * (1.0 / 39916800.0)) +                          \
                        r2 * (1.0 / 479001600.0 + r * (1.0 / 6227020800.0))));               \
        p = r + r2 * p;                                                                       \
        double scale = vm_double((k + 1023u) << 52);                                          \
        y[i] = (scale - MINUS) + scale * p;                                                   \
    }                                                                                         \
    for (i = 0; outside && i < n; i++)                                                        \
        if (!(x[i] >= LOW && x[i] <= 709.0))                                                  \
            y[i] = LIBM(x[i]);                                                                \
}

/* log over an array: x = 2^k m, sqrt(1/2) <= m < sqrt(2), log(m) as in fdlibm's e_log.c */
#define VM_LOG_BODY(NAME, ATTR) \
static ATTR void NAME(const double *x, double *y, int n)                                                    \
{                                                                                                           \
    static const double Lg1 = 6.666666666666735130e-01, Lg2 = 3.999999999940941908e-01,                     \
                        Lg3 = 2.857142874366239149e-01, Lg4 = 2.222219843214978396e-01,                     \
                        Lg5 = 1.818357216161805012e-01, Lg6 = 1.531383769920937332e-01,                     \
                        Lg7 = 1.479819860511658591e-01;                                                     \
    const uint64_t one = 0x3ff0000000000000u, sqrt_half = 0x3fe6a09e667f3bcdu, magic = 0x4330000000000000u; \
    const uint64_t min_bits = vm_bits(DBL_MIN), span = vm_bits(DBL_MAX) - vm_bits(DBL_MIN);                \
    uint64_t outside = 0; /* 1 if the last loop is needed (integer tests: they vectorize) */                 \
    int i;                                                                                                  \
    for (i = 0; i < n; i++) {                                                                               \
        double xi = x[i]; /* x not in [DBL_MIN, DBL_MAX] (NaN included) is left to the last loop */        \
        uint64_t u = vm_bits(x[i]) - min_bits; /* x not in [DBL_MIN, DBL_MAX]: u > span as unsigned */     \
        outside |= ((span - u) | u) >> 63;                                                                  \
        uint64_t b = vm_bits(xi), kb = (b + (one - sqrt_half)) >> 52; /* k + 1023 */                        \
        double m = vm_double(b - (kb << 52) + one);                                                         \
        double k = vm_double(magic | kb) - 4503599627370496.0 - 1023.0;                                     \
        double f = m - 1.0, s = f / (2.0 + f), z = s * s, w = z * z, hfsq = 0.5 * f * f;                    \
        double t1 = w * (Lg2 + w * (Lg4 + w * Lg6)), t2 = z * (Lg1 + w * (Lg3 + w * (Lg5 + w * Lg7)));      \
        y[i] = k * VM_LN2_HI - ((hfsq - (s * (hfsq + (t1 + t2)) + k * VM_LN2_LO)) - f);                     \
    }                                                                                                       \
    for (i = 0; outside && i < n; i++)                                                                      \
        if (!(x[i] >= DBL_MIN && x[i] <= DBL_MAX))                                                          \
            y[i] = log(x[i]);                                                                               \
}

/* expm1(r) for |r| <= 0.01 (truncation below 3e-19 relative): r + r^2 (1/2 + r/6 + ...) to r^7, Estrin's scheme */
static inline double vm_expm1_small(double r)
{
    double r2 = r * r;
    return r + r2 * (((1.0 / 2.0 + r * (1.0 / 6.0)) + r2 * (1.0 / 24.0 + r * (1.0 / 120.0))) +
                     r2 * r2 * (1.0 / 720.0 + r * (1.0 / 5040.0)));
}

/* 1 if |r| > 0.01 or r is NaN (vm_expm1_small does not cover it), as an integer test that vectorizes */
static inline uint64_t vm_expm1_small_outside(double r)
{
    return (vm_bits(0.01) - (vm_bits(r) & ~((uint64_t)1 << 63))) >> 63;
}

/* y[i] = sum over k < nk of w[k] rows[k stride + i], i < n, summed in the order k = 0, 1, ... from 0.0 */
#define VM_ROWS_BODY(NAME, ATTR) \
static ATTR void NAME(const double *w, int nk, const double *rows, int stride, double *y, int n) \
{                                                                                          \
    int i, k;                                                                              \
    for (i = 0; i < n; i++) {                                                              \
        double s = 0.0;                                                                    \
        for (k = 0; k < nk; k++)                                                           \
            s += w[k] * rows[k * stride + i];                                              \
        y[i] = s;                                                                          \
    }                                                                                      \
}

#if defined(__GNUC__) && defined(__x86_64__)
/* SSE2 (every x86_64) and AVX2, chosen at run time. Without FMA contraction (ISO C mode) both
   variants do the same IEEE operations, so they give the same bits. */
VM_EXP_BODY(vec_exp_sse2, , 0.0, exp, -708.0)
VM_EXP_BODY(vec_exp_avx2, __attribute__((target("avx2"))), 0.0, exp, -708.0)
VM_EXP_BODY(vec_expm1_sse2, , 1.0, expm1, -INFINITY)
VM_EXP_BODY(vec_expm1_avx2, __attribute__((target("avx2"))), 1.0, expm1, -INFINITY)
VM_LOG_BODY(vec_log_sse2, )
VM_LOG_BODY(vec_log_avx2, __attribute__((target("avx2"))))
VM_ROWS_BODY(vec_rows_sse2, )
VM_ROWS_BODY(vec_rows_avx2, __attribute__((target("avx2"))))

/* y[i] = exp(x[i]), i < n */
static void vec_exp(const double *x, double *y, int n)
{
    if (__builtin_cpu_supports("avx2"))
        vec_exp_avx2(x, y, n);
    else
        vec_exp_sse2(x, y, n);
}

/* y[i] = exp(x[i]) - 1, i < n */
static void vec_expm1(const double *x, double *y, int n)
{
    if (__builtin_cpu_supports("avx2"))
        vec_expm1_avx2(x, y, n);
    else
        vec_expm1_sse2(x, y, n);
}

/* y[i] = log(x[i]), i < n */
static void vec_log(const double *x, double *y, int n)
{
    if (__builtin_cpu_supports("avx2"))
        vec_log_avx2(x, y, n);
    else
        vec_log_sse2(x, y, n);
}

/* y[i] = sum over k < nk of w[k] rows[k stride + i], i < n (a weighted sum of nk rows of a matrix) */
static void vec_rows(const double *w, int nk, const double *rows, int stride, double *y, int n)
{
    if (__builtin_cpu_supports("avx2"))
        vec_rows_avx2(w, nk, rows, stride, y, n);
    else
        vec_rows_sse2(w, nk, rows, stride, y, n);
}
#else
VM_EXP_BODY(vec_exp, , 0.0, exp, -708.0)
VM_EXP_BODY(vec_expm1, , 1.0, expm1, -INFINITY)
VM_LOG_BODY(vec_log, )
VM_ROWS_BODY(vec_rows, )
#endif

#endif
