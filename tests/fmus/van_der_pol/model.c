/*
 * Van der Pol oscillator as the Modelica Reference FMUs export it:
 *   x0' = x1,  x1' = mu (1 - x0^2) x1 - x0,
 * with the states x0, x1 themselves the outputs (one variable each, causality output).
 * The plant of the documentation's tutorial (docs/tutorial.md).
 */
#include "model.h"

void model_evaluate(double *r) {
    const double x0 = r[VR_x0], x1 = r[VR_x1];
    r[VR_der_x0] = x1;
    r[VR_der_x1] = r[VR_mu] * (1.0 - x0 * x0) * x1 - x0;
}

void model_partials(const double *r, double *J) {
    /* rows: der(x0), der(x1), x0 (output), x1 (output); columns: x0, x1 */
    const double x0 = r[VR_x0], x1 = r[VR_x1], mu = r[VR_mu];
    J[0 * 2 + 1] = 1.0;
    J[1 * 2 + 0] = -2.0 * mu * x0 * x1 - 1.0;
    J[1 * 2 + 1] = mu * (1.0 - x0 * x0);
    J[2 * 2 + 0] = 1.0;
    J[3 * 2 + 1] = 1.0;
}
