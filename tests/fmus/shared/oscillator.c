/*
 * Damped oscillator:  x' = v,  v' = -omega^2 x - 2 zeta omega v + u,  y = x.
 * The plant of five test FMUs that differ only in their capabilities (see
 * each one's plant.toml): cs_only_no_state (Co-Simulation without FMU state),
 * directional_error (directional derivatives declared but failing),
 * ignores_states (Co-Simulation that drops states written between doStep
 * calls), no_directional (no directional derivatives) and oscillator (every
 * capability: the 2-state plant of tests/test_tuning_defaults.py).
 */
#include "model.h"

void model_evaluate(double *r) {
    const double w = r[VR_omega];
    r[VR_der_x] = r[VR_v];
    r[VR_der_v] = -w * w * r[VR_x] - 2.0 * r[VR_zeta] * w * r[VR_v] + r[VR_u];
    r[VR_y] = r[VR_x];
}

#if PROVIDES_DIRECTIONAL_DERIVATIVE
void model_partials(const double *r, double *J) {
    /* rows: der(x), der(v), y; columns: x, v, u */
    const double w = r[VR_omega];
    J[0 * 3 + 1] = 1.0;
    J[1 * 3 + 0] = -w * w;
    J[1 * 3 + 1] = -2.0 * r[VR_zeta] * w;
    J[1 * 3 + 2] = 1.0;
    J[2 * 3 + 0] = 1.0;
}
#endif
