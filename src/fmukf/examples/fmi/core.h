/*
 * Version-independent FMU instance: the logic shared by fmi2.c and fmi3.c.
 *
 * Status values are those of FMI 2.0 and 3.0 alike
 * (0 OK, 1 Warning, 2 Discard, 3 Error, 4 Fatal).
 */
#ifndef FMUKF_CORE_H
#define FMUKF_CORE_H

#include <stddef.h>
#include "model.h"

#define CORE_OK 0
#define CORE_WARNING 1
#define CORE_DISCARD 2
#define CORE_ERROR 3
#define CORE_FATAL 4

#define N_STATES_ALLOC (N_STATES > 0 ? N_STATES : 1)
#define N_EVENT_INDICATORS_ALLOC (N_EVENT_INDICATORS > 0 ? N_EVENT_INDICATORS : 1)

typedef enum {
    PHASE_INSTANTIATED,
    PHASE_INITIALIZATION,
    PHASE_EVENT,
    PHASE_CONTINUOUS,
    PHASE_STEP,
    PHASE_TERMINATED,
    PHASE_ERROR
} CorePhase;

/* Everything an FMU state snapshot holds. */
typedef struct {
    double r[N_REALS];
    double z_prev[N_EVENT_INDICATORS_ALLOC];
    int next_time_defined;
    double next_time;
    int terminated_by_model;
    int z_stale;
} CoreState;

typedef void (*CoreLogger)(void *env, const char *instance_name, int status,
                           const char *category, const char *message);

typedef struct {
    CoreState s;
    double start[N_REALS];   /* r at instantiate and reset: REAL_START, changed by the model's
                              * model_read_resources where it has one */
    int is_cs;
    CorePhase phase;
    int logging_on;
    int dirty;
    char *name;
    CoreLogger log;
    void *log_env;
} Core;

Core *core_new(int is_cs, const char *name, const char *resources, CoreLogger log, void *log_env,
               int logging_on);
void core_free(Core *c);
void core_log(Core *c, int status, const char *category, const char *fmt, ...);

int core_reset(Core *c);
int core_enter_initialization(Core *c, double start_time);
int core_exit_initialization(Core *c);
int core_enter_event_mode(Core *c);
int core_enter_continuous_mode(Core *c);
int core_terminate(Core *c);

int core_get_real(Core *c, const unsigned int vr[], size_t n, double v[]);
int core_set_real(Core *c, const unsigned int vr[], size_t n, const double v[]);
int core_no_variables(Core *c, const char *type_name, const unsigned int vr[], size_t n);

int core_set_time(Core *c, double t);
int core_set_states(Core *c, const double x[], size_t n);
int core_get_states(Core *c, double x[], size_t n);
int core_get_derivatives(Core *c, double dx[], size_t n);
int core_get_nominals(Core *c, double x[], size_t n);
int core_get_event_indicators(Core *c, double z[], size_t n);
int core_update_discrete(Core *c, int *states_changed, int *terminate,
                         int *next_time_defined, double *next_time);
int core_completed_step(Core *c, int *enter_event_mode, int *terminate);

int core_do_step(Core *c, double t, double h, int *terminate, double *last_time);

int core_directional(Core *c, const unsigned int unknown[], size_t nu,
                     const unsigned int known[], size_t nk,
                     const double seed[], double sens[], int adjoint);

int core_get_fmu_state(Core *c, void **state);
int core_set_fmu_state(Core *c, const void *state);
int core_free_fmu_state(Core *c, void **state);
size_t core_serialized_size(void);
int core_serialize(Core *c, const void *state, unsigned char *buf, size_t size);
int core_deserialize(Core *c, const unsigned char *buf, size_t size, void **state);

#endif
