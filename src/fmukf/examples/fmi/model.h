/*
 * The interface between one plant model and the generic FMI wrappers.
 *
 * A plant is a file model.c that includes this header and implements the
 * functions below. Every Real variable of the plant lives in one array r[],
 * indexed by its value reference (r[VR_time] is the simulation time). The
 * value references, sizes, start values and capability switches come from
 * plant_config.h, which the builder generates from the plant's plant.toml.
 *
 * Required:
 *   model_evaluate(r)          derivatives, outputs and dependent locals from
 *                              time, states, inputs, parameters and discrete
 *                              variables.
 * Required when PROVIDES_DIRECTIONAL_DERIVATIVE:
 *   model_partials(r, J)       exact partial derivatives; J is row-major with
 *                              N_STATES + N_OUTPUTS rows (derivatives in state
 *                              order, then outputs) and N_STATES + N_INPUTS
 *                              columns (states, then inputs).
 * Optional when PROVIDES_DIRECTIONAL_DERIVATIVE and PARTIALS_BY_COLUMN:
 *   model_partials_column(r, col, Jcol)  column col of those partials (Jcol has
 *                              N_STATES + N_OUTPUTS entries); a directional
 *                              derivative with a unit seed then costs one column.
 * Event indicators are ordinary calculated variables (EVENT_INDICATOR_VRS)
 * that model_evaluate computes; an event occurs when one changes between
 * > 0 and <= 0.
 * Required when HAS_EVENT_UPDATE:
 *   model_event_update(r, ev)  called at the end of initialization and at each
 *                              event (state event, time event or step event);
 *                              updates discrete variables and states in place
 *                              and reports what it changed and the next time
 *                              event.
 * Required when NEEDS_COMPLETED_STEP (the FMU declares that the importer must
 * call CompletedIntegratorStep after every integrator step):
 *   model_completed_step(r, st) called after each accepted integrator step,
 *                              with time and states at the step's end (Model
 *                              Exchange: from CompletedIntegratorStep;
 *                              Co-Simulation: after each internal step); may
 *                              update discrete variables, and asks for an
 *                              event iteration at that time (a step event)
 *                              with st->enter_event_mode or for the end of
 *                              the simulation with st->terminate.
 * Required when READS_RESOURCES:
 *   model_read_resources(folder, start, msg, cap)  called at instantiation with the
 *                              FMU's resource folder as a path (FMI 2: decoded from the
 *                              file URI fmuResourceLocation; FMI 3: resourcePath as
 *                              given); may change the start values start[] (r after
 *                              instantiate and reset); returns 0, else writes why into
 *                              msg (cap bytes) and instantiation fails with it logged.
 * Required when HAS_FAULT_HOOK (test doubles of FMUs that crash):
 *   model_fault_hook(where)    called on entry of instantiation ("instantiate"),
 *                              get FMU state ("get_fmu_state") and get
 *                              derivatives ("get_derivatives"); may crash.
 */
#ifndef FMUKF_MODEL_H
#define FMUKF_MODEL_H

/* What each Real variable is (REAL_KIND[vr] in plant_config.h). */
#define KIND_INDEPENDENT 0   /* time */
#define KIND_STATE 1         /* continuous state (possibly also an output) */
#define KIND_DERIVATIVE 2    /* derivative of a continuous state */
#define KIND_INPUT 3
#define KIND_OUTPUT 4        /* calculated output that is not a state */
#define KIND_PARAMETER 5
#define KIND_DISCRETE 6      /* discrete-time variable changed only at events */
#define KIND_LOCAL 7         /* calculated local variable */
#define KIND_FIXED_PARAMETER 8   /* parameter with variability="fixed" */

#include "plant_config.h"

typedef struct {
    int states_changed;      /* continuous states were re-initialized */
    int next_time_defined;   /* a time event is pending at next_time */
    double next_time;
    int terminate;           /* the model asks the simulation to stop */
} ModelEvent;

typedef struct {
    int enter_event_mode;    /* a step event: run the event update now */
    int terminate;           /* the model asks the simulation to stop */
} ModelStep;

/* Tolerance with which event conditions test a crossed threshold: the
 * integrator stops just past a crossing, but at most this close before it. */
#define MODEL_EVENT_TOL 1e-10

void model_evaluate(double *r);

#if PROVIDES_DIRECTIONAL_DERIVATIVE
void model_partials(const double *r, double *J);
#if PARTIALS_BY_COLUMN
void model_partials_column(const double *r, int col, double *Jcol);
#endif
#endif

#if HAS_EVENT_UPDATE
void model_event_update(double *r, ModelEvent *ev);
#endif

#if NEEDS_COMPLETED_STEP
void model_completed_step(double *r, ModelStep *st);
#endif

#if READS_RESOURCES
#include <stddef.h>
int model_read_resources(const char *folder, double *start, char *msg, size_t cap);
#endif

#if HAS_FAULT_HOOK
void model_fault_hook(const char *where);
#define FAULT_HOOK(where) model_fault_hook(where)
#else
#define FAULT_HOOK(where) ((void)0)
#endif

#endif
