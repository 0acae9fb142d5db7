/*
 * Two first-order lags whose states are set during initialization
 * (initial = "calculated", no start in the modelDescription):
 *   p' = -a (p - p_set) + b u,   p(t0) = p_set   (about 1e5)
 *   c' = -g (c - c_eq) + d u,    c(t0) = c_eq    (about 1e-3)
 * outputs p_measured = p, c_measured = c.
 */
#include "model.h"

void model_evaluate(double *r) {
    r[VR_der_p] = -r[VR_a] * (r[VR_p] - r[VR_p_set]) + r[VR_b] * r[VR_u];
    r[VR_der_c] = -r[VR_g] * (r[VR_c] - r[VR_c_eq]) + r[VR_d] * r[VR_u];
    r[VR_p_measured] = r[VR_p];
    r[VR_c_measured] = r[VR_c];
}

void model_partials(const double *r, double *J) {
    /* rows: der(p), der(c), p_measured, c_measured; columns: p, c, u */
    J[0 * 3 + 0] = -r[VR_a];
    J[0 * 3 + 2] = r[VR_b];
    J[1 * 3 + 1] = -r[VR_g];
    J[1 * 3 + 2] = r[VR_d];
    J[2 * 3 + 0] = 1.0;
    J[3 * 3 + 1] = 1.0;
}

void model_event_update(double *r, ModelEvent *ev) {
    if (r[VR_initialized] == 0.0) {   /* the end of initialization */
        r[VR_p] = r[VR_p_set];
        r[VR_c] = r[VR_c_eq];
        r[VR_initialized] = 1.0;
        ev->states_changed = 1;
    }
}
