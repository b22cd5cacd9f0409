/* A minimal FMI 2.0 co-simulation master in C, for experiments/bench_fmu.py --c-master: the host
   an HIL rig or a co-simulation tool would be (no Python of its own; pythonfmu's wrapper starts
   the embedded Python). Loads the FMU's shared library, instantiates it, then drives it at a fixed
   communication step with the input values of a text file (one a line) and times every step:
   setReal of the input + doStep + getReal of the output, as thread CPU, process CPU and wall
   time, and doStep alone (thread CPU). One line per step to the output file:
   "thread_ns process_ns wall_ns do_step_thread_ns output", after a first line
   "instantiate_s output_at_t0".

   Build: cc -O2 -I <fmpy>/c-code -o fmu_c_master fmu_c_master.c -ldl
   Usage: fmu_c_master LIBRARY RESOURCE_URI GUID VR_IN VR_OUT STEP SIGNAL_FILE OUT_FILE

   The instance is not freed: pythonfmu's teardown is not what is timed, and it has been seen
   to corrupt the heap there (NTNU-IHB/PythonFMU#228). */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <unistd.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s] ", name);
    vfprintf(stderr, message, args);
    fprintf(stderr, "\n");
    va_end(args);
}

static long long ns(clockid_t clock) {
    struct timespec t;
    clock_gettime(clock, &t);
    return t.tv_sec * 1000000000LL + t.tv_nsec;
}

#define LOAD(name)                                                      \
    name##TYPE *name = (name##TYPE *)dlsym(library, #name);             \
    if (name == NULL) {                                                 \
        fprintf(stderr, "%s: no %s\n", argv[1], #name);                 \
        return 1;                                                       \
    }

int main(int argc, char **argv) {
    if (argc != 9) {
        fprintf(stderr, "usage: %s LIBRARY RESOURCE_URI GUID VR_IN VR_OUT STEP SIGNAL OUT\n",
                argv[0]);
        return 2;
    }
    void *library = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (library == NULL) {
        fprintf(stderr, "%s\n", dlerror());
        return 1;
    }
    LOAD(fmi2Instantiate)
    LOAD(fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode)
    LOAD(fmi2SetReal)
    LOAD(fmi2GetReal)
    LOAD(fmi2DoStep)
    fmi2ValueReference in = (fmi2ValueReference)atoi(argv[4]);
    fmi2ValueReference out = (fmi2ValueReference)atoi(argv[5]);
    double step = atof(argv[6]);
    FILE *signal = fopen(argv[7], "r");
    FILE *results = fopen(argv[8], "w");
    if (signal == NULL || results == NULL) {
        fprintf(stderr, "cannot open %s or %s\n", argv[7], argv[8]);
        return 1;
    }
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    long long start = ns(CLOCK_MONOTONIC);
    fmi2Component c = fmi2Instantiate("acc0", fmi2CoSimulation, argv[3], argv[2], &callbacks,
                                      fmi2False, fmi2False);
    if (c == NULL) {
        fprintf(stderr, "fmi2Instantiate failed\n");
        return 1;
    }
    fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    fmi2EnterInitializationMode(c);
    fmi2ExitInitializationMode(c);
    double y;
    fmi2GetReal(c, &out, 1, &y);
    fprintf(results, "%.6f %.17g\n", (ns(CLOCK_MONOTONIC) - start) / 1e9, y);
    double u;
    for (long k = 0; fscanf(signal, "%lf", &u) == 1; k++) {
        long long wall = ns(CLOCK_MONOTONIC), thread = ns(CLOCK_THREAD_CPUTIME_ID);
        long long process = ns(CLOCK_PROCESS_CPUTIME_ID);
        fmi2SetReal(c, &in, 1, &u);
        long long do_step = ns(CLOCK_THREAD_CPUTIME_ID);
        if (fmi2DoStep(c, k * step, step, fmi2True) != fmi2OK) {
            fprintf(stderr, "fmi2DoStep failed at step %ld\n", k);
            return 1;
        }
        do_step = ns(CLOCK_THREAD_CPUTIME_ID) - do_step;
        fmi2GetReal(c, &out, 1, &y);
        process = ns(CLOCK_PROCESS_CPUTIME_ID) - process;
        thread = ns(CLOCK_THREAD_CPUTIME_ID) - thread;
        wall = ns(CLOCK_MONOTONIC) - wall;
        fprintf(results, "%lld %lld %lld %lld %.17g\n", thread, process, wall, do_step, y);
    }
    fclose(results);
    /* Leave without running the embedded Python's teardown (static destructors, Py_Finalize):
       it is not what is timed, and without freeInstance it crashed here (SIGSEGV, SIGABRT). */
    _exit(0);
}
