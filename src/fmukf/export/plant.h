/* The nested plant FMU: loaded, its functions in a table, instantiated and driven
 * (plant.c). The calls return 0, else 1 (logged where a message says why). */
#ifndef FMUKF_EXPORT_PLANT_H
#define FMUKF_EXPORT_PLANT_H

#include "config.h"
#include "engine.h"
#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"
#include "messages.h"

/* the plant functions the estimator calls, of the plant's FMI version (setup_experiment:
 * FMI 2 only; get_dd, enter_event and those of the event protocol and the FMU state NULL
 * where the binary lacks them: est_plant_bind says where they are needed) */
typedef struct {
    void *instantiate, *free_instance, *terminate, *reset, *set_time, *set_states, *get_der,
         *set_real, *get_real, *set_integer, *setup_experiment, *enter_init, *exit_init,
         *discrete, *enter_continuous, *get_dd, *enter_event;
    /* the event protocol (engine.h, fe_model.events) */
    void *get_z, *completed, *get_states;
    /* the FMU state: the reference state of a plant with events, and its serialization */
    void *get_fmu_state, *set_fmu_state, *free_fmu_state, *state_size, *serialize,
         *deserialize;
} est_plant_fns;

typedef struct {
    int fmi3;                 /* the plant's FMI version is 3 (else 2) */
    void *lib, *instance;
    int live;                 /* the plant entered initialization (may be terminated) */
    fmi2CallbackFunctions cb; /* an FMI 2 plant's callbacks (must outlive it) */
    est_plant_fns fn;
    /* events != 0 (filter.cfg): the plant has events or discrete state, and the core starts
     * every member from the reference FMU state `reference` (NULL until the plant is
     * initialized), taken after the plant's initialization and advanced along the mean
     * each sample (fe_follow); serializable: the plant declares canSerializeFMUstate */
    int events, serializable;
    void *reference;
} est_plant;

/* The binary resources/plant/<plant_binary> under root loaded, its functions resolved, the
 * plant instantiated as `name`, its messages to lg (which must outlive the plant). */
int est_plant_open(est_plant *p, const est_config *cfg, est_logger *lg, const char *root,
                   const char *name);
/* The core m on the plant: its functions, the spec's variables, tableau, bounds and
 * parameters; the error record and the parameters' accounts allocated. */
int est_plant_bind(est_plant *p, const est_config *cfg, est_logger *lg, fe_model *m);
/* what est_plant_bind allocated, and the core's scratch, freed */
void est_plant_unbind(fe_model *m);
/* the spec's overrides of the plant's parameters set */
int est_plant_set_parameters(est_plant *p, const est_config *cfg);
/* into initialization at `start` */
int est_plant_enter_init(est_plant *p, double start);
/* out of initialization, the events at the start iterated, into continuous-time mode;
 * with events, the reference FMU state taken there */
int est_plant_exit_init(est_plant *p, est_logger *lg);
/* the reference state freed, the plant reset */
int est_plant_reset(est_plant *p);
/* terminated (where initialized), the reference state and the instance freed, and the
 * binary unloaded */
void est_plant_close(est_plant *p);

/* ---- the plant's FMU states (fmu_state.c carries them in the estimator's own); each
 * returns 0, else 1 after a message naming the plant's call and `call` ---- */
/* *copy (a new one where *copy is NULL) = a copy of the plant's FMU state `state`, made by
 * setting it and getting it back: the plant's instance is left at `state` */
int est_plant_copy_state(est_plant *p, est_logger *lg, void *state, void **copy,
                         const char *call);
void est_plant_free_state(est_plant *p, void **state);
/* the bytes of the plant's serialized `state` (*size), the bytes themselves, and a new
 * plant state from them (the plant declares canSerializeFMUstate) */
int est_plant_state_size(est_plant *p, est_logger *lg, void *state, size_t *size,
                         const char *call);
int est_plant_serialize(est_plant *p, est_logger *lg, void *state, unsigned char *data,
                        size_t size, const char *call);
int est_plant_deserialize(est_plant *p, est_logger *lg, const unsigned char *data, size_t size,
                          void **state, const char *call);

#endif
