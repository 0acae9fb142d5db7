/*
 * Van der Pol oscillator with a forcing input:
 *   x0' = x1,  x1' = mu (1 - x0^2) x1 - x0 + u,
 * whose states x0 and x1 are its outputs x0 and x1 too (one variable each, causality
 * output), as in the Modelica Reference FMUs' VanDerPol: the test plant of names that a
 * state and an output share.
 */
#include "model.h"

void model_evaluate(double *r) {
    const double x0 = r[VR_x0], x1 = r[VR_x1];
    r[VR_der_x0] = x1;
    r[VR_der_x1] = r[VR_mu] * (1.0 - x0 * x0) * x1 - x0 + r[VR_u];
}

void model_partials(const double *r, double *J) {
    /* rows: der(x0), der(x1), x0 (output), x1 (output); columns: x0, x1, u */
    const double x0 = r[VR_x0], x1 = r[VR_x1], mu = r[VR_mu];
    J[0 * 3 + 0] = 0.0;
    J[0 * 3 + 1] = 1.0;
    J[0 * 3 + 2] = 0.0;
    J[1 * 3 + 0] = -2.0 * mu * x0 * x1 - 1.0;
    J[1 * 3 + 1] = mu * (1.0 - x0 * x0);
    J[1 * 3 + 2] = 1.0;
    J[2 * 3 + 0] = 1.0;
    J[2 * 3 + 1] = 0.0;
    J[2 * 3 + 2] = 0.0;
    J[3 * 3 + 0] = 0.0;
    J[3 * 3 + 1] = 1.0;
    J[3 * 3 + 2] = 0.0;
}
