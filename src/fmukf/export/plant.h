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
 * FMI 2 only; get_dd and enter_event NULL where the binary lacks them) */
typedef struct {
    void *instantiate, *free_instance, *terminate, *reset, *set_time, *set_states, *get_der,
         *set_real, *get_real, *set_integer, *setup_experiment, *enter_init, *exit_init,
         *discrete, *enter_continuous, *get_dd, *enter_event;
} est_plant_fns;

typedef struct {
    int fmi3;                 /* the plant's FMI version is 3 (else 2) */
    void *lib, *instance;
    int live;                 /* the plant entered initialization (may be terminated) */
    fmi2CallbackFunctions cb; /* an FMI 2 plant's callbacks (must outlive it) */
    est_plant_fns fn;
} est_plant;

/* The binary resources/plant/<plant_binary> under root loaded, its functions resolved, the
 * plant instantiated as `name`, its messages to lg (which must outlive the plant). */
int est_plant_open(est_plant *p, const est_config *cfg, est_logger *lg, const char *root,
                   const char *name);
/* The core m on the plant: its functions, the spec's variables, tableau, bounds and
 * parameters; the error record and the parameters' accounts allocated. */
int est_plant_bind(const est_plant *p, const est_config *cfg, est_logger *lg, fe_model *m);
/* what est_plant_bind allocated, and the core's scratch, freed */
void est_plant_unbind(fe_model *m);
/* the spec's overrides of the plant's parameters set */
int est_plant_set_parameters(est_plant *p, const est_config *cfg);
/* into initialization at `start` */
int est_plant_enter_init(est_plant *p, double start);
/* out of initialization, the events at the start iterated, into continuous-time mode */
int est_plant_exit_init(est_plant *p, est_logger *lg);
int est_plant_reset(est_plant *p);
/* terminated (where initialized), freed, and the binary unloaded */
void est_plant_close(est_plant *p);

#endif
