/*
 * A plain C importer of the exported estimator FMU, as a real-time target would hold it:
 * dlopen the binary, instantiate in Co-Simulation, then per row set the inputs, doStep
 * and read every output. Rows come from a file of doubles (time, inputs...), the outputs
 * go to a file of doubles.
 *
 * usage: host <binary> <resource URI> <guid> <n inputs> <n outputs> <dt> <rows in> <out>
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list ap;
    (void)env;
    va_start(ap, message);
    fprintf(stderr, "%s [%s, %d]: ", name, category, (int)status);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

#define FN(name) name##TYPE *name = (name##TYPE *)dlsym(lib, #name); \
    if (!name) { fprintf(stderr, "no %s\n", #name); return 2; }

int main(int argc, char **argv) {
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    int nin, nout, i;
    double dt, row[64], out[256];
    fmi2ValueReference vin[64], vout[256];
    void *lib;
    FILE *fin, *fout;
    fmi2Component c;
    if (argc != 9) { fprintf(stderr, "usage: see host.c\n"); return 2; }
    nin = atoi(argv[4]);
    nout = atoi(argv[5]);
    dt = atof(argv[6]);
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    FN(fmi2Instantiate) FN(fmi2SetupExperiment) FN(fmi2EnterInitializationMode)
    FN(fmi2ExitInitializationMode) FN(fmi2SetReal) FN(fmi2GetReal) FN(fmi2DoStep)
    FN(fmi2Terminate) FN(fmi2FreeInstance)
    c = fmi2Instantiate("host", fmi2CoSimulation, argv[3], argv[2], &cb, fmi2False, fmi2False);
    if (!c) return 3;
    if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK
        || fmi2EnterInitializationMode(c) != fmi2OK || fmi2ExitInitializationMode(c) != fmi2OK)
        return 4;
    for (i = 0; i < nin; i++) vin[i] = (fmi2ValueReference)i;
    for (i = 0; i < nout; i++) vout[i] = (fmi2ValueReference)(nin + i);
    fin = fopen(argv[7], "rb");
    fout = fopen(argv[8], "wb");
    if (!fin || !fout) return 5;
    while (fread(row, sizeof(double), (size_t)nin + 1, fin) == (size_t)nin + 1) {
        if (fmi2SetReal(c, vin, (size_t)nin, row + 1) != fmi2OK) return 6;
        if (fmi2DoStep(c, row[0], dt, fmi2True) != fmi2OK) return 7;
        if (fmi2GetReal(c, vout, (size_t)nout, out) != fmi2OK) return 8;
        fwrite(out, sizeof(double), (size_t)nout, fout);
    }
    fclose(fin);
    fclose(fout);
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    return 0;
}
