/*
 * Stick-slip oscillator: mass m on a spring k with static and kinetic friction.
 *   stuck:   x' = 0, v' = 0 (v = 0), until |F - k x| > F_s (breakaway)
 *   sliding: x' = v, m v' = F - k x - c v - F_k direction,
 *            until v direction <= 0; then the mass sticks if |F - k x| <= F_s,
 *            else it slides on in the direction of F - k x.
 * The mode is hysteretic: near v = 0 with |F - k x| between F_k and F_s the
 * mass may be stuck or sliding, depending on its history. The force F is an
 * input, held between samples, so a breakaway is found by the event update at
 * the start of a sample (state events: only the velocity reversal).
 */
#include <math.h>
#include "model.h"

void model_evaluate(double *r) {
    const double net = r[VR_F] - r[VR_k] * r[VR_x];
    if (r[VR_stuck] != 0.0) {
        r[VR_der_x] = 0.0;
        r[VR_der_v] = 0.0;
        r[VR_mode_indicator] = r[VR_F_s] - fabs(net);
    } else {
        r[VR_der_x] = r[VR_v];
        r[VR_der_v] = (net - r[VR_c] * r[VR_v] - r[VR_F_k] * r[VR_direction]) / r[VR_m];
        r[VR_mode_indicator] = r[VR_m] * r[VR_v] * r[VR_direction];
    }
    r[VR_y] = r[VR_x];
}

void model_partials(const double *r, double *J) {
    /* rows: der(x), der(v), y; columns: x, v, F */
    if (r[VR_stuck] == 0.0) {
        J[0 * 3 + 1] = 1.0;
        J[1 * 3 + 0] = -r[VR_k] / r[VR_m];
        J[1 * 3 + 1] = -r[VR_c] / r[VR_m];
        J[1 * 3 + 2] = 1.0 / r[VR_m];
    }
    J[2 * 3 + 0] = 1.0;
}

void model_event_update(double *r, ModelEvent *ev) {
    const double net = r[VR_F] - r[VR_k] * r[VR_x];
    if (r[VR_stuck] != 0.0) {
        if (fabs(net) > r[VR_F_s]) {                 /* breakaway */
            r[VR_stuck] = 0.0;
            r[VR_direction] = net > 0.0 ? 1.0 : -1.0;
        } else if (r[VR_v] != 0.0) {                 /* held: no velocity */
            r[VR_v] = 0.0;
            ev->states_changed = 1;
        }
    } else if (r[VR_v] * r[VR_direction] <= MODEL_EVENT_TOL) {   /* velocity reversal */
        if (fabs(net) <= r[VR_F_s]) {
            r[VR_stuck] = 1.0;
        } else {
            r[VR_direction] = net > 0.0 ? 1.0 : -1.0;
        }
        r[VR_v] = 0.0;
        ev->states_changed = 1;
    }
}
