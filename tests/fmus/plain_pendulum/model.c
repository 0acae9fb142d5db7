/*
 * Damped pendulum  phi' = w,  w' = -g_over_L sin(phi) - d w: om_shaped's plant
 * without its event indicators, event update and CompletedIntegratorStep.
 */
#include <math.h>

#include "model.h"

void model_evaluate(double *r) {
    r[VR_der_phi] = r[VR_w];
    r[VR_der_w] = -r[VR_g_over_L] * sin(r[VR_phi]) - r[VR_d] * r[VR_w];
}

void model_partials(const double *r, double *J) {
    /* rows: der(phi), der(w), phi (output); columns: phi, w */
    J[0 * 2 + 1] = 1.0;
    J[1 * 2 + 0] = -r[VR_g_over_L] * cos(r[VR_phi]);
    J[1 * 2 + 1] = -r[VR_d];
    J[2 * 2 + 0] = 1.0;
}
