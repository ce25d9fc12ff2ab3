/*
 * Prints the PCG64 state numpy.random.default_rng(seed) starts from, then N standard normals as
 * raw 64-bit patterns (hex), from the vendored C port (fmu_plant/native/vendor/numpy_random).
 * usage: numpy_stream SEED N
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "numpy_random.h"

int main(int argc, char **argv)
{
    pcg64_state rng;
    long i, n;
    if (argc != 3) {
        fprintf(stderr, "usage: %s SEED N\n", argv[0]);
        return 2;
    }
    pcg64_seed(&rng, strtoull(argv[1], NULL, 10));
    n = atol(argv[2]);
    printf("%016llx%016llx %016llx%016llx\n", (unsigned long long)rng.state_high, (unsigned long long)rng.state_low,
           (unsigned long long)rng.inc_high, (unsigned long long)rng.inc_low);
    for (i = 0; i < n; i++) {
        double x = random_standard_normal(&rng);
        unsigned long long bits;
        memcpy(&bits, &x, sizeof bits);
        printf("%016llx\n", bits);
    }
    return 0;
}
