/*
 * Damped pendulum  phi' = w,  w' = -g_over_L sin(phi) - d w,  shaped like an
 * OpenModelica export: it declares event indicators (10 - phi, 100 + w) that
 * never cross in normal operation, has an event update that changes nothing
 * and needs CompletedIntegratorStep, which never asks for event mode.
 */
#include <math.h>

#include "model.h"

void model_evaluate(double *r) {
    r[VR_der_phi] = r[VR_w];
    r[VR_der_w] = -r[VR_g_over_L] * sin(r[VR_phi]) - r[VR_d] * r[VR_w];
    r[VR_limit_indicator] = 10.0 - r[VR_phi];
    r[VR_speed_indicator] = 100.0 + r[VR_w];
}

void model_partials(const double *r, double *J) {
    /* rows: der(phi), der(w), phi (output); columns: phi, w */
    J[0 * 2 + 1] = 1.0;
    J[1 * 2 + 0] = -r[VR_g_over_L] * cos(r[VR_phi]);
    J[1 * 2 + 1] = -r[VR_d];
    J[2 * 2 + 0] = 1.0;
}

void model_event_update(double *r, ModelEvent *ev) {
    (void)r;
    (void)ev;
}

void model_completed_step(double *r, ModelStep *st) {
    (void)r;
    (void)st;
}
