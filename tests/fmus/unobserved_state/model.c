/*
 * Forced oscillator with a decoupled state:
 *   x' = v,  v' = -omega^2 x - 2 zeta omega v + u,  z' = -z,  y = x.
 * No output depends on z, so the data cannot tell its process noise: the plant of
 * the tuning test for an unidentifiable entry (tests/test_tuning.py).
 */
#include "model.h"

void model_evaluate(double *r) {
    const double w = r[VR_omega];
    r[VR_der_x] = r[VR_v];
    r[VR_der_v] = -w * w * r[VR_x] - 2.0 * r[VR_zeta] * w * r[VR_v] + r[VR_u];
    r[VR_der_z] = -r[VR_z];
    r[VR_y] = r[VR_x];
}

void model_partials(const double *r, double *J) {
    /* rows: der(x), der(v), der(z), y; columns: x, v, z, u */
    const double w = r[VR_omega];
    J[0 * 4 + 1] = 1.0;
    J[1 * 4 + 0] = -w * w;
    J[1 * 4 + 1] = -2.0 * r[VR_zeta] * w;
    J[1 * 4 + 3] = 1.0;
    J[2 * 4 + 2] = -1.0;
    J[3 * 4 + 0] = 1.0;
}
