/*
 * A plain C importer of the exported estimator FMU, as a real-time target would hold it:
 * dlopen the binary, instantiate in Co-Simulation (FMI 2 or FMI 3), then per row set the
 * inputs, doStep and read every output. Rows come from a file of doubles (time, inputs...),
 * the outputs go to a file of doubles.
 *
 * usage: host <2|3> <binary> <resources> <guid> <n inputs> <n outputs> <dt> <rows in> <out>
 *             [<guid of the second instance>, default <guid>]
 * (resources: a file URI for FMI 2, a folder path ending in '/' for FMI 3)
 *
 * Exit codes: 0 done; 2 usage, binary or function missing; 3 an instantiate failed; 4 the
 * initialization or first step of the second instance; 5 a file; 6 to 10 a set, doStep,
 * get, FMU state or terminate call of the first instance. Every path frees what it made.
 *
 * After row 10 the FMU state makes a round trip (get, serialize, free, deserialize, set,
 * free), which must leave the outputs as they are; a second instance lives alongside the
 * first from instantiate to the end, initialized and stepped once (instances are
 * independent).
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                    fmi2String category, fmi2String message, ...) {
    va_list ap;
    (void)env;
    va_start(ap, message);
    fprintf(stderr, "%s [%s, %d]: ", name, category, (int)status);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                    fmi3String message) {
    (void)env;
    fprintf(stderr, "[%s, %d]: %s\n", category, (int)status, message);
}

#define FN(name) name##TYPE *name = (name##TYPE *)dlsym(lib, #name); \
    if (!name) { fprintf(stderr, "no %s\n", #name); return 2; }
/* on failure: exit code `code` through the clean-up at `done` */
#define FAIL_IF(failed, code) do { if (failed) { rc = (code); goto done; } } while (0)

static int run2(void *lib, const char *resources, const char *guid, const char *guid2, int nin,
                int nout, double dt, FILE *fin, FILE *fout) {
    fmi2CallbackFunctions cb = {logger2, calloc, free, NULL, NULL};
    fmi2ValueReference vin[64], vout[256];
    double row[65], out[256];
    int i, rc = 0;
    fmi2Component c = NULL, other = NULL;
    fmi2FMUstate s = NULL, back = NULL;
    char *bytes = NULL;
    long k = 0;
    FN(fmi2Instantiate) FN(fmi2SetupExperiment) FN(fmi2EnterInitializationMode)
    FN(fmi2ExitInitializationMode) FN(fmi2SetReal) FN(fmi2GetReal) FN(fmi2DoStep)
    FN(fmi2Terminate) FN(fmi2FreeInstance) FN(fmi2GetFMUstate) FN(fmi2SetFMUstate)
    FN(fmi2FreeFMUstate) FN(fmi2SerializedFMUstateSize) FN(fmi2SerializeFMUstate)
    FN(fmi2DeSerializeFMUstate)
    c = fmi2Instantiate("host", fmi2CoSimulation, guid, resources, &cb, fmi2False, fmi2False);
    other = fmi2Instantiate("other", fmi2CoSimulation, guid2, resources, &cb, fmi2False,
                            fmi2False);
    FAIL_IF(!c || !other, 3);
    FAIL_IF(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK
            || fmi2EnterInitializationMode(c) != fmi2OK || fmi2ExitInitializationMode(c) != fmi2OK
            || fmi2SetupExperiment(other, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK
            || fmi2EnterInitializationMode(other) != fmi2OK
            || fmi2ExitInitializationMode(other) != fmi2OK
            || fmi2DoStep(other, 0.0, dt, fmi2True) != fmi2OK, 4);
    for (i = 0; i < nin; i++) vin[i] = (fmi2ValueReference)i;
    for (i = 0; i < nout; i++) vout[i] = (fmi2ValueReference)(nin + i);
    while (fread(row, sizeof(double), (size_t)nin + 1, fin) == (size_t)nin + 1) {
        FAIL_IF(fmi2SetReal(c, vin, (size_t)nin, row + 1) != fmi2OK, 6);
        FAIL_IF(fmi2DoStep(c, row[0], dt, fmi2True) != fmi2OK, 7);
        if (++k == 10) {   /* the FMU state's round trip */
            size_t size;
            FAIL_IF(fmi2GetFMUstate(c, &s) != fmi2OK
                    || fmi2SerializedFMUstateSize(c, s, &size) != fmi2OK
                    || !(bytes = malloc(size)), 9);
            FAIL_IF(fmi2SerializeFMUstate(c, s, bytes, size) != fmi2OK
                    || fmi2FreeFMUstate(c, &s) != fmi2OK
                    || fmi2DeSerializeFMUstate(c, bytes, size, &back) != fmi2OK
                    || fmi2SetFMUstate(c, back) != fmi2OK || fmi2FreeFMUstate(c, &back) != fmi2OK,
                    9);
            free(bytes);
            bytes = NULL;
        }
        FAIL_IF(fmi2GetReal(c, vout, (size_t)nout, out) != fmi2OK, 8);
        fwrite(out, sizeof(double), (size_t)nout, fout);
    }
    FAIL_IF(fmi2Terminate(c) != fmi2OK || fmi2Terminate(other) != fmi2OK, 10);
done:   /* every path: what was made is freed (after a failure without fmi2Terminate) */
    free(bytes);
    if (s) fmi2FreeFMUstate(c, &s);
    if (back) fmi2FreeFMUstate(c, &back);
    if (c) fmi2FreeInstance(c);
    if (other) fmi2FreeInstance(other);
    return rc;
}

static int run3(void *lib, const char *resources, const char *guid, const char *guid2, int nin,
                int nout, double dt, FILE *fin, FILE *fout) {
    fmi3ValueReference vin[64], vout[256];
    double row[65], out[256], last;
    fmi3Boolean event, terminate, early;
    fmi3Instance c = NULL, other = NULL;
    fmi3FMUState s = NULL, back = NULL;
    fmi3Byte *bytes = NULL;
    long k = 0;
    int i, rc = 0;
    FN(fmi3InstantiateCoSimulation) FN(fmi3EnterInitializationMode)
    FN(fmi3ExitInitializationMode) FN(fmi3SetFloat64) FN(fmi3GetFloat64) FN(fmi3DoStep)
    FN(fmi3Terminate) FN(fmi3FreeInstance) FN(fmi3GetFMUState) FN(fmi3SetFMUState)
    FN(fmi3FreeFMUState) FN(fmi3SerializedFMUStateSize) FN(fmi3SerializeFMUState)
    FN(fmi3DeserializeFMUState)
    c = fmi3InstantiateCoSimulation("host", guid, resources, fmi3False, fmi3False, fmi3False,
                                    fmi3False, NULL, 0, NULL, logger3, NULL);
    other = fmi3InstantiateCoSimulation("other", guid2, resources, fmi3False, fmi3False,
                                        fmi3False, fmi3False, NULL, 0, NULL, logger3, NULL);
    FAIL_IF(!c || !other, 3);
    FAIL_IF(fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0) != fmi3OK
            || fmi3ExitInitializationMode(c) != fmi3OK
            || fmi3EnterInitializationMode(other, fmi3False, 0.0, 0.0, fmi3False, 0.0) != fmi3OK
            || fmi3ExitInitializationMode(other) != fmi3OK
            || fmi3DoStep(other, 0.0, dt, fmi3True, &event, &terminate, &early, &last) != fmi3OK,
            4);
    for (i = 0; i < nin; i++) vin[i] = (fmi3ValueReference)i;
    for (i = 0; i < nout; i++) vout[i] = (fmi3ValueReference)(nin + i);
    while (fread(row, sizeof(double), (size_t)nin + 1, fin) == (size_t)nin + 1) {
        FAIL_IF(fmi3SetFloat64(c, vin, (size_t)nin, row + 1, (size_t)nin) != fmi3OK, 6);
        FAIL_IF(fmi3DoStep(c, row[0], dt, fmi3True, &event, &terminate, &early, &last) != fmi3OK
                || last != row[0] + dt, 7);
        if (++k == 10) {   /* the FMU state's round trip */
            size_t size;
            FAIL_IF(fmi3GetFMUState(c, &s) != fmi3OK
                    || fmi3SerializedFMUStateSize(c, s, &size) != fmi3OK
                    || !(bytes = malloc(size)), 9);
            FAIL_IF(fmi3SerializeFMUState(c, s, bytes, size) != fmi3OK
                    || fmi3FreeFMUState(c, &s) != fmi3OK
                    || fmi3DeserializeFMUState(c, bytes, size, &back) != fmi3OK
                    || fmi3SetFMUState(c, back) != fmi3OK || fmi3FreeFMUState(c, &back) != fmi3OK,
                    9);
            free(bytes);
            bytes = NULL;
        }
        FAIL_IF(fmi3GetFloat64(c, vout, (size_t)nout, out, (size_t)nout) != fmi3OK, 8);
        fwrite(out, sizeof(double), (size_t)nout, fout);
    }
    FAIL_IF(fmi3Terminate(c) != fmi3OK || fmi3Terminate(other) != fmi3OK, 10);
done:   /* every path: what was made is freed (after a failure without fmi3Terminate) */
    free(bytes);
    if (s) fmi3FreeFMUState(c, &s);
    if (back) fmi3FreeFMUState(c, &back);
    if (c) fmi3FreeInstance(c);
    if (other) fmi3FreeInstance(other);
    return rc;
}

int main(int argc, char **argv) {
    int nin, nout, rc;
    void *lib;
    FILE *fin = NULL, *fout = NULL;
    if (argc != 10 && argc != 11) { fprintf(stderr, "usage: see host.c\n"); return 2; }
    nin = atoi(argv[5]);
    nout = atoi(argv[6]);
    if (nin < 0 || nin > 64 || nout < 1 || nout > 256) {
        fprintf(stderr, "<n inputs> must be 0 to 64 and <n outputs> 1 to 256, got %s and %s\n",
                argv[5], argv[6]);
        return 2;
    }
    lib = dlopen(argv[2], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    fin = fopen(argv[8], "rb");
    fout = fopen(argv[9], "wb");
    if (!fin || !fout) rc = 5;
    else
        rc = (atoi(argv[1]) == 3 ? run3 : run2)(lib, argv[3], argv[4], argc == 11 ? argv[10]
                                               : argv[4], nin, nout, atof(argv[7]), fin, fout);
    if (fin) fclose(fin);
    if (fout) fclose(fout);
    dlclose(lib);
    return rc;
}
