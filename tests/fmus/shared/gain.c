/*
 * First-order lag with an input gain and an output offset:
 *   x' = -a x + b u,  y = x + c.
 * The plant of two test FMUs for parameter estimation that differ only in
 * the variability of b: gain_tunable (tunable, set in event mode) and
 * gain_fixed (fixed, set only before initialization: estimating it takes a
 * re-initialized instance per value); gain_bounded declares a min on a, min and
 * max on b and a max on c (the bounds of a spec's estimated parameters).
 */
#include "model.h"

void model_evaluate(double *r) {
    r[VR_der_x] = -r[VR_a] * r[VR_x] + r[VR_b] * r[VR_u];
    r[VR_y] = r[VR_x] + r[VR_c];
}

void model_partials(const double *r, double *J) {
    /* rows: der(x), y; columns: x, u */
    J[0] = -r[VR_a];
    J[1] = r[VR_b];
    J[2] = 1.0;
    J[3] = 0.0;
}
