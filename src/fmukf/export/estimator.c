/*
 * The estimator's state machine (estimator.h): instantiate, initialization, reset, the
 * filter samples of each communication step, and the variables the faces get and set.
 */
#include "estimator.h"
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "ekf.h"
#include "fmu_calls.h"
#include "location.h"
#include "model.h"
#include "parameters.h"

/* ---- lifecycle -------------------------------------------------------------------- */

static int output_sd_at(Est *e, const double *x, const double *P, const double *u, double t);
static int failure(Est *e, double s);

/* The value reference of parameter i (init, Q, P0 per state, then R per output). */
static int par_vr(const Est *e, int i) {
    return e->cfg.nu + 3 * e->cfg.ny + 3 * e->cfg.nx + 2 + i;
}

void est_free(Est *e) {
    if (!e) return;
    est_plant_close(&e->plant);
    est_plant_unbind(&e->m);
    est_logger_free(&e->log);
    est_config_free(&e->cfg);
    free(e->par); free(e->par_set);
    free(e->t_x0); free(e->t_Q); free(e->t_Qs); free(e->t_PL0); free(e->t_R);
    free(e->U); free(e->Y); free(e->mean); free(e->PL); free(e->means); free(e->covs);
    free(e->outs); free(e->innov); free(e->S); free(e->u_in); free(e->y_in); free(e->x_out);
    free(e->sd_out); free(e->y_out); free(e->sdy_out); free(e->H); free(e->Xfd); free(e->Yfd);
    free(e->hfd); free(e->seed); free(e->gated); free(e->gate_run); free(e->gate_off);
    free(e->xp_out); free(e->xp_mean);
    free(e->xp_PL); free(e->xp_F);
    free(e);
}

static double *copy_of(const double *v, size_t n) {
    double *p = malloc(sizeof(double) * (n ? n : 1));
    if (p && n) memcpy(p, v, sizeof(double) * n);
    return p;
}

/* x_out and sd_out from the filter's mean x and variances var (nx each), the estimated
 * parameters in physical units by the delta method as fmukf.models.parameters.physical_run:
 * theta = g(zeta) and sd = sqrt(var zeta g'(zeta)^2). */
static void publish_estimate(Est *e, const double *x, const double *var) {
    const int n = e->cfg.nx, nxp = n - e->cfg.np;
    double th[e->cfg.np > 0 ? e->cfg.np : 1];
    int i, j;
    for (i = 0; i < n; i++) {
        e->x_out[i] = x[i];
        e->sd_out[i] = sqrt(var[i] > 0.0 ? var[i] : 0.0);
    }
    if (!e->cfg.np) return;
    if (fe_physical(&e->m, x + nxp, th))
        for (j = 0; j < e->cfg.np; j++) th[j] = NAN;
    for (j = 0; j < e->cfg.np; j++) {
        const double g = fe_theta_slope(&e->m, j, x[nxp + j]), v = var[nxp + j] * (g * g);
        e->sd_out[nxp + j] = sqrt(v > 0.0 ? v : 0.0);
        e->x_out[nxp + j] = th[j];
    }
}

/* out (nx) = the filter's mean x with the estimated parameters in physical units. */
static void physical_mean(Est *e, const double *x, double *out) {
    const int n = e->cfg.nx, nxp = n - e->cfg.np;
    memcpy(out, x, sizeof(double) * n);
    if (e->cfg.np && fe_physical(&e->m, x + nxp, out + nxp))
        for (int j = 0; j < e->cfg.np; j++) out[nxp + j] = NAN;
}

/* P (nx x nx, dense) of the initial estimate's P0 or its factor PL0. */
static void full_P0(const Est *e, const double *PL0, double *P) {
    const int n = e->cfg.nx;
    for (int i = 0; i < n; i++)
        for (int k = 0; k < n; k++) {
            double v = 0.0;
            if (!e->cfg.sqrt_form) v = PL0[i * n + k];
            else for (int q = 0; q < n; q++) v += PL0[i * n + q] * PL0[k * n + q];
            P[i * n + k] = v;
        }
}

/* The estimate shown before the first sample: x0 and the sd of P0 (its factor squared),
 * nis 0 and no update, the prediction x0 (that of the first sample); the outputs of the
 * estimate are left to est_publish_initial, which needs the initialized plant. */
static void publish_initial(Est *e, const double *x0, const double *PL0) {
    const int n = e->cfg.nx;
    double var[n];
    full_P0(e, PL0, e->xp_PL);
    for (int i = 0; i < n; i++) var[i] = e->xp_PL[i * n + i];
    publish_estimate(e, x0, var);
    physical_mean(e, x0, e->xp_out);
    e->xp_stale = 0;
    e->nis_out = 0.0;
    e->upd_out = 0.0;
}

/* Inputs, parameters and outputs as after instantiate. */
static void initial_values(Est *e) {
    const int n = e->cfg.nx, ny = e->cfg.ny;
    for (int i = 0; i < n; i++) {
        e->par[i] = e->cfg.x0[i];
        e->par[n + i] = e->cfg.Q[i * n + i];
        e->par[2 * n + i] = e->cfg.P0d[i];
    }
    for (int j = 0; j < e->cfg.np; j++) {   /* the parameters' in physical units */
        const int i = n - e->cfg.np + j;
        e->par[i] = e->cfg.p_init[j];
        e->par[n + i] = e->cfg.p_Q[j];
        e->par[2 * n + i] = e->cfg.p_P0[j];
    }
    for (int i = 0; i < ny; i++) e->par[3 * n + i] = e->cfg.R[i * ny + i];
    memset(e->par_set, 0, 3 * (size_t)n + ny + 1);
    memcpy(e->u_in, e->cfg.u0, sizeof(double) * e->cfg.nu);
    for (int i = 0; i < ny; i++) e->y_in[i] = NAN;
    publish_initial(e, e->cfg.x0, e->cfg.PL0);
    for (int i = 0; i < ny; i++) e->y_out[i] = e->sdy_out[i] = NAN;   /* no plant yet */
    e->initialized = 0;
    e->j = 0;
    e->t0 = e->t_comm = 0.0;
}

/* A new estimator from the resource folder (resources_uri: given as a URI, FMI 2; else as a
 * path, FMI 3), for the host's copy of the model description's guid / instantiation token;
 * NULL after a logged message when something is missing or the token is not this FMU's. */
Est *est_new(const char *name, const char *token, const char *resources, int resources_uri,
             int logging, est_log_fn *log, void *log_env) {
    char root[4096], path[4400];
    Est *e = calloc(1, sizeof(Est));
    if (!e) return NULL;
    e->log.fn = log;
    e->log.env = log_env;
    e->log.logging = logging;
    snprintf(e->name, sizeof e->name, "%s", name ? name : "fmukf");
    if (!resources) {
        est_log(&e->log, EST_ERROR, "no resource location");
        est_free(e);
        return NULL;
    }
    if (est_resource_root(&e->log, resources, resources_uri, root, sizeof root)) {
        est_free(e);
        return NULL;
    }
    snprintf(path, sizeof path, "%s/filter.cfg", root);
    if (est_read_config(&e->cfg, &e->log, path) || est_check_config(&e->cfg, &e->log, path)) {
        est_free(e);
        return NULL;
    }
    if (!token || strcmp(token, e->cfg.token)) {
        est_log(&e->log, EST_ERROR, "instantiate: the token %s is not this FMU's (%s, in its "
                "modelDescription.xml)", token ? token : "(none)", e->cfg.token);
        est_free(e);
        return NULL;
    }
    if (est_plant_open(&e->plant, &e->cfg, &e->log, root, e->name)
        || est_plant_bind(&e->plant, &e->cfg, &e->log, &e->m)) {
        est_free(e);
        return NULL;
    }
    {
        int n = e->cfg.nx, ny = e->cfg.ny, nu = e->cfg.nu;
        e->U = calloc(2 * (size_t)nu + 1, sizeof(double));
        e->Y = calloc(2 * (size_t)ny + 1, sizeof(double));
        e->mean = calloc(n, sizeof(double));
        e->PL = calloc((size_t)n * n, sizeof(double));
        e->means = calloc(2 * (size_t)n, sizeof(double));
        e->covs = calloc(2 * (size_t)n * n, sizeof(double));
        e->outs = calloc(2 * (size_t)ny + 1, sizeof(double));
        e->innov = calloc(2 * (size_t)ny + 1, sizeof(double));
        e->S = calloc(2 * (size_t)ny * ny + 1, sizeof(double));
        e->gated = calloc(2 * (size_t)ny + 1, 1);
        e->gate_run = calloc((size_t)ny + 1, sizeof(int));
        e->gate_off = calloc((size_t)ny + 1, 1);
        e->u_in = calloc((size_t)nu + 1, sizeof(double));
        e->y_in = calloc((size_t)ny + 1, sizeof(double));
        e->x_out = calloc(n, sizeof(double));
        e->sd_out = calloc(n, sizeof(double));
        e->y_out = calloc((size_t)ny + 1, sizeof(double));
        e->sdy_out = calloc((size_t)ny + 1, sizeof(double));
        e->par = calloc(3 * (size_t)n + ny + 1, sizeof(double));
        e->par_set = calloc(3 * (size_t)n + ny + 1, 1);
        e->t_x0 = copy_of(e->cfg.x0, n);
        e->t_Q = copy_of(e->cfg.Q, (size_t)n * n);
        e->t_Qs = copy_of(e->cfg.Qs, (size_t)n * n);
        e->t_PL0 = copy_of(e->cfg.PL0, (size_t)n * n);
        e->t_R = copy_of(e->cfg.R, (size_t)ny * ny);
        e->H = calloc((size_t)ny * n + 1, sizeof(double));
        e->Xfd = calloc((size_t)(2 * n + 1) * n, sizeof(double));
        e->Yfd = calloc((size_t)(2 * n + 2) * ny + 1, sizeof(double));   /* and yhat */
        e->hfd = calloc(n, sizeof(double));
        e->seed = calloc(n, sizeof(double));
        e->xp_out = calloc(n, sizeof(double));
        e->xp_mean = calloc(n, sizeof(double));
        e->xp_PL = calloc((size_t)n * n, sizeof(double));
        e->xp_F = calloc((size_t)n * n, sizeof(double));
        if (!e->xp_out || !e->xp_mean || !e->xp_PL || !e->xp_F
            || !e->U || !e->Y || !e->mean || !e->PL || !e->means || !e->covs || !e->outs
            || !e->innov || !e->S || !e->gated || !e->u_in || !e->y_in || !e->x_out
            || !e->sd_out || !e->y_out || !e->sdy_out || !e->par || !e->par_set || !e->t_x0
            || !e->t_Q || !e->t_Qs || !e->t_PL0 || !e->t_R || !e->H || !e->Xfd || !e->Yfd
            || !e->hfd || !e->seed) {
            est_log(&e->log, EST_ERROR, "instantiate: out of memory");
            est_free(e);
            return NULL;
        }
    }
    initial_values(e);
    return e;
}

/* Back to the state after est_new: the plant reset, parameters at the spec's values, the
 * filter initialized anew at the next initialization. */
int est_reset(Est *e) {
    if (est_plant_reset(&e->plant)) {
        est_log(&e->log, EST_ERROR, "the plant's %s failed",
                e->plant.fmi3 ? "fmi3Reset" : "fmi2Reset");
        return EST_ERROR;
    }
    initial_values(e);
    return EST_OK;
}

/* The outputs of the estimate x0 (filter coordinates) with P0 of factor PL0 at the start:
 * y = h(x0) with the inputs as set, sd = sqrt(diag(H P0 H^T)); the plant initialized. */
static int publish_initial_outputs(Est *e, const double *x0, const double *PL0) {
    publish_initial(e, x0, PL0);   /* P0 in xp_PL */
    if (e->cfg.ny == 0) return EST_OK;
    if (fe_output(&e->m, x0, e->u_in, e->t0, e->y_out)
        || output_sd_at(e, x0, e->xp_PL, e->u_in, e->t0)) {
        failure(e, e->t0);
        return EST_ERROR;
    }
    e->m.err_kind = FE_OK;
    return EST_OK;
}

/* The plant's parameter overrides, then the plant initialized at `start` (event iteration,
 * continuous-time mode): its initialization does not depend on the estimator's parameters,
 * so the outputs of the spec's initial estimate are there from initialization mode on. */
int est_enter_init(Est *e, double start) {
    e->t0 = e->t_comm = start;
    if (est_plant_set_parameters(&e->plant, &e->cfg)) {
        est_log(&e->log, EST_ERROR, "setting the spec's parameters of the plant failed");
        return EST_ERROR;
    }
    if (est_plant_enter_init(&e->plant, start) || est_plant_exit_init(&e->plant, &e->log)) {
        est_log(&e->log, EST_ERROR, "the plant's initialization failed");
        return EST_ERROR;
    }
    for (int j = 0; j < e->cfg.np; j++) {   /* the first call writes the estimated parameters */
        e->m.p_force[j] = NAN;
        e->m.p_lo[j] = INFINITY;
        e->m.p_hi[j] = -INFINITY;
    }
    return publish_initial_outputs(e, e->cfg.x0, e->cfg.PL0);
}

/* The parameters the host set replace the spec's diagonal entries (Q^(1/2) and the
 * factor of P0 follow); untouched entries keep the spec's numbers bit for bit. */
int est_apply_parameters(Est *e) {
    const int n = e->cfg.nx, ny = e->cfg.ny;
    static const char *what[] = {"init", "Q", "P0", "R"};
    int i;
    for (i = 0; i < 3 * n + ny; i++) {
        const double v = e->par[i];
        const int g = i < 3 * n ? i / n : 3;
        if (!e->par_set[i]) continue;
        if (!isfinite(v) || (g == 1 && v < 0.0) || (g >= 2 && !(v > 0.0))) {
            est_log(&e->log, EST_ERROR, "parameter %s[%d] (value reference %d) = %g: "
                    "must be a %s number", what[g], g == 3 ? i - 3 * n : i % n,
                    par_vr(e, i), v,
                    g == 0 ? "finite" : g == 1 ? "non-negative" : "positive");
            return 1;
        }
    }
    memcpy(e->t_x0, e->cfg.x0, sizeof(double) * n);
    memcpy(e->t_Q, e->cfg.Q, sizeof(double) * n * n);
    memcpy(e->t_Qs, e->cfg.Qs, sizeof(double) * n * n);
    memcpy(e->t_PL0, e->cfg.PL0, sizeof(double) * n * n);
    memcpy(e->t_R, e->cfg.R, sizeof(double) * ny * ny);
    for (i = 0; i < n; i++) {
        if (e->par_set[i]) e->t_x0[i] = e->par[i];
        if (e->par_set[n + i]) {
            e->t_Q[i * n + i] = e->par[n + i];
            e->t_Qs[i * n + i] = sqrt(e->par[n + i]);
        }
        if (e->par_set[2 * n + i])
            e->t_PL0[i * n + i] = e->cfg.sqrt_form ? sqrt(e->par[2 * n + i]) : e->par[2 * n + i];
    }
    for (i = 0; i < ny; i++)
        if (e->par_set[3 * n + i]) e->t_R[i * ny + i] = e->par[3 * n + i];
    for (int j = 0; j < e->cfg.np; j++) {
        /* an estimated parameter's init, Q, P0 are physical: converted at init as
         * Estimator._augmented does, zeta0 = g^-1(init), var zeta = var theta / g'(zeta0)^2 */
        const int k = n - e->cfg.np + j;
        double z, g;
        if (!e->par_set[k] && !e->par_set[n + k] && !e->par_set[2 * n + k]) continue;
        z = fe_theta_inverse(&e->m, j, e->par[k]);
        if (!isfinite(z)) {
            est_log(&e->log, EST_ERROR, "parameter init[%d] (value reference %d) = %g: must lie "
                    "strictly inside the estimated parameter's bounds", k,
                    par_vr(e, k), e->par[k]);
            return 1;
        }
        g = fe_theta_slope(&e->m, j, z);
        e->t_x0[k] = z;
        e->t_Q[k * n + k] = e->par[n + k] / (g * g);
        e->t_Qs[k * n + k] = sqrt(e->t_Q[k * n + k]);
        e->t_PL0[k * n + k] = e->cfg.sqrt_form ? sqrt(e->par[2 * n + k] / (g * g))
                                               : e->par[2 * n + k] / (g * g);
        if (!isfinite(e->t_Q[k * n + k]) || !isfinite(e->t_PL0[k * n + k])) {
            est_log(&e->log, EST_ERROR, "parameter init[%d] (value reference %d) = %.17g lies so "
                    "near a bound of the estimated parameter that its Q and P0 in the "
                    "unconstrained coordinate are not finite", k,
                    par_vr(e, k), e->par[k]);
            return 1;
        }
    }
    return 0;
}

int est_exit_init(Est *e) {
    if (!e->plant.live) {
        est_log(&e->log, EST_ERROR, "leaving initialization mode before entering it");
        return EST_ERROR;
    }
    if (est_apply_parameters(e)) return EST_ERROR;
    e->initialized = 1;
    memcpy(e->mean, e->t_x0, sizeof(double) * e->cfg.nx);
    memcpy(e->PL, e->t_PL0, sizeof(double) * e->cfg.nx * e->cfg.nx);
    e->j = 0;
    memset(e->gate_run, 0, sizeof(int) * (size_t)e->cfg.ny);
    memset(e->gate_off, 0, (size_t)e->cfg.ny);
    return est_publish_initial(e);
}

int est_publish_initial(Est *e) { return publish_initial_outputs(e, e->t_x0, e->t_PL0); }

/* ---- the filter ------------------------------------------------------------------ */

/* sd of the outputs to first order, sqrt(diag(H P H^T)) with H = dh/dx at the mean x
 * (inputs u, time t): by the plant's directional derivatives or central differences, as
 * `fmukf run`. */
static int output_sd_at(Est *e, const double *x, const double *P, const double *u, double t) {
    fe_model *m = &e->m;
    const int n = e->cfg.nx, ny = e->cfg.ny, N = 2 * n + 1;
    int i, j, k;
    if (ny == 0) return FE_OK;
    TRY(fe_reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    TRY(fe_output_jacobian(m, x, t, e->cfg.out_route, e->H, e->Yfd + (size_t)N * ny,
                           e->Xfd, e->Yfd, e->seed, e->hfd));
    for (i = 0; i < ny; i++) {
        double v = 0.0;
        for (j = 0; j < n; j++)
            for (k = 0; k < n; k++) v += e->H[i * n + j] * P[j * n + k] * e->H[i * n + k];
        e->sdy_out[i] = sqrt(v > 0.0 ? v : 0.0);
    }
    return FE_OK;
}

/* the sd of the outputs at the posterior of row `row` */
static int output_sd(Est *e, int row) {
    const int n = e->cfg.nx;
    return output_sd_at(e, e->means + (size_t)row * n, e->covs + (size_t)row * n * n,
                        e->U + (size_t)row * e->cfg.nu, e->tbuf[row]);
}

static void publish(Est *e, int row) {
    int i, n = e->cfg.nx;
    double var[n];
    for (i = 0; i < n; i++) var[i] = e->covs[(size_t)row * n * n + (size_t)i * n + i];
    publish_estimate(e, e->means + (size_t)row * n, var);
    memcpy(e->y_out, e->outs + (size_t)row * e->cfg.ny, sizeof(double) * e->cfg.ny);
    /* no update (nothing measured, or every measurement gated): nis 0, updated 0 */
    e->nis_out = e->dof[row] > 0 ? e->nis[row] : 0.0;
    e->upd_out = (double)e->dof[row];
}

/* xp_out: the posterior of the last sample done predicted to t1 with its input held (the
 * filter's prior at t1, clipped into the bounds, estimated parameters in physical units);
 * before the first sample, or at the sample itself, the estimate. Run when the host reads
 * an xp_ output after a doStep (xp_stale), so a host that does not read them pays nothing;
 * the same numbers whenever it runs, since it depends only on the filter's state. */
static int predict_to(Est *e, double t1) {
    const est_config *c = &e->cfg;
    int rc;
    if (!e->initialized || e->j == 0 || t1 <= e->tbuf[0] + 1e-9 * c->period) {
        physical_mean(e, e->mean, e->xp_out);
        return EST_OK;
    }
    rc = c->kind == 0
        ? fe_ukf_predict(&e->m, e->mean, e->PL, c->sqrt_form, e->U, e->tbuf[0], t1, c->Wm,
                         c->Wc, c->gamma, e->t_Q, e->t_Qs, e->xp_mean, e->xp_PL)
        : fe_ekf_predict(&e->m, e->mean, e->PL, c->sqrt_form, e->U, e->tbuf[0], t1,
                         c->jac_route, e->t_Q, e->t_Qs, e->xp_mean, e->xp_PL, e->xp_F);
    if (rc) return failure(e, t1);
    e->m.err_kind = FE_OK;
    fe_clip_points(&e->m, e->xp_mean, 1);
    physical_mean(e, e->xp_mean, e->xp_out);
    return EST_OK;
}

static const char *fmi_name(const Est *e, int fn) {
    /* per FN_* of engine.h */
    static const char *names2[FN_COUNT] = {
        "fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives", "fmi2SetReal",
        "fmi2GetReal", "fmi2GetDirectionalDerivative", "fmi2EnterEventMode",
        "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode", "fmi2GetEventIndicators",
        "fmi2CompletedIntegratorStep", "fmi2GetContinuousStates", "fmi2SetFMUstate",
        "fmi2GetFMUstate"};
    static const char *names3[FN_COUNT] = {
        "fmi3SetTime", "fmi3SetContinuousStates", "fmi3GetContinuousStateDerivatives",
        "fmi3SetFloat64", "fmi3GetFloat64", "fmi3GetDirectionalDerivative",
        "fmi3EnterEventMode", "fmi3UpdateDiscreteStates", "fmi3EnterContinuousTimeMode",
        "fmi3GetEventIndicators", "fmi3CompletedIntegratorStep", "fmi3GetContinuousStates",
        "fmi3SetFMUState", "fmi3GetFMUState"};
    if (fn < 0 || fn >= FN_COUNT) return "?";
    return e->plant.fmi3 ? names3[fn] : names2[fn];
}

/* what an FE_EVENT step met (fe_model.event_cause) */
static const char *event_cause(const Est *e) {
    switch (e->m.event_cause) {
    case FE_EV_TERMINATE: return "the plant asked to terminate";
    case FE_EV_UNSETTLED: return "the plant's event iteration did not settle in 100 rounds";
    case FE_EV_NON_FINITE: return "an event indicator of the plant was not finite";
    case FE_EV_COMPLETED: return "the plant's CompletedIntegratorStep failed";
    case FE_EV_LOCATE: return "a crossing of an event indicator could not be located";
    case FE_EV_TOO_MANY: return "more events in one step than max_events allows";
    case FE_EV_TIME_ORDER: return "the plant's next time event was not after the current one";
    default: return "an event";
    }
}

static int failure(Est *e, double s) {
    if (e->m.err_kind == FE_FMI && e->m.err_status == FE_NON_FINITE)
        est_log(&e->log, EST_ERROR, "t = %.15g: the plant's %s returned %g for the variable "
                "of value reference %u (a non-finite value: the plant's equations failed)",
                e->m.err_time, fmi_name(e, e->m.err_fn), e->m.err_value, e->m.err_ref);
    else if (e->m.err_kind == FE_FMI)
        est_log(&e->log, EST_ERROR, "t = %.15g: the plant's %s returned status %d",
                e->m.err_time, fmi_name(e, e->m.err_fn), e->m.err_status);
    else if (e->m.err_kind == FE_NOMEM)
        est_log(&e->log, EST_ERROR, "t = %.15g: out of memory", s);
    else if (e->m.err_kind == FE_EVENT)
        est_log(&e->log, EST_ERROR, "t = %.15g: the filter step to this sample met a plant "
                "event that the compiled core does not handle itself: %s (at t = %.15g; "
                "max_events = %d)", s, event_cause(e), e->m.err_time, e->cfg.max_events);
    else
        est_log(&e->log, EST_ERROR, "t = %.15g: the covariance lost positive "
                "definiteness or the state became non-finite", s);
    return EST_ERROR;
}

/* One filter sample at time s; measured: use the measurement inputs (else none). */
static int sample(Est *e, double s, int measured) {
    const est_config *c = &e->cfg;
    int ny = c->ny, nu = c->nu, k0, done;
    int row = e->j == 0 ? 0 : 1;
    for (int i = 0; i < nu + (measured ? ny : 0); i++) {
        /* inputs finite; a measurement NaN (not measured) or finite */
        const double v = i < nu ? e->u_in[i] : e->y_in[i - nu];
        if (i < nu ? !isfinite(v) : isinf(v)) {
            est_log(&e->log, EST_ERROR, "t = %.15g: %s %d (value reference %d) is %g: it must be "
                    "%s", s, i < nu ? "input" : "measurement", i < nu ? i : i - nu, i, v,
                    i < nu ? "finite" : "finite or NaN (not measured)");
            return EST_ERROR;
        }
    }
    e->tbuf[row] = s;
    memcpy(e->U + (size_t)row * nu, e->u_in, sizeof(double) * nu);
    for (int i = 0; i < ny; i++) e->Y[(size_t)row * ny + i] = measured ? e->y_in[i] : NAN;
    k0 = row;
    done = fe_run(&e->m, c->kind, c->sqrt_form, k0, row + 1, e->tbuf, e->U, e->Y, c->Wm, c->Wc,
                  c->gamma, e->t_Q, e->t_Qs, e->t_R, c->joseph, c->jac_route, c->out_route,
                  e->mean, e->PL, e->means, e->covs, e->outs, e->innov, e->S, e->nis, e->dof,
                  e->loglik, NULL, c->has_gate ? c->gate : NULL, e->gated, c->joint,
                  e->gate_run, e->gate_off, c->gate_limit);
    if (done != row + 1) return failure(e, s);
    for (int i = 0; i < ny; i++)   /* the gate's recovery rule started at this sample */
        if (e->gate_off[i] && e->gate_run[i] == 0 && e->gated[(size_t)row * ny + i])
            est_log(&e->log, EST_WARNING, "t = %.15g: the innovation gate rejected measurement "
                    "%d %d samples in a row: the filter may have lost track, so it is taken "
                    "ungated until one lies inside the gate again", s, i, c->gate_limit);
    e->m.err_kind = FE_OK;
    if (output_sd(e, row)) return failure(e, s);
    publish(e, row);
    if (row == 1) {   /* the sample done becomes row 0 */
        e->tbuf[0] = e->tbuf[1];
        memcpy(e->U, e->U + nu, sizeof(double) * nu);
    }
    e->j++;
    return EST_OK;
}

/* Every filter sample in [t, t + h); the name of the host's call in messages. */
int est_do_step(Est *e, double t, double h, const char *call) {
    const double tol = 1e-9 * e->cfg.period;
    if (!e->initialized) {
        est_log(&e->log, EST_ERROR, "%s before the end of initialization", call);
        return EST_ERROR;
    }
    if (!isfinite(t) || !isfinite(h) || h < 0.0) {
        est_log(&e->log, EST_ERROR, "%s at t = %.15g with step %.15g: both must be finite, the "
                "step >= 0", call, t, h);
        return EST_ERROR;
    }
    for (;;) {
        double s = e->t0 + (double)e->j * e->cfg.period;
        int at_start = fabs(s - t) <= tol;
        if (at_start) s = t;
        if (s >= t + h - tol) break;
        if (s < t - tol) {
            est_log(&e->log, EST_ERROR, "%s at t = %.15g skips the filter sample at %.15g "
                    "(communication points must not jump over a sample)", call, t, s);
            return EST_ERROR;
        }
        if (sample(e, s, at_start) != EST_OK) return EST_ERROR;
    }
    e->t_comm = t + h;
    e->xp_stale = 1;   /* predicted to t + h when the host first reads an xp_ output */
    return EST_OK;
}

/* ---- variables: 0.. inputs u, then measurements, then x, sd, y estimates, y sd, nis,
 * updated, xp, then the parameters init, Q, P0 per state and R per output ---- */

static double *slot(Est *e, unsigned vr, int *writable) {
    unsigned nu = e->cfg.nu, ny = e->cfg.ny, nx = e->cfg.nx;
    *writable = 0;
    if (vr < nu) { *writable = 1; return e->u_in + vr; }
    vr -= nu;
    if (vr < ny) { *writable = 1; return e->y_in + vr; }
    vr -= ny;
    if (vr < nx) return e->x_out + vr;
    vr -= nx;
    if (vr < nx) return e->sd_out + vr;
    vr -= nx;
    if (vr < ny) return e->y_out + vr;
    vr -= ny;
    if (vr < ny) return e->sdy_out + vr;
    vr -= ny;
    if (vr == 0) return &e->nis_out;
    vr -= 1;
    if (vr == 0) return &e->upd_out;
    vr -= 1;
    if (vr < nx) return e->xp_out + vr;
    vr -= nx;
    {   /* parameters: init, Q, P0 per state, R per output, where the spec exposes them */
        const unsigned g = vr < 3 * nx ? vr / nx : 3;
        const int on[] = {e->cfg.par_init, e->cfg.par_Q, e->cfg.par_P0, e->cfg.par_R};
        if (vr < 3 * nx + ny && on[g]) {
            *writable = e->initialized ? 0 : 2;
            return e->par + vr;
        }
    }
    vr -= 3 * nx + ny;
    if (vr == 0) return &e->t_comm;   /* the independent variable (FMI 3 declares it) */
    return NULL;
}

int est_get(Est *e, const unsigned vr[], size_t n, double v[]) {
    const unsigned xp0 = (unsigned)(e->cfg.nu + 3 * e->cfg.ny + 2 * e->cfg.nx + 2);   /* xp_ */
    int w;
    for (size_t i = 0; i < n; i++) {
        double *p = slot(e, vr[i], &w);
        if (!p) { est_log(&e->log, EST_ERROR, "no variable %u", vr[i]); return EST_ERROR; }
        if (e->xp_stale && vr[i] >= xp0 && vr[i] < xp0 + (unsigned)e->cfg.nx) {
            if (predict_to(e, e->t_comm) != EST_OK) return EST_ERROR;
            e->xp_stale = 0;
        }
        v[i] = *p;
    }
    return EST_OK;
}

int est_set(Est *e, const unsigned vr[], size_t n, const double v[]) {
    int w;
    for (size_t i = 0; i < n; i++) {
        double *p = slot(e, vr[i], &w);
        if (!p || !w) {
            est_log(&e->log, EST_ERROR, "variable %u cannot be set%s", vr[i],
                    p ? " now (parameters: before the end of initialization)" : "");
            return EST_ERROR;
        }
        *p = v[i];
        if (w == 2) e->par_set[p - e->par] = 1;
    }
    return EST_OK;
}
