/*
 * First-order lag x' = -a x + k u, y = x, whose gain k comes from the file gain.txt in
 * the FMU's resources folder (as Modelica tools' FMUs read their tables): read at
 * instantiate from the folder the host names; instantiate fails, naming the file, when it
 * cannot be read, so a plant that runs has found its resources.
 */
#include <errno.h>
#include <stdio.h>
#include <string.h>

#include "model.h"

int model_read_resources(const char *folder, double *start, char *msg, size_t cap) {
    char path[4200];
    double k;
    FILE *f;
    snprintf(path, sizeof path, "%s/gain.txt", folder);
    f = fopen(path, "r");
    if (!f) {
        snprintf(msg, cap, "cannot open the gain table %s: %s", path, strerror(errno));
        return 1;
    }
    if (fscanf(f, "%lf", &k) != 1) {
        snprintf(msg, cap, "the gain table %s does not start with a number", path);
        fclose(f);
        return 1;
    }
    fclose(f);
    start[VR_k] = k;
    return 0;
}

void model_evaluate(double *r) {
    r[VR_der_x] = -r[VR_a] * r[VR_x] + r[VR_k] * r[VR_u];
    r[VR_y] = r[VR_x];
}

void model_partials(const double *r, double *J) {
    /* rows: der(x), y; columns: x, u */
    J[0] = -r[VR_a];
    J[1] = r[VR_k];
    J[2] = 1.0;
    J[3] = 0.0;
}
