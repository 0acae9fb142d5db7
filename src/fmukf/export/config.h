/* resources/filter.cfg: the spec's numbers, read and checked (config.c). */
#ifndef FMUKF_EXPORT_CONFIG_H
#define FMUKF_EXPORT_CONFIG_H

#include "messages.h"

#define EST_MAX_KEYS 128

typedef struct {
    int nx, nu, ny, kind, sqrt_form, joseph, jac_route, out_route, joint, has_gate;
    int gate_limit;   /* the gate's recovery rule: rejections in a row of one output */
    double period, *A, *b, *c, step, *Q, *Qs, *R, *Wm, *Wc, gamma, *lower, *upper, *nominals;
    double *x0, *PL0, *gate, *u0;
    unsigned *u_vr, *y_vr, *x_vr, *dx_vr, *pr_vr, *pi_vr;
    double *pr_val, *pi_val;
    int npr, npi, has_bounds, stages, par_init, par_Q, par_P0, par_R, plant_fmi;
    double *P0d;              /* diagonal of P0 */
    /* the event protocol (engine.h, fe_model.events): the plant has events or discrete
     * state, its nz event indicators, its CompletedIntegratorStep need, the reference state
     * followed along the mean, the events one member's propagation may hold; the plant
     * declares canSerializeFMUstate */
    int events, nz, needs_completed, follow, max_events, plant_serialize;
    /* estimated parameters: the last np of the nx filter states, each an unconstrained
     * zeta with theta = g(zeta) (fe_model's p_kind); the spec's physical init, P0, Q */
    int np;
    unsigned *p_vr, *p_kind;
    double *p_min, *p_max, *p_init, *p_P0, *p_Q;
    char plant_id[512], plant_guid[512], plant_binary[1024], token[512];
    char got_key[EST_MAX_KEYS][64];   /* the keys read (as long as est_read_config's) */
    int got_n[EST_MAX_KEYS], n_got;   /* numbers each held, and how many keys */
    char bad_key[64];         /* the first key holding a count or reference out of range */
} est_config;

/* The items of the file at path into cfg (zeroed before), the log categories into lg:
 * 0, else 1 after a message (an item given twice, too many items, out of memory). */
int est_read_config(est_config *cfg, est_logger *lg, const char *path);
/* 0 when every item the filter needs is there, in range and long enough, else 1 after a
 * message naming it. */
int est_check_config(const est_config *cfg, est_logger *lg, const char *path);
/* d is a whole number in [lo, hi] */
int est_whole_in(double d, double lo, double hi);
void est_config_free(est_config *cfg);

#endif
