/* One CSV row of doubles as Python writes it: each value as repr() writes a float (the shortest decimal that
 * reads back to the same double, from Ryu's d2d in vendor/ryu, laid out as repr lays it out: fixed notation
 * for a decimal point position in (-4, 16], else d.ddde+XX), or, in an integer column, as "%d" writes a
 * float (truncated toward zero). Loaded by cosim/loop/results.py; Python's own formatting stands in where
 * this library cannot be built. */
#include "ryu/d2s.c"

#include <math.h>
#include <stdint.h>
#include <string.h>

/* digits of v (at most 17) into out, most significant first; returns their count */
static int put_digits(uint64_t v, char *out) {
    char tmp[20];
    int n = 0;
    do {
        tmp[n++] = (char) ('0' + v % 10);
        v /= 10;
    } while (v);
    for (int i = 0; i < n; i++) out[i] = tmp[n - 1 - i];
    return n;
}

/* repr(f) of a finite, nonzero double f */
static int put_repr(double f, char *out) {
    const uint64_t bits = double_to_bits(f);
    const bool sign = (bits >> 63) != 0;
    const uint64_t mantissa = bits & ((1ull << DOUBLE_MANTISSA_BITS) - 1);
    const uint32_t exponent = (uint32_t) ((bits >> DOUBLE_MANTISSA_BITS) & ((1u << DOUBLE_EXPONENT_BITS) - 1));
    floating_decimal_64 v;
    if (d2d_small_int(mantissa, exponent, &v)) {
        while (v.mantissa % 10 == 0) {
            v.mantissa /= 10;
            ++v.exponent;
        }
    } else {
        v = d2d(mantissa, exponent);
    }
    char digits[20];
    const int n = put_digits(v.mantissa, digits);
    const int point = n + v.exponent; /* the value is 0.d1d2...dn x 10^point */
    int len = 0;
    if (sign) out[len++] = '-';
    if (point > -4 && point <= 16) {
        if (point <= 0) {
            out[len++] = '0';
            out[len++] = '.';
            for (int i = 0; i < -point; i++) out[len++] = '0';
            memcpy(out + len, digits, (size_t) n);
            len += n;
        } else if (point >= n) {
            memcpy(out + len, digits, (size_t) n);
            len += n;
            for (int i = n; i < point; i++) out[len++] = '0';
            out[len++] = '.';
            out[len++] = '0';
        } else {
            memcpy(out + len, digits, (size_t) point);
            len += point;
            out[len++] = '.';
            memcpy(out + len, digits + point, (size_t) (n - point));
            len += n - point;
        }
        return len;
    }
    out[len++] = digits[0];
    if (n > 1) {
        out[len++] = '.';
        memcpy(out + len, digits + 1, (size_t) (n - 1));
        len += n - 1;
    }
    int e = point - 1;
    out[len++] = 'e';
    out[len++] = e < 0 ? '-' : '+';
    if (e < 0) e = -e;
    if (e < 10) out[len++] = '0';
    len += put_digits((uint64_t) e, out + len);
    return len;
}

/* The row values[0 .. n-1] (integer[i] != 0: an integer column) as text ending in a newline, into out (at
 * least 32 bytes per value). Returns its length, or -1 for a value it leaves to Python: an integer column's
 * value that is not finite or not below 2^63 in magnitude. */
int rcci_format_row(const double *values, const unsigned char *integer, int n, char *out) {
    int len = 0;
    for (int i = 0; i < n; i++) {
        const double f = values[i];
        if (i) out[len++] = ',';
        if (integer[i]) {
            if (!(f > -9.2e18 && f < 9.2e18)) return -1;
            long long k = (long long) f;
            if (k < 0) {
                out[len++] = '-';
                len += put_digits((uint64_t) -k, out + len);
            } else {
                len += put_digits((uint64_t) k, out + len);
            }
        } else if (f != f) {
            memcpy(out + len, "nan", 3);
            len += 3;
        } else if (f == 0.0) {
            if (signbit(f)) out[len++] = '-';
            memcpy(out + len, "0.0", 3);
            len += 3;
        } else if (f > 1.7976931348623157e308 || f < -1.7976931348623157e308) {
            if (f < 0) out[len++] = '-';
            memcpy(out + len, "inf", 3);
            len += 3;
        } else {
            len += put_repr(f, out + len);
        }
    }
    out[len++] = '\n';
    return len;
}
