/*
 * Minimal non-Python FMI 2.0 co-simulation host (tests/test_c_host.py).
 *
 * Loads an extracted FMU's binary with dlopen, instantiates it with the
 * resource location URI, sets Real parameters, initializes, then for each
 * line "SOI FQ" on stdin sets the inputs, steps one cycle and prints
 * "<cycle> <CA50> <IMEP>" with 17 significant digits (exact doubles).
 *
 * usage: fmu_host BINARY.so RESOURCE_URI GUID VR_SOI VR_FQ VR_CA50 VR_IMEP PERIOD [VR=VALUE ...]
 *
 * A pythonfmu FMU's binary is not linked to libpython: run this host with
 * LD_PRELOAD=libpython3.x.so (and PYTHONHOME/PYTHONPATH so that the
 * embedded interpreter finds its standard library and numpy), see
 * docs/other-tools.md. Exit code 0 on success, 2 on a usage or load error,
 * 3 on a failing FMI call.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"
#include "host_logger.h"


static void *symbol(void *lib, const char *name)
{
    void *f = dlsym(lib, name);
    if (f == NULL) {
        fprintf(stderr, "fmu_host: %s not found: %s\n", name, dlerror());
        exit(2);
    }
    return f;
}

#define CHECK(call)                                                              \
    do {                                                                         \
        fmi2Status s_ = (call);                                                  \
        if (s_ > fmi2Warning) {                                                  \
            fprintf(stderr, "fmu_host: %s returned status %d\n", #call, (int)s_); \
            fflush(stdout);                                                      \
            _exit(3);                                                            \
        }                                                                        \
    } while (0)

int main(int argc, char **argv)
{
    if (argc < 9) {
        fprintf(stderr, "usage: %s BINARY.so RESOURCE_URI GUID VR_SOI VR_FQ VR_CA50 VR_IMEP PERIOD [VR=VALUE ...]\n",
                argv[0]);
        return 2;
    }
    const char *binary = argv[1], *resources = argv[2], *guid = argv[3];
    fmi2ValueReference vr_in[2] = {(fmi2ValueReference)atol(argv[4]), (fmi2ValueReference)atol(argv[5])};
    fmi2ValueReference vr_out[2] = {(fmi2ValueReference)atol(argv[6]), (fmi2ValueReference)atol(argv[7])};
    double period = atof(argv[8]);

    void *lib = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "fmu_host: dlopen(%s) failed: %s\n", binary, dlerror());
        return 2;
    }
    fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)symbol(lib, "fmi2Instantiate");
    fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)symbol(lib, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter = (fmi2EnterInitializationModeTYPE *)symbol(lib, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *leave = (fmi2ExitInitializationModeTYPE *)symbol(lib, "fmi2ExitInitializationMode");
    fmi2SetRealTYPE *set_real = (fmi2SetRealTYPE *)symbol(lib, "fmi2SetReal");
    fmi2GetRealTYPE *get_real = (fmi2GetRealTYPE *)symbol(lib, "fmi2GetReal");
    fmi2DoStepTYPE *do_step = (fmi2DoStepTYPE *)symbol(lib, "fmi2DoStep");
    fmi2TerminateTYPE *terminate = (fmi2TerminateTYPE *)symbol(lib, "fmi2Terminate");
    fmi2FreeInstanceTYPE *free_instance = (fmi2FreeInstanceTYPE *)symbol(lib, "fmi2FreeInstance");

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("c_host", fmi2CoSimulation, guid, resources, &callbacks, fmi2False, fmi2True);
    if (c == NULL) {
        fprintf(stderr, "fmu_host: fmi2Instantiate failed\n");
        fflush(stdout);
        _exit(3);
    }
    CHECK(setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(enter(c));
    for (int i = 9; i < argc; i++) {  /* Real parameters VR=VALUE */
        const char *eq = strchr(argv[i], '=');
        if (eq == NULL) {
            fprintf(stderr, "fmu_host: parameter %s is not VR=VALUE\n", argv[i]);
            return 2;
        }
        fmi2ValueReference vr = (fmi2ValueReference)atol(argv[i]);
        fmi2Real value = atof(eq + 1);
        CHECK(set_real(c, &vr, 1, &value));
    }
    CHECK(leave(c));

    double soi, fq;
    int k = 0;
    while (scanf("%lf %lf", &soi, &fq) == 2) {
        fmi2Real in[2] = {soi, fq}, out[2];
        CHECK(set_real(c, vr_in, 2, in));
        CHECK(do_step(c, k * period, period, fmi2True));  /* t_k = k * h, never accumulated */
        CHECK(get_real(c, vr_out, 2, out));
        k++;
        printf("%d %.17g %.17g\n", k, out[0], out[1]);
    }
    CHECK(terminate(c));
    free_instance(c);
    fflush(stdout);
    fflush(stderr);
    /* pythonfmu 0.7's exit-time finalizer (run from the library destructor) reads freed memory;
       leave without running it, as our Python hosts do (cosim.fmi.fmu_io.exit_process). */
    _exit(0);
}
