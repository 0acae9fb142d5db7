/*
 * The damped oscillator of ../directional_wrong (with correct partial derivatives) whose
 * output y (nan_in = 1), derivative der(v) (nan_in = 2), partial derivative d der(v) / d x
 * (nan_in = 3) or d y / d x (nan_in = 4) is NaN while nan_start <= time < nan_stop: a test double
 * for an FMU whose equations fail without an error status.
 */
#include <math.h>

#include "model.h"

static int broken(const double *r, double which) {
    return r[VR_nan_in] == which && r[VR_time] >= r[VR_nan_start] && r[VR_time] < r[VR_nan_stop];
}

void model_evaluate(double *r) {
    const double w = r[VR_omega];
    r[VR_der_x] = r[VR_v];
    r[VR_der_v] = broken(r, 2.0) ? NAN
                                 : -w * w * r[VR_x] - 2.0 * r[VR_zeta] * w * r[VR_v] + r[VR_u];
    r[VR_y] = broken(r, 1.0) ? NAN : r[VR_x];
}

void model_partials(const double *r, double *J) {
    /* rows: der(x), der(v), y; columns: x, v, u */
    const double w = r[VR_omega];
    J[0 * 3 + 1] = 1.0;
    J[1 * 3 + 0] = broken(r, 3.0) ? NAN : -w * w;
    J[1 * 3 + 1] = -2.0 * r[VR_zeta] * w;
    J[1 * 3 + 2] = 1.0;
    J[2 * 3 + 0] = broken(r, 4.0) ? NAN : 1.0;
}
