/*
 * FMI 2.0 co-simulation host in plain C, for Linux (dlopen) and Windows (LoadLibrary; runs under
 * wine), without Python: loads an FMU's binary, sets Real/Integer parameters, initializes, then for
 * each line of input values on stdin sets the inputs, steps one period and prints
 * "<cycle> <real outputs...> <boolean outputs...> <integer outputs...>" (17 significant digits).
 *
 * usage: native_host BINARY GUID PERIOD VR_IN VR_REAL VR_BOOL VR_INT [r:VR=VALUE | i:VR=VALUE ...]
 *   VR_* are comma-separated value references ("-" for none).
 *   With NATIVE_HOST_TIME=N in the environment, it runs N periods at the first input line instead
 *   and prints "us_per_step <wall> cpu <cpu>": the FMU's cost per doStep with its set and get, in C,
 *   in microseconds of wall-clock and of this process's CPU time.
 * Exit code 0 on success, 2 on a usage or load error, 3 on a failing FMI call.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifdef _WIN32
#include <windows.h>
#define LOAD(path) ((void *)LoadLibraryA(path))
#define SYMBOL(lib, name) ((void *)GetProcAddress((HMODULE)(lib), name))
#else
#include <dlfcn.h>
#define LOAD(path) dlopen(path, RTLD_NOW | RTLD_LOCAL)
#define SYMBOL(lib, name) dlsym(lib, name)
#endif

#include "fmi2Functions.h"
#include "host_logger.h"

#define MAX_VR 32


static void *symbol(void *lib, const char *name)
{
    void *f = SYMBOL(lib, name);
    if (f == NULL) {
        fprintf(stderr, "native_host: %s not found\n", name);
        exit(2);
    }
    return f;
}

static size_t parse_vrs(const char *text, fmi2ValueReference vr[MAX_VR])
{
    size_t n = 0;
    while (text && *text && *text != '-' && n < MAX_VR) {
        char *end;
        vr[n++] = (fmi2ValueReference)strtoul(text, &end, 10);
        text = *end == ',' ? end + 1 : NULL;
    }
    return n;
}

#define CHECK(call)                                                                    \
    do {                                                                               \
        fmi2Status s_ = (call);                                                        \
        if (s_ > fmi2Warning) {                                                        \
            fprintf(stderr, "native_host: %s returned status %d\n", #call, (int)s_);  \
            fflush(stdout);                                                            \
            exit(3);                                                                   \
        }                                                                              \
    } while (0)

/* wall-clock seconds, or (cpu = 1) this process's CPU seconds */
static double now_seconds(int cpu)
{
#ifdef _WIN32
    if (cpu) {
        FILETIME created, exited, kernel, user;
        GetProcessTimes(GetCurrentProcess(), &created, &exited, &kernel, &user);
        return 1e-7 * (double)(((unsigned long long)user.dwHighDateTime << 32) | user.dwLowDateTime);
    } else {
        LARGE_INTEGER f, c;
        QueryPerformanceFrequency(&f);
        QueryPerformanceCounter(&c);
        return (double)c.QuadPart / (double)f.QuadPart;
    }
#else
    struct timespec ts;
    clock_gettime(cpu ? CLOCK_PROCESS_CPUTIME_ID : CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
#endif
}

/* The FMI 2.0 functions the host calls. */
typedef struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *leave;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2GetRealTYPE *get_real;
    fmi2GetBooleanTYPE *get_boolean;
    fmi2GetIntegerTYPE *get_integer;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;
} Fmi2;

static void load(Fmi2 *f, void *lib)
{
    f->instantiate = (fmi2InstantiateTYPE *)symbol(lib, "fmi2Instantiate");
    f->setup = (fmi2SetupExperimentTYPE *)symbol(lib, "fmi2SetupExperiment");
    f->enter = (fmi2EnterInitializationModeTYPE *)symbol(lib, "fmi2EnterInitializationMode");
    f->leave = (fmi2ExitInitializationModeTYPE *)symbol(lib, "fmi2ExitInitializationMode");
    f->set_real = (fmi2SetRealTYPE *)symbol(lib, "fmi2SetReal");
    f->set_integer = (fmi2SetIntegerTYPE *)symbol(lib, "fmi2SetInteger");
    f->get_real = (fmi2GetRealTYPE *)symbol(lib, "fmi2GetReal");
    f->get_boolean = (fmi2GetBooleanTYPE *)symbol(lib, "fmi2GetBoolean");
    f->get_integer = (fmi2GetIntegerTYPE *)symbol(lib, "fmi2GetInteger");
    f->do_step = (fmi2DoStepTYPE *)symbol(lib, "fmi2DoStep");
    f->terminate = (fmi2TerminateTYPE *)symbol(lib, "fmi2Terminate");
    f->free_instance = (fmi2FreeInstanceTYPE *)symbol(lib, "fmi2FreeInstance");
}

/* parameters r:VR=VALUE (Real), i:VR=VALUE (Integer) */
static void set_parameters(const Fmi2 *f, fmi2Component c, int argc, char **argv)
{
    int i;
    for (i = 0; i < argc; i++) {
        const char *eq = strchr(argv[i], '=');
        fmi2ValueReference vr = (fmi2ValueReference)atol(argv[i] + 2);
        if (eq == NULL || (argv[i][0] != 'r' && argv[i][0] != 'i') || argv[i][1] != ':') {
            fprintf(stderr, "native_host: parameter %s is not r:VR=VALUE or i:VR=VALUE\n", argv[i]);
            exit(2);
        }
        if (argv[i][0] == 'r') {
            fmi2Real value = atof(eq + 1);
            CHECK(f->set_real(c, &vr, 1, &value));
        } else {
            fmi2Integer value = atoi(eq + 1);
            CHECK(f->set_integer(c, &vr, 1, &value));
        }
    }
}

typedef struct {
    fmi2ValueReference in[MAX_VR], real[MAX_VR], flag[MAX_VR], integer[MAX_VR];
    size_t n_in, n_real, n_flag, n_integer;
    double period; /* [s] */
} Io;

/* Time n steps at the inputs `in`; prints the cost per step [us], wall clock and CPU time. */
static void time_steps(const Fmi2 *f, fmi2Component c, const Io *io, const double *in, long n)
{
    double real[MAX_VR], t0 = now_seconds(0), cpu0 = now_seconds(1);
    long k;
    for (k = 0; k < n; k++) {
        CHECK(f->set_real(c, io->in, io->n_in, in));
        CHECK(f->do_step(c, (double)k * io->period, io->period, fmi2True));
        CHECK(f->get_real(c, io->real, io->n_real, real));
    }
    printf("us_per_step %.6f cpu %.6f\n", 1e6 * (now_seconds(0) - t0) / (double)n,
           1e6 * (now_seconds(1) - cpu0) / (double)n);
}

/* One step per line of inputs on stdin; prints the outputs after each. */
static void run(const Fmi2 *f, fmi2Component c, const Io *io, const char *timing)
{
    double in[MAX_VR], real[MAX_VR];
    fmi2Boolean flags[MAX_VR];
    fmi2Integer ints[MAX_VR];
    size_t i;
    long k;
    for (k = 0;; k++) {
        int got = 1;
        for (i = 0; i < io->n_in && got; i++)
            got = scanf("%lf", &in[i]) == 1;
        if (!got)
            return;
        if (timing != NULL) {
            time_steps(f, c, io, in, atol(timing));
            return;
        }
        CHECK(f->set_real(c, io->in, io->n_in, in));
        CHECK(f->do_step(c, (double)k * io->period, io->period, fmi2True)); /* t_k = k h, never accumulated */
        CHECK(f->get_real(c, io->real, io->n_real, real));
        CHECK(f->get_boolean(c, io->flag, io->n_flag, flags));
        CHECK(f->get_integer(c, io->integer, io->n_integer, ints));
        printf("%ld", k + 1);
        for (i = 0; i < io->n_real; i++)
            printf(" %.17g", real[i]);
        for (i = 0; i < io->n_flag; i++)
            printf(" %d", (int)flags[i]);
        for (i = 0; i < io->n_integer; i++)
            printf(" %d", (int)ints[i]);
        printf("\n");
    }
}

int main(int argc, char **argv)
{
    Fmi2 f;
    Io io;
    void *lib;
    fmi2Component c;
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    if (argc < 8) {
        fprintf(stderr, "usage: %s BINARY GUID PERIOD VR_IN VR_REAL VR_BOOL VR_INT [r:VR=VALUE | i:VR=VALUE ...]\n",
                argv[0]);
        return 2;
    }
    io.period = atof(argv[3]);
    io.n_in = parse_vrs(argv[4], io.in), io.n_real = parse_vrs(argv[5], io.real);
    io.n_flag = parse_vrs(argv[6], io.flag), io.n_integer = parse_vrs(argv[7], io.integer);
    lib = LOAD(argv[1]);
    if (lib == NULL) {
        fprintf(stderr, "native_host: cannot load %s\n", argv[1]);
        return 2;
    }
    load(&f, lib);
    c = f.instantiate("native_host", fmi2CoSimulation, argv[2], "", &callbacks, fmi2False, fmi2False);
    if (c == NULL) {
        fprintf(stderr, "native_host: fmi2Instantiate failed\n");
        return 3;
    }
    CHECK(f.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(f.enter(c));
    set_parameters(&f, c, argc - 8, argv + 8);
    CHECK(f.leave(c));
    run(&f, c, &io, getenv("NATIVE_HOST_TIME"));
    CHECK(f.terminate(c));
    f.free_instance(c);
    fflush(stdout);
    return 0;
}
