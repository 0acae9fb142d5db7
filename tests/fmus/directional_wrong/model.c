/*
 * The damped oscillator of ../shared/oscillator.c with WRONG directional
 * derivatives: d der(v) / d x is given as +omega^2 instead of -omega^2, and
 * d y / d x as 2 instead of 1 (a test double for an FMU whose declared
 * derivatives disagree with its equations).
 */
#include "model.h"

void model_evaluate(double *r) {
    const double w = r[VR_omega];
    r[VR_der_x] = r[VR_v];
    r[VR_der_v] = -w * w * r[VR_x] - 2.0 * r[VR_zeta] * w * r[VR_v] + r[VR_u];
    r[VR_y] = r[VR_x];
}

void model_partials(const double *r, double *J) {
    /* rows: der(x), der(v), y; columns: x, v, u */
    const double w = r[VR_omega];
    J[0 * 3 + 1] = 1.0;
    J[1 * 3 + 0] = w * w;
    J[1 * 3 + 1] = -2.0 * r[VR_zeta] * w;
    J[1 * 3 + 2] = 1.0;
    J[2 * 3 + 0] = 2.0;
}
