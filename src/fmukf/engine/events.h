/* The event protocol of a plant with events (events.c; fe_model.events != 0). */
#ifndef FMUKF_ENGINE_EVENTS_H
#define FMUKF_ENGINE_EVENTS_H

#include "engine.h"

/* A member made ready at (t, x), as FmuMEModel._prepare_member: the reference FMU state
 * restored, the inputs set, event mode, the event iteration, continuous-time mode; xe (nx)
 * the states after it, *t_next the next time event (INFINITY: none). FE_EVENT where the
 * FMU asks to terminate or the iteration does not settle. */
int fe_prepare_member(fe_model *m, double t, const double *x, double *xe, double *t_next,
                      int member);
/* X (N x nx) from t0 to t1 in place, each member alone (scratch as fe_rk_propagate's);
 * FE_EVENT where any member meets an event inside [t0, t1]. */
int fe_events_propagate(fe_model *m, double *X, int N, double t0, double t1, double *K,
                        double *Xi, double *acc);
/* Y[i] = h(X[i], u, t) for N rows, each member made ready at (t, X[i]) first. */
int fe_events_outputs(fe_model *m, double t, const double *X, int N, double *Y);

#endif
