/*
 * The nested plant FMU: its binary loaded from resources/plant/ with dlopen, the functions
 * the estimator calls resolved once into a table (FMI 2 or FMI 3, as filter.cfg says), the
 * plant instantiated in Model Exchange and driven through initialization, reset and free,
 * and the compiled core bound to it (est_plant_bind). A plant with events or discrete state
 * (filter.cfg's events) gets the core's event protocol: its reference FMU state is taken
 * after initialization (est_plant_exit_init), every batch member starts from it and the
 * core advances it along the mean (fe_follow); the estimator's FMU state carries a copy
 * (est_plant_copy_state, serialized by the plant's own functions).
 */
#define _GNU_SOURCE
#include "plant.h"
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

#include "location.h"

static int plant_bad(int status) { return status > EST_WARNING; }

/* the plant's FMU-state calls, whose C signatures FMI 2 and FMI 3 spell alike */
typedef int (*get_state_t)(void *, void **);
typedef int (*set_state_t)(void *, void *);
typedef int (*state_size_t)(void *, void *, size_t *);
typedef int (*serialize_t)(void *, void *, unsigned char *, size_t);
typedef int (*deserialize_t)(void *, const unsigned char *, size_t, void **);

/* the name of a plant function by its FMI 2 or FMI 3 spelling */
#define PLANT_NAME(p, name2, name3) ((p)->fmi3 ? (name3) : (name2))

/* The plant function of the plant's FMI version (NULL: none by that name, or none in it). */
static void *lookup(const est_plant *p, const char *name2, const char *name3) {
    const char *name = PLANT_NAME(p, name2, name3);
    return name ? dlsym(p->lib, name) : NULL;
}

/* Every function the estimator calls, into the table; 1 after a message naming the first
 * the binary lacks. The directional derivatives and the event mode are resolved where the
 * binary has them (est_plant_bind says where they are needed). */
static int resolve(est_plant *p, est_logger *lg) {
    est_plant_fns *f = &p->fn;
    const struct { void **slot; const char *name2, *name3; } need[] = {
        {&f->instantiate, "fmi2Instantiate", "fmi3InstantiateModelExchange"},
        {&f->free_instance, "fmi2FreeInstance", "fmi3FreeInstance"},
        {&f->terminate, "fmi2Terminate", "fmi3Terminate"},
        {&f->reset, "fmi2Reset", "fmi3Reset"},
        {&f->set_time, "fmi2SetTime", "fmi3SetTime"},
        {&f->set_states, "fmi2SetContinuousStates", "fmi3SetContinuousStates"},
        {&f->get_der, "fmi2GetDerivatives", "fmi3GetContinuousStateDerivatives"},
        {&f->set_real, "fmi2SetReal", "fmi3SetFloat64"},
        {&f->get_real, "fmi2GetReal", "fmi3GetFloat64"},
        {&f->set_integer, "fmi2SetInteger", "fmi3SetInt32"},
        {&f->setup_experiment, "fmi2SetupExperiment", NULL},
        {&f->enter_init, "fmi2EnterInitializationMode", "fmi3EnterInitializationMode"},
        {&f->exit_init, "fmi2ExitInitializationMode", "fmi3ExitInitializationMode"},
        {&f->discrete, "fmi2NewDiscreteStates", "fmi3UpdateDiscreteStates"},
        {&f->enter_continuous, "fmi2EnterContinuousTimeMode", "fmi3EnterContinuousTimeMode"},
    };
    size_t i;
    for (i = 0; i < sizeof need / sizeof *need; i++) {
        const char *name = p->fmi3 ? need[i].name3 : need[i].name2;
        if (!name) continue;
        if (!(*need[i].slot = dlsym(p->lib, name))) {
            est_log(lg, EST_ERROR, "the plant binary lacks %s", name);
            return 1;
        }
    }
    f->get_dd = lookup(p, "fmi2GetDirectionalDerivative", "fmi3GetDirectionalDerivative");
    f->enter_event = lookup(p, "fmi2EnterEventMode", "fmi3EnterEventMode");
    f->get_z = lookup(p, "fmi2GetEventIndicators", "fmi3GetEventIndicators");
    f->completed = lookup(p, "fmi2CompletedIntegratorStep", "fmi3CompletedIntegratorStep");
    f->get_states = lookup(p, "fmi2GetContinuousStates", "fmi3GetContinuousStates");
    f->get_fmu_state = lookup(p, "fmi2GetFMUstate", "fmi3GetFMUState");
    f->set_fmu_state = lookup(p, "fmi2SetFMUstate", "fmi3SetFMUState");
    f->free_fmu_state = lookup(p, "fmi2FreeFMUstate", "fmi3FreeFMUState");
    f->state_size = lookup(p, "fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize");
    f->serialize = lookup(p, "fmi2SerializeFMUstate", "fmi3SerializeFMUState");
    f->deserialize = lookup(p, "fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState");
    return 0;
}

int est_plant_open(est_plant *p, const est_config *cfg, est_logger *lg, const char *root,
                   const char *name) {
    char path[4400];
    p->fmi3 = cfg->plant_fmi == 3;
    p->events = cfg->events;
    p->serializable = cfg->plant_serialize;
    snprintf(path, sizeof path, "%s/plant/%s", root, cfg->plant_binary);
#if defined(RTLD_DEEPBIND) && !defined(__SANITIZE_ADDRESS__)   /* ASan refuses DEEPBIND */
    p->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_DEEPBIND);
#else
    p->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
#endif
    if (!p->lib) {
        est_log(lg, EST_ERROR, "cannot load the plant binary %s: %s", path, dlerror());
        return 1;
    }
    if (resolve(p, lg)) return 1;
    if (p->fmi3) {
        snprintf(path, sizeof path, "%s/plant/resources/", root);
        p->instance = ((fmi3InstantiateModelExchangeTYPE *)p->fn.instantiate)(
            name, cfg->plant_guid, path, fmi3False, lg->logging, lg, est_plant_logger3);
    } else {
        char uri[4096];
        p->cb.logger = est_plant_logger2;
        p->cb.allocateMemory = calloc;
        p->cb.freeMemory = free;
        p->cb.componentEnvironment = lg;
        snprintf(path, sizeof path, "%s/plant/resources", root);
        if (est_file_uri(path, uri, sizeof uri)) {
            est_log(lg, EST_ERROR, "instantiate: the plant's resource folder needs a file URI "
                    "longer than the %zu bytes it can be given: %s", sizeof uri - 1, path);
            return 1;
        }
        p->instance = ((fmi2InstantiateTYPE *)p->fn.instantiate)(
            name, fmi2ModelExchange, cfg->plant_guid, uri, &p->cb, fmi2False, lg->logging);
    }
    if (!p->instance) {
        est_log(lg, EST_ERROR, "the plant's %s returned NULL",
                p->fmi3 ? "fmi3InstantiateModelExchange" : "fmi2Instantiate");
        return 1;
    }
    return 0;
}

/* The event protocol's functions and buffers into m (engine.h, fe_model.events): 0, else 1
 * after a message naming the first function the plant binary lacks. */
static int bind_events(est_plant *p, const est_config *cfg, est_logger *lg, fe_model *m) {
    const int nx = cfg->nx - cfg->np;
    const struct { void *fn; int needed; const char *name2, *name3, *why; } need[] = {
        {p->fn.get_z, cfg->nz > 0, "fmi2GetEventIndicators", "fmi3GetEventIndicators",
         "its event indicators"},
        {p->fn.completed, cfg->needs_completed, "fmi2CompletedIntegratorStep",
         "fmi3CompletedIntegratorStep", "the CompletedIntegratorStep it needs"},
        {p->fn.get_states, 1, "fmi2GetContinuousStates", "fmi3GetContinuousStates",
         "the states after an event"},
        {p->fn.get_fmu_state, 1, "fmi2GetFMUstate", "fmi3GetFMUState", "its reference state"},
        {p->fn.set_fmu_state, 1, "fmi2SetFMUstate", "fmi3SetFMUState", "its reference state"},
        {p->fn.free_fmu_state, 1, "fmi2FreeFMUstate", "fmi3FreeFMUState",
         "its reference state"},
        {p->fn.enter_event, 1, "fmi2EnterEventMode", "fmi3EnterEventMode", "its event mode"},
    };
    size_t i;
    for (i = 0; i < sizeof need / sizeof *need; i++)
        if (need[i].needed && !need[i].fn) {
            est_log(lg, EST_ERROR, "the plant binary lacks %s, which %s needs",
                    PLANT_NAME(p, need[i].name2, need[i].name3), need[i].why);
            return 1;
        }
    m->events = 1;
    m->nz = cfg->nz;
    m->needs_completed = cfg->needs_completed;
    m->follow = cfg->follow;
    m->get_z = cfg->nz > 0 ? p->fn.get_z : NULL;
    m->completed = cfg->needs_completed ? p->fn.completed : NULL;
    m->get_states = p->fn.get_states;
    m->set_fmu_state = p->fn.set_fmu_state;
    m->get_fmu_state = p->fn.get_fmu_state;
    m->snapshot = &p->reference;
    m->enter_event = p->fn.enter_event;
    m->discrete = p->fn.discrete;
    m->enter_continuous = p->fn.enter_continuous;
    m->max_events = cfg->max_events;
    m->last_event_times = NULL;   /* not kept */
    m->u_keep = calloc((size_t)cfg->nu + 1, sizeof(double));
    m->z_work = calloc(5 * (size_t)cfg->nz + 4 * (size_t)nx + 1, sizeof(double));
    if (!m->u_keep || !m->z_work) {
        est_log(lg, EST_ERROR, "instantiate: out of memory");
        return 1;
    }
    return 0;
}

int est_plant_bind(est_plant *p, const est_config *cfg, est_logger *lg, fe_model *m) {
    m->fmi3 = p->fmi3;
    m->nx = cfg->nx - cfg->np; m->nu = cfg->nu; m->ny = cfg->ny;
    m->instance = p->instance;
    m->set_time = p->fn.set_time;
    m->set_states = p->fn.set_states;
    m->get_der = p->fn.get_der;
    m->set_real = p->fn.set_real;
    m->get_real = p->fn.get_real;
    m->get_dd = (cfg->jac_route == 0 || cfg->out_route == 0) ? p->fn.get_dd : NULL;
    if ((cfg->jac_route == 0 || cfg->out_route == 0) && !m->get_dd) {
        est_log(lg, EST_ERROR, "the plant binary lacks its GetDirectionalDerivative");
        return 1;
    }
    m->u_vr = cfg->u_vr; m->y_vr = cfg->y_vr; m->x_vr = cfg->x_vr; m->dx_vr = cfg->dx_vr;
    m->stages = cfg->stages;
    m->A = cfg->A; m->b = cfg->b; m->c = cfg->c; m->step = cfg->step;
    m->lower = cfg->lower; m->upper = cfg->upper; m->has_bounds = cfg->has_bounds;
    m->nominals = cfg->nominals;
    m->err_state = calloc((size_t)cfg->nx + 1, sizeof(double));
    if (!m->err_state) { est_log(lg, EST_ERROR, "instantiate: out of memory"); return 1; }
    if (cfg->np) {   /* estimated parameters, written in event mode (parameters.c) */
        m->np = cfg->np;
        m->p_vr = cfg->p_vr;
        m->p_kind = (const int *)cfg->p_kind;
        m->p_min = cfg->p_min;
        m->p_max = cfg->p_max;
        m->p_force = calloc((size_t)cfg->np, sizeof(double));
        m->p_lo = calloc((size_t)cfg->np, sizeof(double));
        m->p_hi = calloc((size_t)cfg->np, sizeof(double));
        if (!m->p_force || !m->p_lo || !m->p_hi) {
            est_log(lg, EST_ERROR, "instantiate: out of memory");
            return 1;
        }
        m->enter_event = p->fn.enter_event;
        m->discrete = p->fn.discrete;
        m->enter_continuous = p->fn.enter_continuous;
        if (!m->enter_event || !m->discrete || !m->enter_continuous) {
            est_log(lg, EST_ERROR, "the plant binary lacks its event-mode functions, "
                    "which writing the estimated parameters needs");
            return 1;
        }
    }
    return cfg->events ? bind_events(p, cfg, lg, m) : 0;
}

void est_plant_unbind(fe_model *m) {
    fe_release(m);
    free(m->err_state);
    free(m->p_force);
    free(m->p_lo);
    free(m->p_hi);
    free(m->u_keep);
    free(m->z_work);
}

int est_plant_set_parameters(est_plant *p, const est_config *cfg) {
    int i;
    if (p->fmi3) {
        fmi3SetFloat64TYPE *sr = p->fn.set_real;
        fmi3SetInt32TYPE *si = p->fn.set_integer;
        if (cfg->npr && plant_bad(sr(p->instance, cfg->pr_vr, (size_t)cfg->npr, cfg->pr_val,
                                     (size_t)cfg->npr))) return 1;
        for (i = 0; i < cfg->npi; i++) {
            fmi3Int32 v = (fmi3Int32)cfg->pi_val[i];
            if (plant_bad(si(p->instance, cfg->pi_vr + i, 1, &v, 1))) return 1;
        }
    } else {
        fmi2SetRealTYPE *sr = p->fn.set_real;
        fmi2SetIntegerTYPE *si = p->fn.set_integer;
        if (cfg->npr && plant_bad(sr(p->instance, cfg->pr_vr, (size_t)cfg->npr, cfg->pr_val)))
            return 1;
        for (i = 0; i < cfg->npi; i++) {
            fmi2Integer v = (fmi2Integer)cfg->pi_val[i];
            if (plant_bad(si(p->instance, cfg->pi_vr + i, 1, &v))) return 1;
        }
    }
    return 0;
}

int est_plant_enter_init(est_plant *p, double start) {
    p->live = 1;
    if (p->fmi3) {
        fmi3EnterInitializationModeTYPE *f = p->fn.enter_init;
        return plant_bad(f(p->instance, fmi3False, 0.0, start, fmi3False, 0.0));
    } else {
        fmi2SetupExperimentTYPE *setup = p->fn.setup_experiment;
        fmi2EnterInitializationModeTYPE *f = p->fn.enter_init;
        return plant_bad(setup(p->instance, fmi2False, 0.0, start, fmi2False, 0.0))
            || plant_bad(f(p->instance));
    }
}

/* The plant's state after initialization (the events at the start iterated, in
 * continuous-time mode) as the reference state of the event protocol. */
static int take_reference(est_plant *p, est_logger *lg) {
    int s;
    if (!p->events) return 0;
    s = ((get_state_t)p->fn.get_fmu_state)(p->instance, &p->reference);
    if (!plant_bad(s)) return 0;
    est_log(lg, EST_ERROR, "the plant's %s after its initialization returned status %d: the "
            "reference state its events need is not there",
            PLANT_NAME(p, "fmi2GetFMUstate", "fmi3GetFMUState"), s);
    return 1;
}

static int events_unsettled(est_logger *lg, const char *what) {
    est_log(lg, EST_ERROR, "the plant's event iteration at initialization %s", what);
    return 1;
}

int est_plant_exit_init(est_plant *p, est_logger *lg) {
    int k;
    if (p->fmi3) {
        fmi3ExitInitializationModeTYPE *f = p->fn.exit_init;
        fmi3UpdateDiscreteStatesTYPE *uds = p->fn.discrete;
        fmi3EnterContinuousTimeModeTYPE *ect = p->fn.enter_continuous;
        fmi3Boolean again = fmi3True, terminate, nominals, values, next_defined;
        fmi3Float64 next;
        if (plant_bad(f(p->instance))) return 1;
        for (k = 0; k < 1000 && again; k++) {
            if (plant_bad(uds(p->instance, &again, &terminate, &nominals, &values, &next_defined,
                              &next))) return 1;
            if (terminate) return events_unsettled(lg, "asked to terminate");
        }
        if (again) return events_unsettled(lg, "iterated 1000 times");
        return plant_bad(ect(p->instance)) || take_reference(p, lg);
    } else {
        fmi2ExitInitializationModeTYPE *f = p->fn.exit_init;
        fmi2NewDiscreteStatesTYPE *nds = p->fn.discrete;
        fmi2EnterContinuousTimeModeTYPE *ect = p->fn.enter_continuous;
        fmi2EventInfo info;
        if (plant_bad(f(p->instance))) return 1;
        info.newDiscreteStatesNeeded = fmi2True;
        for (k = 0; k < 1000 && info.newDiscreteStatesNeeded; k++) {
            if (plant_bad(nds(p->instance, &info))) return 1;
            if (info.terminateSimulation) return events_unsettled(lg, "asked to terminate");
        }
        if (info.newDiscreteStatesNeeded) return events_unsettled(lg, "iterated 1000 times");
        return plant_bad(ect(p->instance)) || take_reference(p, lg);
    }
}

int est_plant_reset(est_plant *p) {
    est_plant_free_state(p, &p->reference);
    const int s = p->fmi3 ? ((fmi3ResetTYPE *)p->fn.reset)(p->instance)
                          : ((fmi2ResetTYPE *)p->fn.reset)(p->instance);
    if (plant_bad(s)) return 1;
    p->live = 0;
    return 0;
}

void est_plant_close(est_plant *p) {
    if (p->instance) {
        est_plant_free_state(p, &p->reference);
        /* terminated where it was initialized: FMI allows it only then */
        if (p->live && p->fmi3) ((fmi3TerminateTYPE *)p->fn.terminate)(p->instance);
        else if (p->live) ((fmi2TerminateTYPE *)p->fn.terminate)(p->instance);
        if (p->fmi3) ((fmi3FreeInstanceTYPE *)p->fn.free_instance)(p->instance);
        else ((fmi2FreeInstanceTYPE *)p->fn.free_instance)(p->instance);
        p->instance = NULL;
    }
    if (p->lib) dlclose(p->lib);
    p->lib = NULL;
}

/* ---- the plant's FMU states ---------------------------------------------------------- */

static int state_call_failed(est_plant *p, est_logger *lg, const char *name2,
                             const char *name3, int s, const char *call) {
    est_log(lg, EST_ERROR, "%s: the plant's %s returned status %d", call,
            PLANT_NAME(p, name2, name3), s);
    return 1;
}

int est_plant_copy_state(est_plant *p, est_logger *lg, void *state, void **copy,
                         const char *call) {
    int s = ((set_state_t)p->fn.set_fmu_state)(p->instance, state);
    if (plant_bad(s))
        return state_call_failed(p, lg, "fmi2SetFMUstate", "fmi3SetFMUState", s, call);
    s = ((get_state_t)p->fn.get_fmu_state)(p->instance, copy);
    if (plant_bad(s))
        return state_call_failed(p, lg, "fmi2GetFMUstate", "fmi3GetFMUState", s, call);
    return 0;
}

void est_plant_free_state(est_plant *p, void **state) {
    if (*state && p->instance && p->fn.free_fmu_state)
        ((get_state_t)p->fn.free_fmu_state)(p->instance, state);
    *state = NULL;
}

/* 1 after a message when the plant cannot serialize its states: it does not declare
 * canSerializeFMUstate, or its binary lacks the function `fn` */
static int no_serialization(est_plant *p, est_logger *lg, const void *fn, const char *name2,
                            const char *name3, const char *call) {
    if (!p->serializable) {
        est_log(lg, EST_ERROR, "%s: the estimator's FMU state holds the reference FMU state of "
                "its plant, which has events or discrete state, and the plant does not declare "
                "%s=\"true\": the state can be got and set, not serialized (a plant that can "
                "serialize its FMU state would make it serializable)", call,
                PLANT_NAME(p, "canSerializeFMUstate", "canSerializeFMUState"));
        return 1;
    }
    if (!fn) {
        est_log(lg, EST_ERROR, "%s: the plant binary lacks %s, which serializing its reference "
                "FMU state needs", call, PLANT_NAME(p, name2, name3));
        return 1;
    }
    return 0;
}

int est_plant_state_size(est_plant *p, est_logger *lg, void *state, size_t *size,
                         const char *call) {
    int s;
    if (no_serialization(p, lg, p->fn.state_size, "fmi2SerializedFMUstateSize",
                         "fmi3SerializedFMUStateSize", call)) return 1;
    s = ((state_size_t)p->fn.state_size)(p->instance, state, size);
    if (plant_bad(s))
        return state_call_failed(p, lg, "fmi2SerializedFMUstateSize",
                                 "fmi3SerializedFMUStateSize", s, call);
    return 0;
}

int est_plant_serialize(est_plant *p, est_logger *lg, void *state, unsigned char *data,
                        size_t size, const char *call) {
    int s;
    if (no_serialization(p, lg, p->fn.serialize, "fmi2SerializeFMUstate",
                         "fmi3SerializeFMUState", call)) return 1;
    s = ((serialize_t)p->fn.serialize)(p->instance, state, data, size);
    if (plant_bad(s))
        return state_call_failed(p, lg, "fmi2SerializeFMUstate", "fmi3SerializeFMUState", s,
                                 call);
    return 0;
}

int est_plant_deserialize(est_plant *p, est_logger *lg, const unsigned char *data, size_t size,
                          void **state, const char *call) {
    int s;
    if (no_serialization(p, lg, p->fn.deserialize, "fmi2DeSerializeFMUstate",
                         "fmi3DeserializeFMUState", call)) return 1;
    *state = NULL;
    s = ((deserialize_t)p->fn.deserialize)(p->instance, data, size, state);
    if (plant_bad(s))
        return state_call_failed(p, lg, "fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState",
                                 s, call);
    return 0;
}
