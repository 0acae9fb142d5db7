/*
 * Kicked ball: the bouncing ball (h' = v, v' = -g while moving; at h = 0, v := -e v) with
 * a time event at T_kick, between samples: v := v + kick once. Both events at once: the
 * state event's indicator h, the time event announced as the next event time until the
 * kick. The restitution e is tunable, so that it can be estimated.
 */
#include <math.h>

#include "model.h"

void model_evaluate(double *r) {
    const int resting = r[VR_resting] != 0.0;
    r[VR_der_h] = resting ? 0.0 : r[VR_v];
    r[VR_der_v] = resting ? 0.0 : -r[VR_g];
    r[VR_ground_indicator] = resting ? 1.0 : r[VR_h];
}

void model_partials(const double *r, double *J) {
    /* rows: der(h), der(v), h (output); columns: h, v */
    J[0 * 2 + 1] = r[VR_resting] != 0.0 ? 0.0 : 1.0;
    J[2 * 2 + 0] = 1.0;
}

void model_event_update(double *r, ModelEvent *ev) {
    const double T = r[VR_T_kick];
    if (r[VR_kicked] == 0.0 && r[VR_time] >= T - 1e-12 * fmax(1.0, fabs(T))) {
        r[VR_kicked] = 1.0;
        r[VR_v] = r[VR_v] + r[VR_kick];
        r[VR_resting] = 0.0;
        ev->states_changed = 1;
    }
    if (r[VR_resting] == 0.0 && r[VR_h] <= MODEL_EVENT_TOL && r[VR_v] < 0.0) {
        r[VR_v] = -r[VR_e] * r[VR_v];
        if (r[VR_v] < r[VR_v_min]) {
            r[VR_v] = 0.0;
            r[VR_h] = 0.0;
            r[VR_resting] = 1.0;
        }
        ev->states_changed = 1;
    }
    ev->next_time_defined = r[VR_kicked] == 0.0;
    ev->next_time = T;
}
