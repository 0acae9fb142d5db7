/*
 * fmukf's exported estimator: an FMI 2.0 Co-Simulation wrapper around the compiled core.
 *
 * At instantiate the wrapper reads resources/filter.cfg (the spec's numbers, written by
 * fmukf.export with 17 significant digits), dlopens the nested plant FMU's binary from
 * resources/plant/binaries/<platform>/, instantiates and initializes the plant in Model
 * Exchange and binds the core (engine.c, compiled into this same library) to it.
 *
 * doStep(t, h) runs the filter at each filter sample s_j = t0 + j T in [t, t + h): the
 * sample at t updates with the measurement inputs as set (NaN = not measured); samples
 * inside the step only predict (the host holds one measurement per step). Each predict
 * holds the input of the previous sample, as `fmukf run` does. The outputs are the
 * posterior at the last sample done.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>

#include "engine.c"
#include "fmi2Functions.h"

#define MAXLINE 1048576

typedef struct {
    /* configuration */
    int nx, nu, ny, kind, sqrt_form, joseph, jac_route, out_route, joint, has_gate;
    double period, *A, *b, *c, step, *Q, *Qs, *R, *Wm, *Wc, gamma, *lower, *upper, *nominals;
    double *x0, *PL0, *gate, *u0;
    unsigned *u_vr, *y_vr, *x_vr, *dx_vr, *pr_vr, *pi_vr;
    double *pr_val, *pi_val;
    int npr, npi, has_bounds, stages, par_init, par_Q, par_P0, par_R;
    double *P0d;              /* diagonal of P0 */
    char plant_id[512], plant_guid[512];
    char got_key[64][16];     /* the keys read and how many numbers each held */
    int got_n[64], n_got;
    /* plant */
    void *lib, *plant;
    fmi2FreeInstanceTYPE *p_free;
    fmi2TerminateTYPE *p_terminate;
    fe_model m;
    /* host */
    const fmi2CallbackFunctions *cb;
    char name[256];
    int logging, initialized;
    /* the tunable parameters init, Q, P0 (per state), R (per output) and which were set */
    double *par;
    unsigned char *par_set;
    /* filter state: the last sample (row 0) and the next (row 1) */
    double t0, tbuf[2], *U, *Y, *mean, *PL;
    double *means, *covs, *outs, *innov, *S, nis[2], loglik[2];
    int dof[2];
    unsigned char *gated;
    long j;            /* samples done */
    double *u_in, *y_in;   /* the exported FMU's inputs as set */
    double *x_out, *sd_out, *y_out, *sdy_out, nis_out;
    double *H, *Xfd, *Yfd, *hfd, *seed;   /* scratch of the output sd */
} Est;

static void logf_(Est *e, fmi2Status s, const char *cat, const char *fmt, ...) {
    char buf[1024];
    va_list ap;
    if (!e->cb || !e->cb->logger) return;
    if (s == fmi2OK && !e->logging) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    e->cb->logger(e->cb->componentEnvironment, e->name, s, cat, "%s", buf);
}

/* ---- the configuration file ------------------------------------------------ */

static double *numbers(char *rest, int *count) {
    int cap = 16, n = 0;
    double *v = malloc(sizeof(double) * cap);
    char *p = rest, *end;
    for (;;) {
        double d = strtod(p, &end);
        if (end == p) break;
        if (n == cap) { cap *= 2; v = realloc(v, sizeof(double) * cap); }
        v[n++] = d;
        p = end;
    }
    *count = n;
    return v;
}

static unsigned *refs(const double *v, int n) {
    unsigned *r = malloc(sizeof(unsigned) * (n + 1));
    int i;
    for (i = 0; i < n; i++) r[i] = (unsigned)v[i];
    return r;
}

static int read_config(Est *e, const char *path) {
    FILE *f = fopen(path, "r");
    char *line = malloc(MAXLINE), key[64];
    int n, off;
    if (!f) { logf_(e, fmi2Error, "logStatusError", "cannot open %s", path); free(line); return 1; }
    while (fgets(line, MAXLINE, f)) {
        if (sscanf(line, "%63s %n", key, &off) < 1 || key[0] == '#') continue;
        if (!strcmp(key, "plant_id")) { sscanf(line + off, "%511s", e->plant_id); continue; }
        if (!strcmp(key, "plant_guid")) { sscanf(line + off, "%511s", e->plant_guid); continue; }
        double *v = numbers(line + off, &n);
        if (e->n_got < 64) {
            snprintf(e->got_key[e->n_got], sizeof e->got_key[0], "%s", key);
            e->got_n[e->n_got++] = n;
        }
#define ARR(name) if (!strcmp(key, #name)) { e->name = v; continue; }
#define INT(name) if (!strcmp(key, #name)) { if (n) e->name = (int)v[0]; free(v); continue; }
#define DBL(name) if (!strcmp(key, #name)) { if (n) e->name = v[0]; free(v); continue; }
#define REF(name) if (!strcmp(key, #name)) { e->name = refs(v, n); free(v); continue; }
        INT(nx) INT(nu) INT(ny) INT(kind) INT(sqrt_form) INT(joseph) INT(jac_route)
        INT(out_route) INT(stages) INT(par_init) INT(par_Q) INT(par_P0) INT(par_R) INT(joint) INT(has_gate) INT(has_bounds) INT(npr) INT(npi)
        DBL(period) DBL(step) DBL(gamma)
        ARR(A) ARR(b) ARR(c) ARR(Q) ARR(Qs) ARR(R) ARR(Wm) ARR(Wc) ARR(lower) ARR(upper)
        ARR(nominals) ARR(P0d) ARR(x0) ARR(PL0) ARR(gate) ARR(u0) ARR(pr_val) ARR(pi_val)
        REF(u_vr) REF(y_vr) REF(x_vr) REF(dx_vr) REF(pr_vr) REF(pi_vr)
        free(v);
    }
    fclose(f);
    free(line);
    return 0;
}

/* Every item the filter needs, with its length: 0 when all are there, else logged. */
static int check_config(Est *e, const char *path) {
    const int n = e->nx, nu = e->nu, ny = e->ny, st = e->stages;
    const struct { const char *key; int len; } need[] = {
        {"nx", 1}, {"ny", 1}, {"nu", 1}, {"stages", 1}, {"period", 1}, {"step", 1},
        {"A", st * st}, {"b", st}, {"c", st}, {"Q", n * n}, {"Qs", n * n}, {"R", ny * ny},
        {"lower", n}, {"upper", n}, {"nominals", n}, {"P0d", n}, {"x0", n}, {"PL0", n * n},
        {"u0", nu}, {"u_vr", nu}, {"y_vr", ny}, {"x_vr", n}, {"dx_vr", n},
        {"Wm", e->kind == 0 ? 2 * n + 1 : 1}, {"Wc", e->kind == 0 ? 2 * n + 1 : 1},
        {"pr_vr", e->npr}, {"pr_val", e->npr}, {"pi_vr", e->npi}, {"pi_val", e->npi},
        {"gate", e->has_gate ? (e->joint ? ny + ny * ny : ny) : 0},
    };
    size_t i;
    int k;
    if (!e->plant_id[0] || !e->plant_guid[0] || n < 1 || st < 1 || !(e->period > 0.0)) {
        logf_(e, fmi2Error, "logStatusError", "%s: no plant, states, tableau or period", path);
        return 1;
    }
    for (i = 0; i < sizeof need / sizeof need[0]; i++) {
        for (k = 0; k < e->n_got; k++)
            if (!strcmp(e->got_key[k], need[i].key)) break;
        if (k == e->n_got || e->got_n[k] < need[i].len) {
            logf_(e, fmi2Error, "logStatusError", "%s: item %s %s (needs %d numbers)", path,
                  need[i].key, k == e->n_got ? "is missing" : "is too short", need[i].len);
            return 1;
        }
    }
    return 0;
}

/* file:///a/b or file:/a/b -> /a/b (percent escapes decoded) */
static void uri_path(const char *uri, char *out, size_t cap) {
    size_t k = 0;
    if (!strncmp(uri, "file://", 7)) uri += 7;
    else if (!strncmp(uri, "file:", 5)) uri += 5;
    if (!strncmp(uri, "localhost/", 10)) uri += 9;
    for (; *uri && k + 1 < cap; uri++) {
        if (*uri == '%' && uri[1] && uri[2]) {
            char hex[3] = {uri[1], uri[2], 0};
            out[k++] = (char)strtol(hex, NULL, 16);
            uri += 2;
        } else out[k++] = *uri;
    }
    out[k] = 0;
    while (k > 1 && out[k - 1] == '/') out[--k] = 0;
}

/* ---- lifecycle -------------------------------------------------------------------- */

static void *sym(Est *e, const char *name) {
    void *p = dlsym(e->lib, name);
    if (!p) logf_(e, fmi2Error, "logStatusError", "the plant binary lacks %s", name);
    return p;
}

static void free_est(Est *e) {
    if (!e) return;
    if (e->plant) {
        if (e->p_terminate) e->p_terminate(e->plant);
        e->p_free(e->plant);
    }
    if (e->lib) dlclose(e->lib);
    fe_release(&e->m);
    free(e->A); free(e->b); free(e->c); free(e->Q); free(e->Qs); free(e->R); free(e->Wm);
    free(e->Wc); free(e->lower); free(e->upper); free(e->nominals); free(e->x0); free(e->PL0);
    free(e->gate); free(e->u0); free(e->P0d); free(e->par); free(e->par_set); free(e->u_vr); free(e->y_vr); free(e->x_vr); free(e->dx_vr);
    free(e->pr_vr); free(e->pi_vr); free(e->pr_val); free(e->pi_val);
    free(e->U); free(e->Y); free(e->mean); free(e->PL); free(e->means); free(e->covs);
    free(e->outs); free(e->innov); free(e->S); free(e->u_in); free(e->y_in); free(e->x_out);
    free(e->sd_out); free(e->y_out); free(e->sdy_out); free(e->H); free(e->Xfd); free(e->Yfd);
    free(e->hfd); free(e->seed); free(e->m.err_state); free(e->gated);
    free(e);
}

/* sd of the outputs to first order, sqrt(diag(H P H^T)) with H = dh/dx at the posterior
 * mean: by the plant's directional derivatives or central differences, as `fmukf run`. */
static int output_sd(Est *e, int row) {
    fe_model *m = &e->m;
    const int n = e->nx, ny = e->ny, N = 2 * n + 1;
    const double *x = e->means + (size_t)row * n, *P = e->covs + (size_t)row * n * n;
    int i, j, k;
    if (ny == 0) return FE_OK;
    TRY(reals(m, 1, m->u_vr, m->nu, e->U + (size_t)row * e->nu, -1));
    if (e->out_route == 0) {
        TRY(set_time(m, e->tbuf[row]));
        TRY(set_states(m, x, -1));
        for (i = 0; i < n; i++) e->seed[i] = 0.0;
        for (j = 0; j < n; j++) {
            if (j) e->seed[j - 1] = 0.0;
            e->seed[j] = 1.0;
            TRY(directional(m, m->y_vr, ny, m->x_vr, n, e->seed, e->Yfd));
            for (i = 0; i < ny; i++) e->H[i * n + j] = e->Yfd[i];
        }
    } else {
        fd_steps(m, x, e->hfd);
        fd_batch(n, x, e->hfd, e->Xfd);
        TRY(output_batch(m, e->tbuf[row], e->Xfd, N, e->Yfd));
        fd_jacobian(n, ny, e->Yfd, e->hfd, e->H);
    }
    for (i = 0; i < ny; i++) {
        double v = 0.0;
        for (j = 0; j < n; j++)
            for (k = 0; k < n; k++) v += e->H[i * n + j] * P[j * n + k] * e->H[i * n + k];
        e->sdy_out[i] = sqrt(v > 0.0 ? v : 0.0);
    }
    return FE_OK;
}

static void publish(Est *e, int row) {
    int i, n = e->nx;
    for (i = 0; i < n; i++) {
        e->x_out[i] = e->means[(size_t)row * n + i];
        double v = e->covs[(size_t)row * n * n + (size_t)i * n + i];
        e->sd_out[i] = sqrt(v > 0.0 ? v : 0.0);
    }
    memcpy(e->y_out, e->outs + (size_t)row * e->ny, sizeof(double) * e->ny);
    e->nis_out = e->nis[row];
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    char root[4096], path[4400];
    Est *e = calloc(1, sizeof(Est));
    fmi2InstantiateTYPE *p_inst;
    (void)guid; (void)visible;
    if (!e) return NULL;
    e->cb = cb;
    e->logging = logging;
    snprintf(e->name, sizeof e->name, "%s", name ? name : "fmukf");
    if (type != fmi2CoSimulation) {
        logf_(e, fmi2Error, "logStatusError", "the estimator is a Co-Simulation FMU only");
        free(e);
        return NULL;
    }
    if (!resources) { logf_(e, fmi2Error, "logStatusError", "no resource location"); free(e); return NULL; }
    uri_path(resources, root, sizeof root);
    snprintf(path, sizeof path, "%s/filter.cfg", root);
    if (read_config(e, path) || check_config(e, path)) { free_est(e); return NULL; }
#if defined(__APPLE__)
    snprintf(path, sizeof path, "%s/plant/binaries/darwin64/%s.dylib", root, e->plant_id);
#else
    snprintf(path, sizeof path, "%s/plant/binaries/linux64/%s.so", root, e->plant_id);
#endif
#if defined(RTLD_DEEPBIND)
    e->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_DEEPBIND);
#else
    e->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
#endif
    if (!e->lib) {
        logf_(e, fmi2Error, "logStatusError", "cannot load the plant binary %s: %s", path, dlerror());
        free_est(e);
        return NULL;
    }
    p_inst = (fmi2InstantiateTYPE *)sym(e, "fmi2Instantiate");
    e->p_free = (fmi2FreeInstanceTYPE *)sym(e, "fmi2FreeInstance");
    e->p_terminate = (fmi2TerminateTYPE *)sym(e, "fmi2Terminate");
    {
        const char *need[] = {"fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives",
                              "fmi2SetReal", "fmi2GetReal", "fmi2SetupExperiment",
                              "fmi2EnterInitializationMode", "fmi2ExitInitializationMode",
                              "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
                              "fmi2SetInteger"};
        size_t i;
        for (i = 0; i < sizeof need / sizeof need[0]; i++)
            if (!sym(e, need[i])) { free_est(e); return NULL; }
    }
    if (!p_inst || !e->p_free || !e->p_terminate) { free_est(e); return NULL; }
    snprintf(path, sizeof path, "file://%s/plant/resources", root);
    e->plant = p_inst(e->name, fmi2ModelExchange, e->plant_guid, path, cb, fmi2False, logging);
    if (!e->plant) {
        logf_(e, fmi2Error, "logStatusError", "the plant's fmi2Instantiate returned NULL");
        free_est(e);
        return NULL;
    }
    {
        fe_model *m = &e->m;
        m->fmi3 = 0;
        m->nx = e->nx; m->nu = e->nu; m->ny = e->ny;
        m->instance = e->plant;
        m->set_time = dlsym(e->lib, "fmi2SetTime");
        m->set_states = dlsym(e->lib, "fmi2SetContinuousStates");
        m->get_der = dlsym(e->lib, "fmi2GetDerivatives");
        m->set_real = dlsym(e->lib, "fmi2SetReal");
        m->get_real = dlsym(e->lib, "fmi2GetReal");
        m->get_dd = (e->jac_route == 0 || e->out_route == 0)
            ? dlsym(e->lib, "fmi2GetDirectionalDerivative") : NULL;
        m->u_vr = e->u_vr; m->y_vr = e->y_vr; m->x_vr = e->x_vr; m->dx_vr = e->dx_vr;
        m->stages = e->stages;
        m->A = e->A; m->b = e->b; m->c = e->c; m->step = e->step;
        m->lower = e->lower; m->upper = e->upper; m->has_bounds = e->has_bounds;
        m->nominals = e->nominals;
        m->err_state = calloc((size_t)e->nx + 1, sizeof(double));
    }
    {
        int n = e->nx, ny = e->ny, nu = e->nu;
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
        e->u_in = calloc((size_t)nu + 1, sizeof(double));
        e->y_in = calloc((size_t)ny + 1, sizeof(double));
        e->x_out = calloc(n, sizeof(double));
        e->sd_out = calloc(n, sizeof(double));
        e->y_out = calloc((size_t)ny + 1, sizeof(double));
        e->sdy_out = calloc((size_t)ny + 1, sizeof(double));
        e->par = calloc(3 * (size_t)n + ny + 1, sizeof(double));
        e->par_set = calloc(3 * (size_t)n + ny + 1, 1);
        for (int i = 0; i < n; i++) {
            e->par[i] = e->x0[i];
            e->par[n + i] = e->Q[i * n + i];
            e->par[2 * n + i] = e->P0d[i];
        }
        for (int i = 0; i < ny; i++) e->par[3 * n + i] = e->R[i * ny + i];
        e->H = calloc((size_t)ny * n + 1, sizeof(double));
        e->Xfd = calloc((size_t)(2 * n + 1) * n, sizeof(double));
        e->Yfd = calloc((size_t)(2 * n + 1) * ny + 1, sizeof(double));
        e->hfd = calloc(n, sizeof(double));
        e->seed = calloc(n, sizeof(double));
        memcpy(e->u_in, e->u0, sizeof(double) * nu);
        for (int i = 0; i < ny; i++) e->y_in[i] = NAN;
        memcpy(e->x_out, e->x0, sizeof(double) * n);
        for (int i = 0; i < n; i++) {
            double v = e->sqrt_form ? 0.0 : e->PL0[i * n + i];
            if (e->sqrt_form) for (int q = 0; q < n; q++) v += e->PL0[i * n + q] * e->PL0[i * n + q];
            e->sd_out[i] = sqrt(v);
        }
        e->nis_out = NAN;
        for (int i = 0; i < ny; i++) e->y_out[i] = e->sdy_out[i] = NAN;
    }
    return e;
}

void fmi2FreeInstance(fmi2Component c) { free_est((Est *)c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop) {
    Est *e = (Est *)c;
    fmi2SetupExperimentTYPE *f = (fmi2SetupExperimentTYPE *)dlsym(e->lib, "fmi2SetupExperiment");
    fmi2SetRealTYPE *sr = (fmi2SetRealTYPE *)dlsym(e->lib, "fmi2SetReal");
    fmi2SetIntegerTYPE *si = (fmi2SetIntegerTYPE *)dlsym(e->lib, "fmi2SetInteger");
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    e->t0 = start;
    if (e->npr && sr(e->plant, e->pr_vr, (size_t)e->npr, e->pr_val) > fmi2Warning) return fmi2Error;
    for (int i = 0; i < e->npi; i++) {
        fmi2Integer v = (fmi2Integer)e->pi_val[i];
        if (si(e->plant, e->pi_vr + i, 1, &v) > fmi2Warning) return fmi2Error;
    }
    return f(e->plant, fmi2False, 0.0, start, fmi2False, 0.0) > fmi2Warning ? fmi2Error : fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Est *e = (Est *)c;
    fmi2EnterInitializationModeTYPE *f = dlsym(e->lib, "fmi2EnterInitializationMode");
    return f(e->plant) > fmi2Warning ? fmi2Error : fmi2OK;
}

/* The parameters the host set replace the spec's diagonal entries (Q^(1/2) and the
 * factor of P0 follow); untouched entries keep the spec's numbers bit for bit. */
static int apply_parameters(Est *e) {
    const int n = e->nx, ny = e->ny;
    static const char *what[] = {"init", "Q", "P0", "R"};
    int i;
    for (i = 0; i < 3 * n + ny; i++) {
        const double v = e->par[i];
        const int g = i < 3 * n ? i / n : 3;
        if (!e->par_set[i]) continue;
        if (!isfinite(v) || (g == 1 && v < 0.0) || (g >= 2 && !(v > 0.0))) {
            logf_(e, fmi2Error, "logStatusError", "parameter %s[%d] (value reference %d) = %g: "
                  "must be a %s number", what[g], g == 3 ? i - 3 * n : i % n,
                  e->nu + 3 * ny + 2 * n + 1 + i, v,
                  g == 0 ? "finite" : g == 1 ? "non-negative" : "positive");
            return 1;
        }
    }
    for (i = 0; i < n; i++) {
        if (e->par_set[i]) e->x0[i] = e->par[i];
        if (e->par_set[n + i]) {
            e->Q[i * n + i] = e->par[n + i];
            e->Qs[i * n + i] = sqrt(e->par[n + i]);
        }
        if (e->par_set[2 * n + i])
            e->PL0[i * n + i] = e->sqrt_form ? sqrt(e->par[2 * n + i]) : e->par[2 * n + i];
    }
    for (i = 0; i < ny; i++)
        if (e->par_set[3 * n + i]) e->R[i * ny + i] = e->par[3 * n + i];
    return 0;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Est *e = (Est *)c;
    fmi2ExitInitializationModeTYPE *f = dlsym(e->lib, "fmi2ExitInitializationMode");
    fmi2NewDiscreteStatesTYPE *nds = dlsym(e->lib, "fmi2NewDiscreteStates");
    fmi2EnterContinuousTimeModeTYPE *ect = dlsym(e->lib, "fmi2EnterContinuousTimeMode");
    fmi2EventInfo info;
    int k;
    if (apply_parameters(e)) return fmi2Error;
    if (f(e->plant) > fmi2Warning) return fmi2Error;
    e->initialized = 1;
    info.newDiscreteStatesNeeded = fmi2True;
    for (k = 0; k < 1000 && info.newDiscreteStatesNeeded; k++)
        if (nds(e->plant, &info) > fmi2Warning) return fmi2Error;
    if (ect(e->plant) > fmi2Warning) return fmi2Error;
    memcpy(e->mean, e->x0, sizeof(double) * e->nx);
    memcpy(e->PL, e->PL0, sizeof(double) * e->nx * e->nx);
    e->j = 0;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    Est *e = (Est *)c;
    logf_(e, fmi2Error, "logStatusError", "fmi2Reset is not supported; instantiate anew");
    return fmi2Error;
}

/* ---- the filter ------------------------------------------------------------------ */

static const char *fmi_name(int fn) {
    static const char *names[] = {"fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives",
                                  "fmi2SetReal", "fmi2GetReal", "fmi2GetDirectionalDerivative"};
    return fn >= 0 && fn < 6 ? names[fn] : "?";
}

/* One filter sample at time s; measured: use the measurement inputs (else none). */
static fmi2Status failure(Est *e, double s) {
    if (e->m.err_kind == FE_FMI)
        logf_(e, fmi2Error, "logStatusError", "t = %.15g: the plant's %s returned status %d",
              e->m.err_time, fmi_name(e->m.err_fn), e->m.err_status);
    else if (e->m.err_kind == FE_NOMEM)
        logf_(e, fmi2Error, "logStatusError", "t = %.15g: out of memory", s);
    else
        logf_(e, fmi2Error, "logStatusError", "t = %.15g: the covariance lost positive "
              "definiteness or the state became non-finite", s);
    return fmi2Error;
}

static fmi2Status sample(Est *e, double s, int measured) {
    int ny = e->ny, nu = e->nu, k0, done;
    int row = e->j == 0 ? 0 : 1;
    e->tbuf[row] = s;
    memcpy(e->U + (size_t)row * nu, e->u_in, sizeof(double) * nu);
    for (int i = 0; i < ny; i++) e->Y[(size_t)row * ny + i] = measured ? e->y_in[i] : NAN;
    k0 = row;
    done = fe_run(&e->m, e->kind, e->sqrt_form, k0, row + 1, e->tbuf, e->U, e->Y, e->Wm, e->Wc,
                  e->gamma, e->Q, e->Qs, e->R, e->joseph, e->jac_route, e->out_route, e->mean,
                  e->PL, e->means, e->covs, e->outs, e->innov, e->S, e->nis, e->dof, e->loglik,
                  NULL, e->has_gate ? e->gate : NULL, e->gated, e->joint);
    if (done != row + 1) return failure(e, s);
    e->m.err_kind = FE_OK;
    if (output_sd(e, row)) return failure(e, s);
    publish(e, row);
    if (row == 1) {   /* the sample done becomes row 0 */
        e->tbuf[0] = e->tbuf[1];
        memcpy(e->U, e->U + nu, sizeof(double) * nu);
    }
    e->j++;
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    Est *e = (Est *)c;
    const double tol = 1e-9 * e->period;
    (void)no_prior;
    if (!e->initialized) {
        logf_(e, fmi2Error, "logStatusError", "fmi2DoStep before fmi2ExitInitializationMode");
        return fmi2Error;
    }
    for (;;) {
        double s = e->t0 + (double)e->j * e->period;
        int at_start = fabs(s - t) <= tol;
        if (at_start) s = t;
        if (s >= t + h - tol) break;
        if (s < t - tol) {
            logf_(e, fmi2Error, "logStatusError", "doStep at t = %.15g skips the filter sample "
                  "at %.15g (communication points must not jump over a sample)", t, s);
            return fmi2Error;
        }
        if (sample(e, s, at_start) != fmi2OK) return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

/* ---- variables: 0.. inputs u, then measurements, then x, sd, y estimates, y sd, nis ---- */

static double *slot(Est *e, fmi2ValueReference vr, int *writable) {
    unsigned nu = e->nu, ny = e->ny, nx = e->nx;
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
    {   /* parameters: init, Q, P0 per state, R per output, where the spec exposes them */
        const unsigned g = vr < 3 * nx ? vr / nx : 3;
        const int on[] = {e->par_init, e->par_Q, e->par_P0, e->par_R};
        if (vr < 3 * nx + ny && on[g]) {
            *writable = e->initialized ? 0 : 2;
            return e->par + vr;
        }
    }
    return NULL;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Est *e = (Est *)c;
    int w;
    for (size_t i = 0; i < n; i++) {
        double *p = slot(e, vr[i], &w);
        if (!p) { logf_(e, fmi2Error, "logStatusError", "no variable %u", vr[i]); return fmi2Error; }
        v[i] = *p;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Est *e = (Est *)c;
    int w;
    for (size_t i = 0; i < n; i++) {
        double *p = slot(e, vr[i], &w);
        if (!p || !w) {
            logf_(e, fmi2Error, "logStatusError", "variable %u cannot be set%s", vr[i],
                  p ? " now (parameters: before fmi2ExitInitializationMode)" : "");
            return fmi2Error;
        }
        *p = v[i];
        if (w == 2) e->par_set[p - e->par] = 1;
    }
    return fmi2OK;
}

static fmi2Status none(Est *e, const char *what, size_t n) {
    if (n == 0) return fmi2OK;
    logf_(e, fmi2Error, "logStatusError", "the estimator has no %s variables", what);
    return fmi2Error;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    (void)vr; (void)v; return none((Est *)c, "Integer", n);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    (void)vr; (void)v; return none((Est *)c, "Integer", n);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)vr; (void)v; return none((Est *)c, "Boolean", n);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)vr; (void)v; return none((Est *)c, "Boolean", n);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)vr; (void)v; return none((Est *)c, "String", n);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)vr; (void)v; return none((Est *)c, "String", n);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)n; (void)cats;
    ((Est *)c)->logging = on;
    return fmi2OK;
}

/* ---- FMU state: the filter's estimate and its sample counter (the plant holds none
 * between samples: the core sets its time and states before every call) ---- */

typedef struct { long j; double t0, tbuf[2], *U, *mean, *PL, *out; } Saved;

static size_t out_len(Est *e) { return 2 * (size_t)e->nx + 2 * (size_t)e->ny + 1; }

static void save_to(Est *e, Saved *s) {
    size_t n = e->nx;
    s->j = e->j; s->t0 = e->t0; s->tbuf[0] = e->tbuf[0]; s->tbuf[1] = e->tbuf[1];
    memcpy(s->U, e->U, sizeof(double) * 2 * e->nu);
    memcpy(s->mean, e->mean, sizeof(double) * n);
    memcpy(s->PL, e->PL, sizeof(double) * n * n);
    memcpy(s->out, e->x_out, sizeof(double) * n);
    memcpy(s->out + n, e->sd_out, sizeof(double) * n);
    memcpy(s->out + 2 * n, e->y_out, sizeof(double) * e->ny);
    memcpy(s->out + 2 * n + e->ny, e->sdy_out, sizeof(double) * e->ny);
    s->out[2 * n + 2 * e->ny] = e->nis_out;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Est *e = (Est *)c;
    Saved *s = *state ? (Saved *)*state : calloc(1, sizeof(Saved));
    if (!s) return fmi2Error;
    if (!*state) {
        s->U = calloc(2 * (size_t)e->nu + 1, sizeof(double));
        s->mean = calloc(e->nx, sizeof(double));
        s->PL = calloc((size_t)e->nx * e->nx, sizeof(double));
        s->out = calloc(out_len(e), sizeof(double));
    }
    save_to(e, s);
    *state = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    Est *e = (Est *)c;
    Saved *s = (Saved *)state;
    size_t n = e->nx;
    if (!s) return fmi2Error;
    e->j = s->j; e->t0 = s->t0; e->tbuf[0] = s->tbuf[0]; e->tbuf[1] = s->tbuf[1];
    memcpy(e->U, s->U, sizeof(double) * 2 * e->nu);
    memcpy(e->mean, s->mean, sizeof(double) * n);
    memcpy(e->PL, s->PL, sizeof(double) * n * n);
    memcpy(e->x_out, s->out, sizeof(double) * n);
    memcpy(e->sd_out, s->out + n, sizeof(double) * n);
    memcpy(e->y_out, s->out + 2 * n, sizeof(double) * e->ny);
    memcpy(e->sdy_out, s->out + 2 * n + e->ny, sizeof(double) * e->ny);
    e->nis_out = s->out[2 * n + 2 * e->ny];
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Saved *s = state ? (Saved *)*state : NULL;
    (void)c;
    if (s) { free(s->U); free(s->mean); free(s->PL); free(s->out); free(s); *state = NULL; }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    Est *e = (Est *)c;
    (void)state;
    *size = sizeof(double) * (4 + 2 * (size_t)e->nu + e->nx + (size_t)e->nx * e->nx + out_len(e));
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte data[], size_t size) {
    Est *e = (Est *)c;
    Saved *s = (Saved *)state;
    double *d = (double *)(void *)data, *p;
    size_t need;
    fmi2SerializedFMUstateSize(c, state, &need);
    if (size < need) return fmi2Error;
    p = malloc(need);
    if (!p) return fmi2Error;
    p[0] = (double)s->j; p[1] = s->t0; p[2] = s->tbuf[0]; p[3] = s->tbuf[1];
    d = p + 4;
    memcpy(d, s->U, sizeof(double) * 2 * e->nu); d += 2 * e->nu;
    memcpy(d, s->mean, sizeof(double) * e->nx); d += e->nx;
    memcpy(d, s->PL, sizeof(double) * e->nx * e->nx); d += (size_t)e->nx * e->nx;
    memcpy(d, s->out, sizeof(double) * out_len(e));
    memcpy(data, p, need);
    free(p);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte data[], size_t size,
                                   fmi2FMUstate *state) {
    Est *e = (Est *)c;
    size_t need;
    double *p, *d;
    Saved *s = NULL;
    fmi2SerializedFMUstateSize(c, NULL, &need);
    if (size < need) return fmi2Error;
    p = malloc(need);
    if (!p) return fmi2Error;
    memcpy(p, data, need);
    *state = NULL;
    if (fmi2GetFMUstate(c, (fmi2FMUstate *)&s) != fmi2OK) { free(p); return fmi2Error; }
    s->j = (long)p[0]; s->t0 = p[1]; s->tbuf[0] = p[2]; s->tbuf[1] = p[3];
    d = p + 4;
    memcpy(s->U, d, sizeof(double) * 2 * e->nu); d += 2 * e->nu;
    memcpy(s->mean, d, sizeof(double) * e->nx); d += e->nx;
    memcpy(s->PL, d, sizeof(double) * e->nx * e->nx); d += (size_t)e->nx * e->nx;
    memcpy(s->out, d, sizeof(double) * out_len(e));
    free(p);
    *state = s;
    return fmi2OK;
}

/* ---- not provided ---- */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t na,
                                        const fmi2ValueReference b[], size_t nb,
                                        const fmi2Real dv[], fmi2Real out[]) {
    (void)a; (void)na; (void)b; (void)nb; (void)dv; (void)out;
    logf_((Est *)c, fmi2Error, "logStatusError", "no directional derivatives");
    return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer o[], const fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v;
    logf_((Est *)c, fmi2Error, "logStatusError", "no input derivatives");
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer o[], fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v;
    logf_((Est *)c, fmi2Error, "logStatusError", "no output derivatives");
    return fmi2Error;
}
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)c; (void)s; *v = fmi2OK; return fmi2OK;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    Est *e = (Est *)c;
    (void)s;
    *v = e->t0 + (double)e->j * e->period;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)c; (void)s; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    (void)c; (void)s; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)c; (void)s; (void)v; return fmi2Discard;
}
