/*
 * fmukf's exported estimator, independent of the FMI version it is exported as: the
 * state machine the FMI 2 (cs_fmi2.c) and FMI 3 (cs_fmi3.c) Co-Simulation faces share
 * (estimator.c), over filter.cfg (config.c), the nested plant (plant.c), the messages
 * (messages.c) and the compiled core (fmukf/engine); the FMU state is fmu_state.c's.
 *
 * est_new reads resources/filter.cfg (the spec's numbers, written by fmukf.export with 17
 * significant digits), dlopens the nested plant FMU's binary from resources/plant/,
 * instantiates the plant in Model Exchange (FMI 2 or FMI 3, as filter.cfg says) and binds
 * the compiled core (compiled into this same library) to it. A plant with events or discrete
 * state runs the core's event protocol: its reference FMU state is taken after its
 * initialization, every batch member starts from it, and each sample's predict advances it
 * along the mean (plant.h); the estimator's FMU state carries a copy (fmu_state.h).
 *
 * est_do_step(t, h) runs the filter at each filter sample s_j = t0 + j T in [t, t + h): the
 * sample at t updates with the measurement inputs as set (NaN = not measured); samples
 * inside the step only predict (the host holds one measurement per step). Each predict
 * holds the input of the previous sample, as `fmukf run` does. The outputs are the
 * posterior at the last sample done, and (xp_out, when read) its prediction to t + h.
 *
 * Statuses are FMI's numbers, the same in FMI 2 and 3 (EST_OK ... EST_ERROR, messages.h).
 * Messages go to the wrapper's logger (est_log_fn).
 */
#ifndef FMUKF_EXPORT_ESTIMATOR_H
#define FMUKF_EXPORT_ESTIMATOR_H

#include <stddef.h>

#include "config.h"
#include "engine.h"
#include "messages.h"
#include "plant.h"

typedef struct {
    est_config cfg;           /* filter.cfg */
    est_logger log;           /* the host's logger and the log categories */
    est_plant plant;          /* the nested plant */
    fe_model m;               /* the compiled core on the plant */
    char name[256];           /* the instance's name */
    int initialized;
    /* the spec's x0, Q, Q^(1/2), P0 (or its factor) and R with the parameters the host set */
    double *t_x0, *t_Q, *t_Qs, *t_PL0, *t_R;
    /* the tunable parameters init, Q, P0 (per state), R (per output) and which were set */
    double *par;
    unsigned char *par_set;
    /* filter state: the last sample (row 0) and the next (row 1) */
    double t0, tbuf[2], *U, *Y, *mean, *PL, t_comm;
    double *means, *covs, *outs, *innov, *S, nis[2], loglik[2];
    int dof[2];
    unsigned char *gated;
    int *gate_run;          /* ny: the gate's recovery rule (fe_gate_follow) */
    unsigned char *gate_off;
    long j;            /* samples done */
    double *u_in, *y_in;   /* the exported FMU's inputs as set */
    double *x_out, *sd_out, *y_out, *sdy_out, nis_out, upd_out;
    double *xp_out;    /* the one-step prediction to the end of the last communication step */
    int xp_stale;      /* xp_out is not yet predicted for the last doStep (est_get does it) */
    double *H, *Xfd, *Yfd, *hfd, *seed;   /* scratch of the output sd */
    double *xp_mean, *xp_PL, *xp_F;       /* scratch of the prediction */
} Est;

/* A new estimator from the resource location `resources` (resources_uri: a URI, FMI 2;
 * else a path, FMI 3) for the host's instantiation token; NULL after a message. */
Est *est_new(const char *name, const char *token, const char *resources, int resources_uri,
             int logging, est_log_fn *log, void *log_env);
void est_free(Est *e);
/* back to the state after est_new */
int est_reset(Est *e);
/* the parameters the host set (par, par_set) into the filter's x0, Q, P0, R; 1 after a
 * message naming a bad one */
int est_apply_parameters(Est *e);
/* the outputs of the initial estimate (x0 and P0 as applied): h(x0), sd from P0 */
int est_publish_initial(Est *e);
/* the plant's parameter overrides set, the plant initialized at `start` (its
 * initialization does not depend on the estimator's parameters) */
int est_enter_init(Est *e, double start);
/* the parameters the host set applied, the plant initialized, the filter at its start */
int est_exit_init(Est *e);
/* every filter sample in [t, t + h); `call` names the host's call in messages */
int est_do_step(Est *e, double t, double h, const char *call);
/* the variables at the value references vr: get, or set (inputs, and parameters before
 * the end of initialization) */
int est_get(Est *e, const unsigned vr[], size_t n, double v[]);
int est_set(Est *e, const unsigned vr[], size_t n, const double v[]);

#endif
