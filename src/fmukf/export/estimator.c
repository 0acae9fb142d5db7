/*
 * fmukf's exported estimator, independent of the FMI version it is exported as: the
 * filter-driving code shared by the FMI 2 (cs_fmi2.c) and FMI 3 (cs_fmi3.c) Co-Simulation
 * wrappers, which include this file and add only their FMI face.
 *
 * est_new reads resources/filter.cfg (the spec's numbers, written by fmukf.export with 17
 * significant digits), dlopens the nested plant FMU's binary from resources/plant/,
 * instantiates the plant in Model Exchange (FMI 2 or FMI 3, as filter.cfg says) and binds
 * the compiled core (fmukf/engine, compiled into this same library) to it.
 *
 * est_do_step(t, h) runs the filter at each filter sample s_j = t0 + j T in [t, t + h): the
 * sample at t updates with the measurement inputs as set (NaN = not measured); samples
 * inside the step only predict (the host holds one measurement per step). Each predict
 * holds the input of the previous sample, as `fmukf run` does. The outputs are the
 * posterior at the last sample done.
 *
 * Statuses are FMI's numbers, the same in FMI 2 and 3: EST_OK 0, EST_WARNING 1,
 * EST_DISCARD 2, EST_ERROR 3. Messages go to the wrapper's logger (est_log_fn).
 */
#define _GNU_SOURCE
#include <ctype.h>
#include <errno.h>
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

#include "ekf.h"
#include "engine.h"
#include "fmu_calls.h"
#include "parameters.h"
#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#define EST_OK 0
#define EST_WARNING 1
#define EST_DISCARD 2
#define EST_ERROR 3

/* The wrapper's logger: status in FMI numbers, the message formatted. */
typedef void est_log_fn(void *env, int status, const char *category, const char *message);

typedef struct {
    /* configuration */
    int nx, nu, ny, kind, sqrt_form, joseph, jac_route, out_route, joint, has_gate;
    double period, *A, *b, *c, step, *Q, *Qs, *R, *Wm, *Wc, gamma, *lower, *upper, *nominals;
    double *x0, *PL0, *gate, *u0;
    unsigned *u_vr, *y_vr, *x_vr, *dx_vr, *pr_vr, *pi_vr;
    double *pr_val, *pi_val;
    int npr, npi, has_bounds, stages, par_init, par_Q, par_P0, par_R, plant_fmi;
    double *P0d;              /* diagonal of P0 */
    /* estimated parameters: the last np of the nx filter states, each an unconstrained
     * zeta with theta = g(zeta) (fe_model's p_kind); the spec's physical init, P0, Q */
    int np;
    unsigned *p_vr, *p_kind;
    double *p_min, *p_max, *p_init, *p_P0, *p_Q, *p_force, *p_lo, *p_hi;
    char plant_id[512], plant_guid[512], plant_binary[1024], token[512];
#define MAX_KEYS 128
    char got_key[MAX_KEYS][64];   /* the keys read (as long as read_config's) and how many */
    int got_n[MAX_KEYS], n_got;   /* numbers each held */
    char bad_key[64];             /* the first key holding a count or reference out of range */
    /* the spec's x0, Q, Q^(1/2), P0 (or its factor) and R with the parameters the host set */
    double *t_x0, *t_Q, *t_Qs, *t_PL0, *t_R;
    /* plant */
    void *lib, *plant;
    int plant_live;           /* the plant entered initialization (may be terminated) */
    fmi2CallbackFunctions plant_cb;   /* an FMI 2 plant's callbacks (must outlive it) */
    fe_model m;
    /* host */
    est_log_fn *log;
    void *log_env;
    char name[256];
    int logging, initialized;
    /* the log categories the model description declares (filter.cfg's log_categories),
     * whether each is logged, and whether the host named the ones to log (then a category
     * not declared is not logged either) */
    char *cat_buf, **cat_name;
    unsigned char *cat_on;
    int n_cat, cat_named;
    /* the tunable parameters init, Q, P0 (per state), R (per output) and which were set */
    double *par;
    unsigned char *par_set;
    /* filter state: the last sample (row 0) and the next (row 1) */
    double t0, tbuf[2], *U, *Y, *mean, *PL, t_comm;
    double *means, *covs, *outs, *innov, *S, nis[2], loglik[2];
    int dof[2];
    unsigned char *gated;
    long j;            /* samples done */
    double *u_in, *y_in;   /* the exported FMU's inputs as set */
    double *x_out, *sd_out, *y_out, *sdy_out, nis_out;
    double *H, *Xfd, *Yfd, *hfd, *seed;   /* scratch of the output sd */
} Est;

/* The message fmt / ap to the wrapper's logger, whole: formatted on the stack, or on the
 * heap where it is longer (a path may take 4095 bytes, and the reason follows it); cut to
 * the stack's 1024 bytes only when out of memory. */
static void log_v(Est *e, int s, const char *category, const char *fmt, va_list ap) {
    char small[1024], *buf = small;
    va_list again;
    int n;
    small[0] = 0;
    va_copy(again, ap);
    n = vsnprintf(small, sizeof small, fmt, ap);
    if (n >= (int)sizeof small && (buf = malloc((size_t)n + 1)) != NULL)
        vsnprintf(buf, (size_t)n + 1, fmt, again);
    else
        buf = small;
    va_end(again);
    e->log(e->log_env, s, category, buf);
    if (buf != small) free(buf);
}

/* Whether messages of `category` are logged (est_debug_logging). */
static int category_on(const Est *e, const char *category) {
    for (int i = 0; i < e->n_cat; i++)
        if (!strcmp(e->cat_name[i], category)) return e->cat_on[i];
    return !e->cat_named;
}

static void est_log(Est *e, int s, const char *fmt, ...) {
    const char *category = s == EST_DISCARD ? "logStatusDiscard" : "logStatusError";
    va_list ap;
    if (!e->log || (s == EST_OK && !e->logging) || !category_on(e, category)) return;
    va_start(ap, fmt);
    log_v(e, s, category, fmt, ap);
    va_end(ap);
}

/* fmi2SetDebugLogging / fmi3SetDebugLogging (FMI 2.0 section 2.1.5, FMI 3.0 section 3.2.1):
 * with no categories, debug messages on or off and every category logged again; with
 * categories and on, only those logged (debug messages among them); with categories and
 * off, those no longer logged. A name the model description does not declare is an error
 * naming it, which changes nothing; `call` names the host's call in messages. */
static int est_debug_logging(Est *e, int on, size_t n, const char *const cats[],
                             const char *call) {
    size_t i;
    int k;
    if (n && !cats) {
        est_log(e, EST_ERROR, "%s: the categories array is NULL with %zu categories", call, n);
        return EST_ERROR;
    }
    for (i = 0; i < n; i++) {
        for (k = 0; cats[i] && k < e->n_cat; k++)
            if (!strcmp(e->cat_name[k], cats[i])) break;
        if (!cats[i] || k == e->n_cat) {
            est_log(e, EST_ERROR, "%s: log category %s%s%s is not one the model description "
                    "declares", call, cats[i] ? "'" : "", cats[i] ? cats[i] : "NULL",
                    cats[i] ? "'" : "");
            return EST_ERROR;
        }
    }
    if (n == 0 || on) {
        e->logging = on;
        e->cat_named = n > 0;
        for (k = 0; k < e->n_cat; k++) e->cat_on[k] = n == 0;
    }
    for (i = 0; i < n; i++)
        for (k = 0; k < e->n_cat; k++)
            if (!strcmp(e->cat_name[k], cats[i])) e->cat_on[k] = (unsigned char)(on != 0);
    return EST_OK;
}

/* ---- the plant's messages, to the wrapper's logger ---------------------------------- */

static void plant_logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status s,
                          fmi2String category, fmi2String fmt, ...) {
    Est *e = (Est *)env;
    va_list ap;
    (void)name;
    if (!e->log || !fmt || (s == fmi2OK && !e->logging)
        || !category_on(e, category ? category : "")) return;
    va_start(ap, fmt);
    log_v(e, (int)s, category ? category : "", fmt, ap);
    va_end(ap);
}

static void plant_logger3(fmi3InstanceEnvironment env, fmi3Status s, fmi3String category,
                          fmi3String message) {
    Est *e = (Est *)env;
    if (!e->log || (s == fmi3OK && !e->logging) || !category_on(e, category ? category : ""))
        return;
    e->log(e->log_env, (int)s, category ? category : "", message ? message : "");
}

/* ---- the configuration file ------------------------------------------------ */

/* The numbers of one item's line; NULL when out of memory. */
static double *numbers(char *rest, int *count) {
    int cap = 16, n = 0;
    double *v = malloc(sizeof(double) * cap);
    char *p = rest, *end;
    *count = 0;
    if (!v) return NULL;
    for (;;) {
        double d = strtod(p, &end);
        if (end == p) break;
        if (n == cap) {
            double *w = cap < (1 << 28) ? realloc(v, sizeof(double) * 2 * (size_t)cap) : NULL;
            if (!w) { free(v); return NULL; }
            v = w;
            cap *= 2;
        }
        v[n++] = d;
        p = end;
    }
    *count = n;
    return v;
}

/* A count, flag or value reference read as a double: a whole number in [lo, hi]. */
static int whole_in(double d, double lo, double hi) {
    return d >= lo && d <= hi && d == floor(d);
}

/* Value references; NULL (the key noted in bad_key) when one is not a whole number in
 * [0, 2^32 - 1], or out of memory. */
static unsigned *refs(Est *e, const char *key, const double *v, int n) {
    unsigned *r = malloc(sizeof(unsigned) * ((size_t)n + 1));
    int i;
    if (!r) return NULL;
    for (i = 0; i < n; i++) {
        if (!whole_in(v[i], 0.0, 4294967295.0)) {
            if (!e->bad_key[0]) snprintf(e->bad_key, sizeof e->bad_key, "%s", key);
            free(r);
            return NULL;
        }
        r[i] = (unsigned)v[i];
    }
    return r;
}

static int hex_digit(char ch);

/* The names of log_categories, each percent-escaped (%XX, as fmukf.export writes them;
 * whitespace separates them): 0, else 1 (out of memory). */
static int read_categories(Est *e, const char *text) {
    const size_t len = strlen(text);
    size_t k = 0;
    int n = 0;
    free(e->cat_buf); free(e->cat_name); free(e->cat_on);
    e->cat_buf = malloc(len + 1);                      /* each name and its NUL */
    e->cat_name = malloc(sizeof(char *) * (len / 2 + 1));
    e->cat_on = malloc(len / 2 + 1);
    if (!e->cat_buf || !e->cat_name || !e->cat_on) return 1;
    for (const char *p = text;;) {
        while (*p && isspace((unsigned char)*p)) p++;
        if (!*p) break;
        e->cat_name[n] = e->cat_buf + k;
        e->cat_on[n++] = 1;
        for (; *p && !isspace((unsigned char)*p); p++) {
            const int hi = *p == '%' ? hex_digit(p[1]) : -1, lo = hi < 0 ? -1 : hex_digit(p[2]);
            if (lo >= 0 && (hi || lo)) {
                e->cat_buf[k++] = (char)(16 * hi + lo);
                p += 2;
            } else {
                e->cat_buf[k++] = *p;
            }
        }
        e->cat_buf[k++] = 0;
    }
    e->n_cat = n;
    return 0;
}

/* Each line "key numbers..." (or "key text" for the plant's names and the token), of any
 * length; 0 when read, else logged: an item given twice, more than MAX_KEYS items, out of
 * memory. What the items hold is check_config's. */
static int read_config(Est *e, const char *path) {
    FILE *f = fopen(path, "r");
    char *line = NULL, key[64];
    size_t cap = 0;
    int n, off, k;
    long lineno = 0;
    if (!f) {
        est_log(e, EST_ERROR, "cannot open %s: %s", path, strerror(errno));
        return 1;
    }
    while (getline(&line, &cap, f) != -1) {
        lineno++;
        if (sscanf(line, "%63s %n", key, &off) < 1 || key[0] == '#') continue;
        for (k = 0; k < e->n_got; k++)
            if (!strcmp(e->got_key[k], key)) break;
        if (k < e->n_got) {
            est_log(e, EST_ERROR, "%s: line %ld: item %s is given twice", path, lineno, key);
            goto fail;
        }
        if (e->n_got == MAX_KEYS) {
            est_log(e, EST_ERROR, "%s: line %ld: more than %d items", path, lineno, MAX_KEYS);
            goto fail;
        }
        snprintf(e->got_key[e->n_got], sizeof e->got_key[0], "%s", key);
        e->got_n[e->n_got++] = 1;
        if (!strcmp(key, "plant_id")) { sscanf(line + off, "%511s", e->plant_id); continue; }
        if (!strcmp(key, "plant_guid") || !strcmp(key, "token")) {
            /* the rest of the line: a token may hold spaces */
            sscanf(line + off, "%511[^\r\n]", key[0] == 't' ? e->token : e->plant_guid);
            continue;
        }
        if (!strcmp(key, "plant_binary")) { sscanf(line + off, "%1023s", e->plant_binary); continue; }
        if (!strcmp(key, "log_categories")) {
            if (read_categories(e, line + off)) {
                est_log(e, EST_ERROR, "%s: out of memory", path);
                goto fail;
            }
            continue;
        }
        double *v = numbers(line + off, &n);
        if (!v) { est_log(e, EST_ERROR, "%s: out of memory", path); goto fail; }
        e->got_n[e->n_got - 1] = n;
#define ARR(name) if (!strcmp(key, #name)) { e->name = v; continue; }
#define INT(name) if (!strcmp(key, #name)) {                                            \
            if (n && whole_in(v[0], -1e6, 1e6)) e->name = (int)v[0];                      \
            else if (n && !e->bad_key[0]) snprintf(e->bad_key, sizeof e->bad_key, "%s", key); \
            free(v); continue; }
#define DBL(name) if (!strcmp(key, #name)) { if (n) e->name = v[0]; free(v); continue; }
#define REF(name) if (!strcmp(key, #name)) {                                            \
            e->name = refs(e, key, v, n); free(v);                                        \
            if (!e->name && !e->bad_key[0]) { est_log(e, EST_ERROR, "%s: out of memory", path); goto fail; } \
            continue; }
        INT(nx) INT(nu) INT(ny) INT(kind) INT(sqrt_form) INT(joseph) INT(jac_route)
        INT(out_route) INT(stages) INT(par_init) INT(par_Q) INT(par_P0) INT(par_R) INT(joint)
        INT(has_gate) INT(has_bounds) INT(npr) INT(npi) INT(plant_fmi) INT(np)
        DBL(period) DBL(step) DBL(gamma)
        ARR(A) ARR(b) ARR(c) ARR(Q) ARR(Qs) ARR(R) ARR(Wm) ARR(Wc) ARR(lower) ARR(upper)
        ARR(nominals) ARR(P0d) ARR(x0) ARR(PL0) ARR(gate) ARR(u0) ARR(pr_val) ARR(pi_val)
        ARR(p_min) ARR(p_max) ARR(p_init) ARR(p_P0) ARR(p_Q)
        REF(u_vr) REF(y_vr) REF(x_vr) REF(dx_vr) REF(pr_vr) REF(pi_vr) REF(p_vr) REF(p_kind)
#undef ARR
#undef INT
#undef DBL
#undef REF
        free(v);
    }
    if (ferror(f)) {
        est_log(e, EST_ERROR, "%s: cannot read line %ld", path, lineno + 1);
        goto fail;
    }
    fclose(f);
    free(line);
    return 0;
fail:
    fclose(f);
    free(line);
    return 1;
}

/* The counts in range (the sizes that follow from them cannot overflow): 0, else logged. */
#define MAX_DIM 10000
static int check_counts(Est *e, const char *path) {
    const struct { const char *key; int v, lo, hi; } count[] = {
        {"nx", e->nx, 1, MAX_DIM}, {"nu", e->nu, 0, MAX_DIM}, {"ny", e->ny, 0, MAX_DIM},
        {"np", e->np, 0, e->nx - 1}, {"stages", e->stages, 1, 64},
        {"npr", e->npr, 0, 1000000}, {"npi", e->npi, 0, 1000000},
        {"kind", e->kind, 0, 1}, {"plant_fmi", e->plant_fmi, 2, 3},
    };
    size_t i;
    if (e->bad_key[0]) {
        est_log(e, EST_ERROR, "%s: item %s holds a number that is not a whole number in its "
                "range", path, e->bad_key);
        return 1;
    }
    for (i = 0; i < sizeof count / sizeof count[0]; i++)
        if (count[i].v < count[i].lo || count[i].v > count[i].hi) {
            est_log(e, EST_ERROR, "%s: item %s is %d (must be %d to %d)", path, count[i].key,
                    count[i].v, count[i].lo, count[i].hi);
            return 1;
        }
    return 0;
}

/* Every item the filter needs, with its length: 0 when all are there, else logged. */
static int check_config(Est *e, const char *path) {
    if (check_counts(e, path)) return 1;
    const int n = e->nx, nu = e->nu, ny = e->ny, st = e->stages, np_ = e->np;
    const struct { const char *key; int len; } need[] = {
        {"nx", 1}, {"ny", 1}, {"nu", 1}, {"stages", 1}, {"period", 1}, {"step", 1},
        {"plant_fmi", 1},
        {"A", st * st}, {"b", st}, {"c", st}, {"Q", n * n}, {"Qs", n * n}, {"R", ny * ny},
        {"lower", n}, {"upper", n}, {"nominals", n}, {"P0d", n}, {"x0", n}, {"PL0", n * n},
        {"u0", nu}, {"u_vr", nu}, {"y_vr", ny}, {"x_vr", n - np_}, {"dx_vr", n - np_},
        {"np", 1}, {"p_vr", np_}, {"p_kind", np_}, {"p_min", np_}, {"p_max", np_},
        {"p_init", np_}, {"p_P0", np_}, {"p_Q", np_},
        {"Wm", e->kind == 0 ? 2 * n + 1 : 1}, {"Wc", e->kind == 0 ? 2 * n + 1 : 1},
        {"pr_vr", e->npr}, {"pr_val", e->npr}, {"pi_vr", e->npi}, {"pi_val", e->npi},
        {"gate", e->has_gate ? (e->joint ? ny + ny * ny : ny) : 0},
    };
    size_t i;
    int k;
    if (!e->plant_id[0] || !e->plant_guid[0] || !e->plant_binary[0] || !e->token[0] || n < 1
        || st < 1 || !(e->period > 0.0) || !isfinite(e->period) || !isfinite(e->step)
        || np_ < 0 || np_ >= n) {
        est_log(e, EST_ERROR, "%s: no plant, token, states, tableau or period", path);
        return 1;
    }
    for (i = 0; i < sizeof need / sizeof need[0]; i++) {
        for (k = 0; k < e->n_got; k++)
            if (!strcmp(e->got_key[k], need[i].key)) break;
        if (k == e->n_got || e->got_n[k] < need[i].len) {
            est_log(e, EST_ERROR, "%s: item %s %s (needs %d numbers)", path,
                    need[i].key, k == e->n_got ? "is missing" : "is too short", need[i].len);
            return 1;
        }
    }
    for (k = 0; k < np_; k++)
        if (e->p_kind[k] > FE_P_LOGIT) {
            est_log(e, EST_ERROR, "%s: item p_kind holds %u (must be 0 to %d)", path,
                    e->p_kind[k], FE_P_LOGIT);
            return 1;
        }
    return 0;
}

/* ---- the plant's functions, FMI 2 or FMI 3 ------------------------------------------- */

static void *sym(Est *e, const char *name) {
    void *p = dlsym(e->lib, name);
    if (!p) est_log(e, EST_ERROR, "the plant binary lacks %s", name);
    return p;
}

/* The plant function `name` of the plant's FMI version ("%s" gets "fmi2" or "fmi3"). */
static void *plant_fn(Est *e, const char *name2, const char *name3) {
    return dlsym(e->lib, e->plant_fmi == 3 ? name3 : name2);
}

static int plant_bad(int status) { return status > EST_WARNING; }

static int plant_reset(Est *e) {
    void *f = plant_fn(e, "fmi2Reset", "fmi3Reset");
    return e->plant_fmi == 3 ? ((fmi3ResetTYPE *)f)(e->plant) : ((fmi2ResetTYPE *)f)(e->plant);
}

static int plant_set_parameters(Est *e) {
    int i;
    if (e->plant_fmi == 3) {
        fmi3SetFloat64TYPE *sr = plant_fn(e, "", "fmi3SetFloat64");
        fmi3SetInt32TYPE *si = plant_fn(e, "", "fmi3SetInt32");
        if (e->npr && plant_bad(sr(e->plant, e->pr_vr, (size_t)e->npr, e->pr_val,
                                   (size_t)e->npr))) return 1;
        for (i = 0; i < e->npi; i++) {
            fmi3Int32 v = (fmi3Int32)e->pi_val[i];
            if (plant_bad(si(e->plant, e->pi_vr + i, 1, &v, 1))) return 1;
        }
    } else {
        fmi2SetRealTYPE *sr = plant_fn(e, "fmi2SetReal", "");
        fmi2SetIntegerTYPE *si = plant_fn(e, "fmi2SetInteger", "");
        if (e->npr && plant_bad(sr(e->plant, e->pr_vr, (size_t)e->npr, e->pr_val))) return 1;
        for (i = 0; i < e->npi; i++) {
            fmi2Integer v = (fmi2Integer)e->pi_val[i];
            if (plant_bad(si(e->plant, e->pi_vr + i, 1, &v))) return 1;
        }
    }
    return 0;
}

static int plant_enter_init(Est *e, double start) {
    if (e->plant_fmi == 3) {
        fmi3EnterInitializationModeTYPE *f = plant_fn(e, "", "fmi3EnterInitializationMode");
        return plant_bad(f(e->plant, fmi3False, 0.0, start, fmi3False, 0.0));
    } else {
        fmi2SetupExperimentTYPE *setup = plant_fn(e, "fmi2SetupExperiment", "");
        fmi2EnterInitializationModeTYPE *f = plant_fn(e, "fmi2EnterInitializationMode", "");
        return plant_bad(setup(e->plant, fmi2False, 0.0, start, fmi2False, 0.0))
            || plant_bad(f(e->plant));
    }
}

static int events_unsettled(Est *e, const char *what) {
    est_log(e, EST_ERROR, "the plant's event iteration at initialization %s", what);
    return 1;
}

/* Leave initialization, iterate the events at the start, enter continuous-time mode. */
static int plant_exit_init(Est *e) {
    int k;
    if (e->plant_fmi == 3) {
        fmi3ExitInitializationModeTYPE *f = plant_fn(e, "", "fmi3ExitInitializationMode");
        fmi3UpdateDiscreteStatesTYPE *uds = plant_fn(e, "", "fmi3UpdateDiscreteStates");
        fmi3EnterContinuousTimeModeTYPE *ect = plant_fn(e, "", "fmi3EnterContinuousTimeMode");
        fmi3Boolean again = fmi3True, terminate, nominals, values, next_defined;
        fmi3Float64 next;
        if (plant_bad(f(e->plant))) return 1;
        for (k = 0; k < 1000 && again; k++) {
            if (plant_bad(uds(e->plant, &again, &terminate, &nominals, &values, &next_defined,
                              &next))) return 1;
            if (terminate) return events_unsettled(e, "asked to terminate");
        }
        if (again) return events_unsettled(e, "iterated 1000 times");
        return plant_bad(ect(e->plant));
    } else {
        fmi2ExitInitializationModeTYPE *f = plant_fn(e, "fmi2ExitInitializationMode", "");
        fmi2NewDiscreteStatesTYPE *nds = plant_fn(e, "fmi2NewDiscreteStates", "");
        fmi2EnterContinuousTimeModeTYPE *ect = plant_fn(e, "fmi2EnterContinuousTimeMode", "");
        fmi2EventInfo info;
        if (plant_bad(f(e->plant))) return 1;
        info.newDiscreteStatesNeeded = fmi2True;
        for (k = 0; k < 1000 && info.newDiscreteStatesNeeded; k++) {
            if (plant_bad(nds(e->plant, &info))) return 1;
            if (info.terminateSimulation) return events_unsettled(e, "asked to terminate");
        }
        if (info.newDiscreteStatesNeeded) return events_unsettled(e, "iterated 1000 times");
        return plant_bad(ect(e->plant));
    }
}

/* Terminate (where the plant was initialized: FMI allows it only then) and free the plant. */
static void plant_free(Est *e) {
    if (e->plant_live && e->plant_fmi == 3)
        ((fmi3TerminateTYPE *)plant_fn(e, "", "fmi3Terminate"))(e->plant);
    else if (e->plant_live)
        ((fmi2TerminateTYPE *)plant_fn(e, "fmi2Terminate", ""))(e->plant);
    if (e->plant_fmi == 3) {
        ((fmi3FreeInstanceTYPE *)plant_fn(e, "", "fmi3FreeInstance"))(e->plant);
    } else {
        ((fmi2FreeInstanceTYPE *)plant_fn(e, "fmi2FreeInstance", ""))(e->plant);
    }
    e->plant = NULL;
}

/* The file URI (RFC 8089) of the absolute path `path` into out (cap bytes): file:// and the
 * path with every byte outside RFC 3986's unreserved characters (A-Z a-z 0-9 - . _ ~) and '/'
 * percent-encoded (RFC 3986 section 2.1), so a space, '%', '#' or a UTF-8 byte stays the
 * path's and /a b becomes file:///a%20b; 0, else 1 (it does not fit). */
static int file_uri(const char *path, char *out, size_t cap) {
    static const char hex[] = "0123456789ABCDEF";
    const unsigned char *p;
    size_t k = 7;
    if (cap <= k) return 1;
    memcpy(out, "file://", k);
    for (p = (const unsigned char *)path; *p; p++) {
        const int keep = (*p >= 'A' && *p <= 'Z') || (*p >= 'a' && *p <= 'z')
                      || (*p >= '0' && *p <= '9') || *p == '-' || *p == '.' || *p == '_'
                      || *p == '~' || *p == '/';
        if (k + (keep ? 1 : 3) >= cap) return 1;
        if (keep) {
            out[k++] = (char)*p;
        } else {
            out[k++] = '%';
            out[k++] = hex[*p >> 4];
            out[k++] = hex[*p & 15];
        }
    }
    out[k] = 0;
    return 0;
}

/* Resolve every plant function the estimator calls, then instantiate the plant. */
static int plant_new(Est *e, const char *root) {
    static const char *need2[] = {
        "fmi2Instantiate", "fmi2FreeInstance", "fmi2Terminate", "fmi2Reset", "fmi2SetTime",
        "fmi2SetContinuousStates", "fmi2GetDerivatives", "fmi2SetReal", "fmi2GetReal",
        "fmi2SetInteger", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
        "fmi2ExitInitializationMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode"};
    static const char *need3[] = {
        "fmi3InstantiateModelExchange", "fmi3FreeInstance", "fmi3Terminate", "fmi3Reset",
        "fmi3SetTime", "fmi3SetContinuousStates", "fmi3GetContinuousStateDerivatives",
        "fmi3SetFloat64", "fmi3GetFloat64", "fmi3SetInt32", "fmi3EnterInitializationMode",
        "fmi3ExitInitializationMode", "fmi3UpdateDiscreteStates", "fmi3EnterContinuousTimeMode"};
    const char **need = e->plant_fmi == 3 ? need3 : need2;
    const size_t n_need = e->plant_fmi == 3 ? sizeof need3 / sizeof *need3
                                            : sizeof need2 / sizeof *need2;
    char path[4400];
    size_t i;
    snprintf(path, sizeof path, "%s/plant/%s", root, e->plant_binary);
#if defined(RTLD_DEEPBIND) && !defined(__SANITIZE_ADDRESS__)   /* ASan refuses DEEPBIND */
    e->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_DEEPBIND);
#else
    e->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
#endif
    if (!e->lib) {
        est_log(e, EST_ERROR, "cannot load the plant binary %s: %s", path, dlerror());
        return 1;
    }
    for (i = 0; i < n_need; i++)
        if (!sym(e, need[i])) return 1;
    if (e->plant_fmi == 3) {
        fmi3InstantiateModelExchangeTYPE *inst = plant_fn(e, "", "fmi3InstantiateModelExchange");
        snprintf(path, sizeof path, "%s/plant/resources/", root);
        e->plant = inst(e->name, e->plant_guid, path, fmi3False, e->logging, e, plant_logger3);
    } else {
        fmi2InstantiateTYPE *inst = plant_fn(e, "fmi2Instantiate", "");
        char uri[4096];
        e->plant_cb.logger = plant_logger2;
        e->plant_cb.allocateMemory = calloc;
        e->plant_cb.freeMemory = free;
        e->plant_cb.componentEnvironment = e;
        snprintf(path, sizeof path, "%s/plant/resources", root);
        if (file_uri(path, uri, sizeof uri)) {
            est_log(e, EST_ERROR, "instantiate: the plant's resource folder needs a file URI "
                    "longer than the %zu bytes it can be given: %s", sizeof uri - 1, path);
            return 1;
        }
        e->plant = inst(e->name, fmi2ModelExchange, e->plant_guid, uri, &e->plant_cb, fmi2False,
                        e->logging);
    }
    if (!e->plant) {
        est_log(e, EST_ERROR, "the plant's %s returned NULL",
                e->plant_fmi == 3 ? "fmi3InstantiateModelExchange" : "fmi2Instantiate");
        return 1;
    }
    {
        fe_model *m = &e->m;
        m->fmi3 = e->plant_fmi == 3;
        m->nx = e->nx - e->np; m->nu = e->nu; m->ny = e->ny;
        m->instance = e->plant;
        m->set_time = plant_fn(e, "fmi2SetTime", "fmi3SetTime");
        m->set_states = plant_fn(e, "fmi2SetContinuousStates", "fmi3SetContinuousStates");
        m->get_der = plant_fn(e, "fmi2GetDerivatives", "fmi3GetContinuousStateDerivatives");
        m->set_real = plant_fn(e, "fmi2SetReal", "fmi3SetFloat64");
        m->get_real = plant_fn(e, "fmi2GetReal", "fmi3GetFloat64");
        m->get_dd = (e->jac_route == 0 || e->out_route == 0)
            ? plant_fn(e, "fmi2GetDirectionalDerivative", "fmi3GetDirectionalDerivative") : NULL;
        if ((e->jac_route == 0 || e->out_route == 0) && !m->get_dd) {
            est_log(e, EST_ERROR, "the plant binary lacks its GetDirectionalDerivative");
            return 1;
        }
        m->u_vr = e->u_vr; m->y_vr = e->y_vr; m->x_vr = e->x_vr; m->dx_vr = e->dx_vr;
        m->stages = e->stages;
        m->A = e->A; m->b = e->b; m->c = e->c; m->step = e->step;
        m->lower = e->lower; m->upper = e->upper; m->has_bounds = e->has_bounds;
        m->nominals = e->nominals;
        m->err_state = calloc((size_t)e->nx + 1, sizeof(double));
        if (!m->err_state) { est_log(e, EST_ERROR, "instantiate: out of memory"); return 1; }
        if (e->np) {   /* estimated parameters, written in event mode (parameters.c) */
            m->np = e->np;
            m->p_vr = e->p_vr;
            m->p_kind = (const int *)e->p_kind;
            m->p_min = e->p_min;
            m->p_max = e->p_max;
            m->p_force = e->p_force = calloc((size_t)e->np, sizeof(double));
            m->p_lo = e->p_lo = calloc((size_t)e->np, sizeof(double));
            m->p_hi = e->p_hi = calloc((size_t)e->np, sizeof(double));
            if (!e->p_force || !e->p_lo || !e->p_hi) {
                est_log(e, EST_ERROR, "instantiate: out of memory");
                return 1;
            }
            m->enter_event = plant_fn(e, "fmi2EnterEventMode", "fmi3EnterEventMode");
            m->discrete = plant_fn(e, "fmi2NewDiscreteStates", "fmi3UpdateDiscreteStates");
            m->enter_continuous = plant_fn(e, "fmi2EnterContinuousTimeMode",
                                           "fmi3EnterContinuousTimeMode");
            if (!m->enter_event || !m->discrete || !m->enter_continuous) {
                est_log(e, EST_ERROR, "the plant binary lacks its event-mode functions, "
                        "which writing the estimated parameters needs");
                return 1;
            }
        }
    }
    return 0;
}

static int hex_digit(char ch) {
    return ch >= '0' && ch <= '9' ? ch - '0' : ch >= 'a' && ch <= 'f' ? ch - 'a' + 10
         : ch >= 'A' && ch <= 'F' ? ch - 'A' + 10 : -1;
}

/* A location in a message: itself, or where it is longer than SHOWN characters (a folder may
 * take 4095, more than one message holds) its first SHOWN and then `tail` (its length), so
 * the reason after it stays in the message. Three printf arguments for "%.*s%s". */
#define SHOWN 256
#define SHOWN_ARGS(s) (int)(strlen(s) > SHOWN ? SHOWN : strlen(s)), (s), tail

/* The resource folder from the host's resource location into out (cap bytes, trailing '/'
 * removed); 0, else logged. FMI 3 gives a path, taken as it is. FMI 2 gives a URI (RFC 3986,
 * RFC 8089): a local file URI, file:///path, file:/path or file://localhost/path (scheme and
 * host in any case), with its percent escapes decoded; another scheme, another host, a
 * relative path, a query or fragment, or a malformed escape is refused naming the URI. A
 * location without a scheme is taken as a path (some FMI 2 importers pass one). */
static int resource_root(Est *e, const char *loc, int is_uri, char *out, size_t cap) {
    const char *p = loc, *q;
    size_t k = 0;
    int decode = 0;
    char tail[48] = "";
    if (strlen(loc) > SHOWN) snprintf(tail, sizeof tail, "... (%zu characters)", strlen(loc));
    if (is_uri) {
        for (q = loc; isalnum((unsigned char)*q) || *q == '+' || *q == '-' || *q == '.'; q++) {}
        if (*q == ':' && q > loc && isalpha((unsigned char)loc[0])) {   /* a scheme */
            if (q - loc != 4 || strncasecmp(loc, "file", 4)) {
                est_log(e, EST_ERROR, "instantiate: the resource location %.*s%s is a %.*s: "
                        "URI: only local file URIs (file:///path, file:/path, "
                        "file://localhost/path) are supported", SHOWN_ARGS(loc),
                        (int)(q - loc > 64 ? 64 : q - loc), loc);
                return 1;
            }
            p = q + 1;
            if (!strncmp(p, "//", 2)) {   /* an authority: empty or localhost */
                const char *host = p + 2, *end = strchr(host, '/');
                size_t n = end ? (size_t)(end - host) : strlen(host);
                if (n && !(n == 9 && !strncasecmp(host, "localhost", 9))) {
                    est_log(e, EST_ERROR, "instantiate: the resource location %.*s%s names "
                            "the host %.*s%s: only local file URIs (file:///path, file:/path, "
                            "file://localhost/path) are supported", SHOWN_ARGS(loc),
                            (int)(n > 64 ? 64 : n), host, n > 64 ? "..." : "");
                    return 1;
                }
                p = host + n;
            }
            if (*p != '/' || strpbrk(p, "?#")) {
                est_log(e, EST_ERROR, "instantiate: the resource location %.*s%s is not a "
                        "local file URI of an absolute path without query or fragment "
                        "(file:///path, file:/path, file://localhost/path)", SHOWN_ARGS(loc));
                return 1;
            }
            decode = 1;
        }
    }
    for (; *p; p++) {
        char ch = *p;
        if (decode && ch == '%') {
            const int hi = hex_digit(p[1]), lo = hi < 0 ? -1 : hex_digit(p[2]);
            if (lo < 0 || (hi == 0 && lo == 0)) {
                est_log(e, EST_ERROR, "instantiate: the resource location %.*s%s holds %.3s, "
                        "which is not a percent escape of a character (%%XX, XX hexadecimal, "
                        "not 00)", SHOWN_ARGS(loc), p);
                return 1;
            }
            ch = (char)(hi * 16 + lo);
            p += 2;
        }
        if (k + 1 >= cap) {
            est_log(e, EST_ERROR, "instantiate: the resource location %.*s%s is longer than "
                    "%zu characters", SHOWN_ARGS(loc), cap - 1);
            return 1;
        }
        out[k++] = ch;
    }
    out[k] = 0;
    while (k > 1 && out[k - 1] == '/') out[--k] = 0;
    if (out[0] != '/') {   /* a relative path (a location without a scheme): from the cwd */
        char cwd[4096];
        const size_t n = getcwd(cwd, sizeof cwd) ? strlen(cwd) : 0;
        if (!n || n + 1 + k + 1 > cap) {
            est_log(e, EST_ERROR, "instantiate: the resource location %.*s%s is relative and "
                    "the current folder cannot be prefixed to it", SHOWN_ARGS(loc));
            return 1;
        }
        memmove(out + n + 1, out, k + 1);
        memcpy(out, cwd, n);
        out[n] = '/';
    }
    return 0;
}

/* ---- lifecycle -------------------------------------------------------------------- */

static void est_free(Est *e) {
    if (!e) return;
    if (e->plant) plant_free(e);
    if (e->lib) dlclose(e->lib);
    fe_release(&e->m);
    free(e->cat_buf); free(e->cat_name); free(e->cat_on);
    free(e->A); free(e->b); free(e->c); free(e->Q); free(e->Qs); free(e->R); free(e->Wm);
    free(e->Wc); free(e->lower); free(e->upper); free(e->nominals); free(e->x0); free(e->PL0);
    free(e->gate); free(e->u0); free(e->P0d); free(e->par); free(e->par_set); free(e->u_vr);
    free(e->y_vr); free(e->x_vr); free(e->dx_vr);
    free(e->pr_vr); free(e->pi_vr); free(e->pr_val); free(e->pi_val);
    free(e->p_vr); free(e->p_kind); free(e->p_min); free(e->p_max); free(e->p_init);
    free(e->p_P0); free(e->p_Q); free(e->p_force); free(e->p_lo); free(e->p_hi);
    free(e->t_x0); free(e->t_Q); free(e->t_Qs); free(e->t_PL0); free(e->t_R);
    free(e->U); free(e->Y); free(e->mean); free(e->PL); free(e->means); free(e->covs);
    free(e->outs); free(e->innov); free(e->S); free(e->u_in); free(e->y_in); free(e->x_out);
    free(e->sd_out); free(e->y_out); free(e->sdy_out); free(e->H); free(e->Xfd); free(e->Yfd);
    free(e->hfd); free(e->seed); free(e->m.err_state); free(e->gated);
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
    const int n = e->nx, nxp = n - e->np;
    double th[e->np > 0 ? e->np : 1];
    int i, j;
    for (i = 0; i < n; i++) {
        e->x_out[i] = x[i];
        e->sd_out[i] = sqrt(var[i] > 0.0 ? var[i] : 0.0);
    }
    if (!e->np) return;
    if (fe_physical(&e->m, x + nxp, th))
        for (j = 0; j < e->np; j++) th[j] = NAN;
    for (j = 0; j < e->np; j++) {
        const double g = fe_theta_slope(&e->m, j, x[nxp + j]), v = var[nxp + j] * (g * g);
        e->sd_out[nxp + j] = sqrt(v > 0.0 ? v : 0.0);
        e->x_out[nxp + j] = th[j];
    }
}

/* The estimate shown before the first sample: x0 and the sd of P0 (its factor squared). */
static void publish_initial(Est *e, const double *x0, const double *PL0) {
    const int n = e->nx;
    double var[n];
    for (int i = 0; i < n; i++) {
        double v = e->sqrt_form ? 0.0 : PL0[i * n + i];
        if (e->sqrt_form) for (int q = 0; q < n; q++) v += PL0[i * n + q] * PL0[i * n + q];
        var[i] = v;
    }
    publish_estimate(e, x0, var);
    e->nis_out = NAN;
    for (int i = 0; i < e->ny; i++) e->y_out[i] = e->sdy_out[i] = NAN;
}

/* Inputs, parameters and outputs as after instantiate. */
static void initial_values(Est *e) {
    const int n = e->nx, ny = e->ny;
    for (int i = 0; i < n; i++) {
        e->par[i] = e->x0[i];
        e->par[n + i] = e->Q[i * n + i];
        e->par[2 * n + i] = e->P0d[i];
    }
    for (int j = 0; j < e->np; j++) {   /* the parameters' in physical units */
        const int i = n - e->np + j;
        e->par[i] = e->p_init[j];
        e->par[n + i] = e->p_Q[j];
        e->par[2 * n + i] = e->p_P0[j];
    }
    for (int i = 0; i < ny; i++) e->par[3 * n + i] = e->R[i * ny + i];
    memset(e->par_set, 0, 3 * (size_t)n + ny + 1);
    memcpy(e->u_in, e->u0, sizeof(double) * e->nu);
    for (int i = 0; i < ny; i++) e->y_in[i] = NAN;
    publish_initial(e, e->x0, e->PL0);
    e->initialized = 0;
    e->j = 0;
    e->t0 = e->t_comm = 0.0;
}

/* A new estimator from the resource folder (resources_uri: given as a URI, FMI 2; else as a
 * path, FMI 3), for the host's copy of the model description's guid / instantiation token;
 * NULL after a logged message when something is missing or the token is not this FMU's. */
static Est *est_new(const char *name, const char *token, const char *resources,
                    int resources_uri, int logging, est_log_fn *log, void *log_env) {
    char root[4096], path[4400];
    Est *e = calloc(1, sizeof(Est));
    if (!e) return NULL;
    e->log = log;
    e->log_env = log_env;
    e->logging = logging;
    snprintf(e->name, sizeof e->name, "%s", name ? name : "fmukf");
    if (!resources) { est_log(e, EST_ERROR, "no resource location"); est_free(e); return NULL; }
    if (resource_root(e, resources, resources_uri, root, sizeof root)) {
        est_free(e);
        return NULL;
    }
    snprintf(path, sizeof path, "%s/filter.cfg", root);
    if (read_config(e, path) || check_config(e, path)) { est_free(e); return NULL; }
    if (!token || strcmp(token, e->token)) {
        est_log(e, EST_ERROR, "instantiate: the token %s is not this FMU's (%s, in its "
                "modelDescription.xml)", token ? token : "(none)", e->token);
        est_free(e);
        return NULL;
    }
    if (plant_new(e, root)) { est_free(e); return NULL; }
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
        e->t_x0 = copy_of(e->x0, n);
        e->t_Q = copy_of(e->Q, (size_t)n * n);
        e->t_Qs = copy_of(e->Qs, (size_t)n * n);
        e->t_PL0 = copy_of(e->PL0, (size_t)n * n);
        e->t_R = copy_of(e->R, (size_t)ny * ny);
        e->H = calloc((size_t)ny * n + 1, sizeof(double));
        e->Xfd = calloc((size_t)(2 * n + 1) * n, sizeof(double));
        e->Yfd = calloc((size_t)(2 * n + 2) * ny + 1, sizeof(double));   /* and yhat */
        e->hfd = calloc(n, sizeof(double));
        e->seed = calloc(n, sizeof(double));
        if (!e->U || !e->Y || !e->mean || !e->PL || !e->means || !e->covs || !e->outs
            || !e->innov || !e->S || !e->gated || !e->u_in || !e->y_in || !e->x_out
            || !e->sd_out || !e->y_out || !e->sdy_out || !e->par || !e->par_set || !e->t_x0
            || !e->t_Q || !e->t_Qs || !e->t_PL0 || !e->t_R || !e->H || !e->Xfd || !e->Yfd
            || !e->hfd || !e->seed) {
            est_log(e, EST_ERROR, "instantiate: out of memory");
            est_free(e);
            return NULL;
        }
    }
    initial_values(e);
    return e;
}

/* Back to the state after est_new: the plant reset, parameters at the spec's values, the
 * filter initialized anew at the next initialization. */
static int est_reset(Est *e) {
    if (plant_bad(plant_reset(e))) {
        est_log(e, EST_ERROR, "the plant's %s failed", e->plant_fmi == 3 ? "fmi3Reset" : "fmi2Reset");
        return EST_ERROR;
    }
    e->plant_live = 0;
    initial_values(e);
    return EST_OK;
}

/* The plant's parameter overrides, then the plant into initialization at `start`. */
static int est_enter_init(Est *e, double start) {
    e->t0 = e->t_comm = start;
    if (plant_set_parameters(e)) {
        est_log(e, EST_ERROR, "setting the spec's parameters of the plant failed");
        return EST_ERROR;
    }
    e->plant_live = 1;
    if (plant_enter_init(e, start)) {
        est_log(e, EST_ERROR, "the plant's initialization failed");
        return EST_ERROR;
    }
    return EST_OK;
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
            est_log(e, EST_ERROR, "parameter %s[%d] (value reference %d) = %g: "
                    "must be a %s number", what[g], g == 3 ? i - 3 * n : i % n,
                    e->nu + 3 * ny + 2 * n + 1 + i, v,
                    g == 0 ? "finite" : g == 1 ? "non-negative" : "positive");
            return 1;
        }
    }
    memcpy(e->t_x0, e->x0, sizeof(double) * n);
    memcpy(e->t_Q, e->Q, sizeof(double) * n * n);
    memcpy(e->t_Qs, e->Qs, sizeof(double) * n * n);
    memcpy(e->t_PL0, e->PL0, sizeof(double) * n * n);
    memcpy(e->t_R, e->R, sizeof(double) * ny * ny);
    for (i = 0; i < n; i++) {
        if (e->par_set[i]) e->t_x0[i] = e->par[i];
        if (e->par_set[n + i]) {
            e->t_Q[i * n + i] = e->par[n + i];
            e->t_Qs[i * n + i] = sqrt(e->par[n + i]);
        }
        if (e->par_set[2 * n + i])
            e->t_PL0[i * n + i] = e->sqrt_form ? sqrt(e->par[2 * n + i]) : e->par[2 * n + i];
    }
    for (i = 0; i < ny; i++)
        if (e->par_set[3 * n + i]) e->t_R[i * ny + i] = e->par[3 * n + i];
    for (int j = 0; j < e->np; j++) {
        /* an estimated parameter's init, Q, P0 are physical: converted at init as
         * Estimator._augmented does, zeta0 = g^-1(init), var zeta = var theta / g'(zeta0)^2 */
        const int k = n - e->np + j;
        double z, g;
        if (!e->par_set[k] && !e->par_set[n + k] && !e->par_set[2 * n + k]) continue;
        z = fe_theta_inverse(&e->m, j, e->par[k]);
        if (!isfinite(z)) {
            est_log(e, EST_ERROR, "parameter init[%d] (value reference %d) = %g: must lie "
                    "strictly inside the estimated parameter's bounds", k,
                    e->nu + 3 * ny + 2 * n + 1 + k, e->par[k]);
            return 1;
        }
        g = fe_theta_slope(&e->m, j, z);
        e->t_x0[k] = z;
        e->t_Q[k * n + k] = e->par[n + k] / (g * g);
        e->t_Qs[k * n + k] = sqrt(e->t_Q[k * n + k]);
        e->t_PL0[k * n + k] = e->sqrt_form ? sqrt(e->par[2 * n + k] / (g * g))
                                           : e->par[2 * n + k] / (g * g);
        if (!isfinite(e->t_Q[k * n + k]) || !isfinite(e->t_PL0[k * n + k])) {
            est_log(e, EST_ERROR, "parameter init[%d] (value reference %d) = %.17g lies so near "
                    "a bound of the estimated parameter that its Q and P0 in the unconstrained "
                    "coordinate are not finite", k, e->nu + 3 * ny + 2 * n + 1 + k, e->par[k]);
            return 1;
        }
    }
    return 0;
}

static int est_exit_init(Est *e) {
    if (apply_parameters(e)) return EST_ERROR;
    if (plant_exit_init(e)) {
        est_log(e, EST_ERROR, "the plant's initialization failed");
        return EST_ERROR;
    }
    for (int j = 0; j < e->np; j++) {   /* the first call writes the estimated parameters */
        e->p_force[j] = NAN;
        e->p_lo[j] = INFINITY;
        e->p_hi[j] = -INFINITY;
    }
    e->initialized = 1;
    memcpy(e->mean, e->t_x0, sizeof(double) * e->nx);
    memcpy(e->PL, e->t_PL0, sizeof(double) * e->nx * e->nx);
    publish_initial(e, e->t_x0, e->t_PL0);
    e->j = 0;
    return EST_OK;
}

/* ---- the filter ------------------------------------------------------------------ */

/* sd of the outputs to first order, sqrt(diag(H P H^T)) with H = dh/dx at the posterior
 * mean: by the plant's directional derivatives or central differences, as `fmukf run`. */
static int output_sd(Est *e, int row) {
    fe_model *m = &e->m;
    const int n = e->nx, ny = e->ny, N = 2 * n + 1;
    const double *x = e->means + (size_t)row * n, *P = e->covs + (size_t)row * n * n;
    int i, j, k;
    if (ny == 0) return FE_OK;
    TRY(fe_reals(m, 1, m->u_vr, m->nu, e->U + (size_t)row * e->nu, -1));
    TRY(fe_output_jacobian(m, x, e->tbuf[row], e->out_route, e->H, e->Yfd + (size_t)N * ny,
                           e->Xfd, e->Yfd, e->seed, e->hfd));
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
    double var[n];
    for (i = 0; i < n; i++) var[i] = e->covs[(size_t)row * n * n + (size_t)i * n + i];
    publish_estimate(e, e->means + (size_t)row * n, var);
    memcpy(e->y_out, e->outs + (size_t)row * e->ny, sizeof(double) * e->ny);
    e->nis_out = e->nis[row];
}

static const char *fmi_name(const Est *e, int fn) {
    static const char *names2[] = {"fmi2SetTime", "fmi2SetContinuousStates",
                                   "fmi2GetDerivatives", "fmi2SetReal", "fmi2GetReal",
                                   "fmi2GetDirectionalDerivative", "fmi2EnterEventMode",
                                   "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode"};
    static const char *names3[] = {"fmi3SetTime", "fmi3SetContinuousStates",
                                   "fmi3GetContinuousStateDerivatives", "fmi3SetFloat64",
                                   "fmi3GetFloat64", "fmi3GetDirectionalDerivative",
                                   "fmi3EnterEventMode", "fmi3UpdateDiscreteStates",
                                   "fmi3EnterContinuousTimeMode"};
    if (fn < 0 || fn >= FN_COUNT) return "?";
    return e->plant_fmi == 3 ? names3[fn] : names2[fn];
}

static int failure(Est *e, double s) {
    if (e->m.err_kind == FE_FMI)
        est_log(e, EST_ERROR, "t = %.15g: the plant's %s returned status %d",
                e->m.err_time, fmi_name(e, e->m.err_fn), e->m.err_status);
    else if (e->m.err_kind == FE_NOMEM)
        est_log(e, EST_ERROR, "t = %.15g: out of memory", s);
    else
        est_log(e, EST_ERROR, "t = %.15g: the covariance lost positive "
                "definiteness or the state became non-finite", s);
    return EST_ERROR;
}

/* One filter sample at time s; measured: use the measurement inputs (else none). */
static int sample(Est *e, double s, int measured) {
    int ny = e->ny, nu = e->nu, k0, done;
    int row = e->j == 0 ? 0 : 1;
    for (int i = 0; i < nu + (measured ? ny : 0); i++) {
        /* inputs finite; a measurement NaN (not measured) or finite */
        const double v = i < nu ? e->u_in[i] : e->y_in[i - nu];
        if (i < nu ? !isfinite(v) : isinf(v)) {
            est_log(e, EST_ERROR, "t = %.15g: %s %d (value reference %d) is %g: it must be "
                    "%s", s, i < nu ? "input" : "measurement", i < nu ? i : i - nu, i, v,
                    i < nu ? "finite" : "finite or NaN (not measured)");
            return EST_ERROR;
        }
    }
    e->tbuf[row] = s;
    memcpy(e->U + (size_t)row * nu, e->u_in, sizeof(double) * nu);
    for (int i = 0; i < ny; i++) e->Y[(size_t)row * ny + i] = measured ? e->y_in[i] : NAN;
    k0 = row;
    done = fe_run(&e->m, e->kind, e->sqrt_form, k0, row + 1, e->tbuf, e->U, e->Y, e->Wm, e->Wc,
                  e->gamma, e->t_Q, e->t_Qs, e->t_R, e->joseph, e->jac_route, e->out_route,
                  e->mean, e->PL, e->means, e->covs, e->outs, e->innov, e->S, e->nis, e->dof,
                  e->loglik, NULL, e->has_gate ? e->gate : NULL, e->gated, e->joint);
    if (done != row + 1) return failure(e, s);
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
static int est_do_step(Est *e, double t, double h, const char *call) {
    const double tol = 1e-9 * e->period;
    if (!e->initialized) {
        est_log(e, EST_ERROR, "%s before the end of initialization", call);
        return EST_ERROR;
    }
    if (!isfinite(t) || !isfinite(h) || h < 0.0) {
        est_log(e, EST_ERROR, "%s at t = %.15g with step %.15g: both must be finite, the step "
                ">= 0", call, t, h);
        return EST_ERROR;
    }
    for (;;) {
        double s = e->t0 + (double)e->j * e->period;
        int at_start = fabs(s - t) <= tol;
        if (at_start) s = t;
        if (s >= t + h - tol) break;
        if (s < t - tol) {
            est_log(e, EST_ERROR, "%s at t = %.15g skips the filter sample at %.15g "
                    "(communication points must not jump over a sample)", call, t, s);
            return EST_ERROR;
        }
        if (sample(e, s, at_start) != EST_OK) return EST_ERROR;
    }
    e->t_comm = t + h;
    return EST_OK;
}

/* ---- variables: 0.. inputs u, then measurements, then x, sd, y estimates, y sd, nis,
 * then the parameters init, Q, P0 per state and R per output ---- */

static double *slot(Est *e, unsigned vr, int *writable) {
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
    vr -= 3 * nx + ny;
    if (vr == 0) return &e->t_comm;   /* the independent variable (FMI 3 declares it) */
    return NULL;
}

static int est_get(Est *e, const unsigned vr[], size_t n, double v[]) {
    int w;
    for (size_t i = 0; i < n; i++) {
        double *p = slot(e, vr[i], &w);
        if (!p) { est_log(e, EST_ERROR, "no variable %u", vr[i]); return EST_ERROR; }
        v[i] = *p;
    }
    return EST_OK;
}

static int est_set(Est *e, const unsigned vr[], size_t n, const double v[]) {
    int w;
    for (size_t i = 0; i < n; i++) {
        double *p = slot(e, vr[i], &w);
        if (!p || !w) {
            est_log(e, EST_ERROR, "variable %u cannot be set%s", vr[i],
                    p ? " now (parameters: before the end of initialization)" : "");
            return EST_ERROR;
        }
        *p = v[i];
        if (w == 2) e->par_set[p - e->par] = 1;
    }
    return EST_OK;
}

/* ---- FMU state: the filter's estimate and its sample counter (the plant holds none
 * between samples: the core sets its time and states before every call) ---- */

/* nx, nu, ny: the instance's dimensions, which a state set into it must have */
typedef struct { int nx, nu, ny; long j; double t0, tbuf[2], t_comm, *U, *mean, *PL, *out; } Saved;

static size_t out_len(const Est *e) { return 2 * (size_t)e->nx + 2 * (size_t)e->ny + 1; }

static void save_to(const Est *e, Saved *s) {
    size_t n = e->nx;
    s->j = e->j; s->t0 = e->t0; s->tbuf[0] = e->tbuf[0]; s->tbuf[1] = e->tbuf[1];
    s->t_comm = e->t_comm;
    memcpy(s->U, e->U, sizeof(double) * 2 * e->nu);
    memcpy(s->mean, e->mean, sizeof(double) * n);
    memcpy(s->PL, e->PL, sizeof(double) * n * n);
    memcpy(s->out, e->x_out, sizeof(double) * n);
    memcpy(s->out + n, e->sd_out, sizeof(double) * n);
    memcpy(s->out + 2 * n, e->y_out, sizeof(double) * e->ny);
    memcpy(s->out + 2 * n + e->ny, e->sdy_out, sizeof(double) * e->ny);
    s->out[2 * n + 2 * e->ny] = e->nis_out;
}

static void state_free(Saved *s) {
    if (s) { free(s->U); free(s->mean); free(s->PL); free(s->out); free(s); }
}

/* 1 (logged) when the state s was not made by an instance of this FMU's dimensions */
static int foreign_state(Est *e, const Saved *s, const char *call) {
    if (s->nx == e->nx && s->nu == e->nu && s->ny == e->ny) return 0;
    est_log(e, EST_ERROR, "%s: the FMU state is of an estimator with %d states, %d inputs "
            "and %d outputs, this one has %d, %d, %d", call, s->nx, s->nu, s->ny, e->nx,
            e->nu, e->ny);
    return 1;
}

/* The current state into *state (a new one when *state is NULL). */
static int est_state_get(Est *e, void **state) {
    Saved *s = *state;
    if (s && foreign_state(e, s, "getting the FMU state")) return EST_ERROR;
    if (!s) {
        s = calloc(1, sizeof(Saved));
        if (!s) { est_log(e, EST_ERROR, "out of memory"); return EST_ERROR; }
        s->nx = e->nx; s->nu = e->nu; s->ny = e->ny;
        s->U = calloc(2 * (size_t)e->nu + 1, sizeof(double));
        s->mean = calloc(e->nx, sizeof(double));
        s->PL = calloc((size_t)e->nx * e->nx, sizeof(double));
        s->out = calloc(out_len(e), sizeof(double));
        if (!s->U || !s->mean || !s->PL || !s->out) {
            state_free(s);
            est_log(e, EST_ERROR, "out of memory");
            return EST_ERROR;
        }
    }
    save_to(e, s);
    *state = s;
    return EST_OK;
}

static int est_state_set(Est *e, const void *state) {
    const Saved *s = state;
    size_t n = e->nx;
    if (!s) { est_log(e, EST_ERROR, "no FMU state to set"); return EST_ERROR; }
    if (foreign_state(e, s, "setting the FMU state")) return EST_ERROR;
    e->j = s->j; e->t0 = s->t0; e->tbuf[0] = s->tbuf[0]; e->tbuf[1] = s->tbuf[1];
    e->t_comm = s->t_comm;
    memcpy(e->U, s->U, sizeof(double) * 2 * e->nu);
    memcpy(e->mean, s->mean, sizeof(double) * n);
    memcpy(e->PL, s->PL, sizeof(double) * n * n);
    memcpy(e->x_out, s->out, sizeof(double) * n);
    memcpy(e->sd_out, s->out + n, sizeof(double) * n);
    memcpy(e->y_out, s->out + 2 * n, sizeof(double) * e->ny);
    memcpy(e->sdy_out, s->out + 2 * n + e->ny, sizeof(double) * e->ny);
    e->nis_out = s->out[2 * n + 2 * e->ny];
    return EST_OK;
}

static void est_state_free(void **state) {
    if (state) { state_free(*state); *state = NULL; }
}

/* Serialized, as doubles: a header (STATE_MAGIC, STATE_VERSION, nx, nu, ny), then j, t0,
 * tbuf[2], t_comm, U (2 nu), mean (nx), PL (nx^2), the outputs. */
#define STATE_MAGIC 1179473227.0   /* "FMUK" */
#define STATE_VERSION 1.0
#define STATE_HEADER 5
static size_t est_state_size(const Est *e) {
    return sizeof(double) * (STATE_HEADER + 5 + 2 * (size_t)e->nu + e->nx
                             + (size_t)e->nx * e->nx + out_len(e));
}

static int est_serialize(Est *e, const void *state, unsigned char data[], size_t size) {
    const Saved *s = state;
    const size_t need = est_state_size(e);
    double *p, *d;
    if (!s || !data || size < need) {
        est_log(e, EST_ERROR, "serializing the FMU state needs %zu bytes, got %zu", need, size);
        return EST_ERROR;
    }
    if (foreign_state(e, s, "serializing the FMU state")) return EST_ERROR;
    p = malloc(need);
    if (!p) { est_log(e, EST_ERROR, "out of memory"); return EST_ERROR; }
    p[0] = STATE_MAGIC; p[1] = STATE_VERSION; p[2] = e->nx; p[3] = e->nu; p[4] = e->ny;
    d = p + STATE_HEADER;
    d[0] = (double)s->j; d[1] = s->t0; d[2] = s->tbuf[0]; d[3] = s->tbuf[1]; d[4] = s->t_comm;
    d += 5;
    memcpy(d, s->U, sizeof(double) * 2 * e->nu); d += 2 * e->nu;
    memcpy(d, s->mean, sizeof(double) * e->nx); d += e->nx;
    memcpy(d, s->PL, sizeof(double) * e->nx * e->nx); d += (size_t)e->nx * e->nx;
    memcpy(d, s->out, sizeof(double) * out_len(e));
    memcpy(data, p, need);
    free(p);
    return EST_OK;
}

/* A serialized state of exactly this estimator's size, header and dimensions, with a sample
 * counter that is a whole number >= 0; else logged and refused. */
static int est_deserialize(Est *e, const unsigned char data[], size_t size, void **state) {
    const size_t need = est_state_size(e);
    double *p, *d;
    Saved *s;
    if (!data || size != need) {
        est_log(e, EST_ERROR, "a serialized FMU state of this estimator has %zu bytes, got %zu",
                need, size);
        return EST_ERROR;
    }
    p = malloc(need);
    if (!p) { est_log(e, EST_ERROR, "out of memory"); return EST_ERROR; }
    memcpy(p, data, need);
    if (p[0] != STATE_MAGIC || p[1] != STATE_VERSION || p[2] != e->nx || p[3] != e->nu
        || p[4] != e->ny || !whole_in(p[STATE_HEADER], 0.0, sizeof(long) >= 8 ? 9007199254740992.0 : 2147483647.0)) {
        est_log(e, EST_ERROR, "the serialized FMU state is not one of this estimator (version "
                "%g, %g states, %g inputs, %g outputs, expected version %g with %d, %d, %d)",
                p[1], p[2], p[3], p[4], STATE_VERSION, e->nx, e->nu, e->ny);
        free(p);
        return EST_ERROR;
    }
    *state = NULL;
    if (est_state_get(e, state) != EST_OK) { free(p); return EST_ERROR; }
    s = *state;
    d = p + STATE_HEADER;
    s->j = (long)d[0]; s->t0 = d[1]; s->tbuf[0] = d[2]; s->tbuf[1] = d[3]; s->t_comm = d[4];
    d += 5;
    memcpy(s->U, d, sizeof(double) * 2 * e->nu); d += 2 * e->nu;
    memcpy(s->mean, d, sizeof(double) * e->nx); d += e->nx;
    memcpy(s->PL, d, sizeof(double) * e->nx * e->nx); d += (size_t)e->nx * e->nx;
    memcpy(s->out, d, sizeof(double) * out_len(e));
    free(p);
    return EST_OK;
}
