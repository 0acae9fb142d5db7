/*
 * resources/filter.cfg, the spec's numbers as fmukf.export writes them: each line
 * "key numbers..." (or "key text" for the plant's names, the token and the log
 * categories), read into an est_config and checked for every item the filter needs.
 */
#define _GNU_SOURCE
#include "config.h"
#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "engine.h"
#include "location.h"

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
int est_whole_in(double d, double lo, double hi) {
    return d >= lo && d <= hi && d == floor(d);
}

/* Value references; NULL (the key noted in bad_key) when one is not a whole number in
 * [0, 2^32 - 1], or out of memory. */
static unsigned *refs(est_config *cfg, const char *key, const double *v, int n) {
    unsigned *r = malloc(sizeof(unsigned) * ((size_t)n + 1));
    int i;
    if (!r) return NULL;
    for (i = 0; i < n; i++) {
        if (!est_whole_in(v[i], 0.0, 4294967295.0)) {
            if (!cfg->bad_key[0]) snprintf(cfg->bad_key, sizeof cfg->bad_key, "%s", key);
            free(r);
            return NULL;
        }
        r[i] = (unsigned)v[i];
    }
    return r;
}

/* The names of log_categories, each percent-escaped (%XX, as fmukf.export writes them;
 * whitespace separates them): 0, else 1 (out of memory). */
static int read_categories(est_logger *lg, const char *text) {
    const size_t len = strlen(text);
    size_t k = 0;
    int n = 0;
    free(lg->cat_buf); free(lg->cat_name); free(lg->cat_on);
    lg->cat_buf = malloc(len + 1);                      /* each name and its NUL */
    lg->cat_name = malloc(sizeof(char *) * (len / 2 + 1));
    lg->cat_on = malloc(len / 2 + 1);
    if (!lg->cat_buf || !lg->cat_name || !lg->cat_on) return 1;
    for (const char *p = text;;) {
        while (*p && isspace((unsigned char)*p)) p++;
        if (!*p) break;
        lg->cat_name[n] = lg->cat_buf + k;
        lg->cat_on[n++] = 1;
        for (; *p && !isspace((unsigned char)*p); p++) {
            const int hi = *p == '%' ? est_hex_digit(p[1]) : -1;
            const int lo = hi < 0 ? -1 : est_hex_digit(p[2]);
            if (lo >= 0 && (hi || lo)) {
                lg->cat_buf[k++] = (char)(16 * hi + lo);
                p += 2;
            } else {
                lg->cat_buf[k++] = *p;
            }
        }
        lg->cat_buf[k++] = 0;
    }
    lg->n_cat = n;
    return 0;
}

/* Each line "key numbers..." (or "key text" for the plant's names and the token), of any
 * length; 0 when read, else logged: an item given twice, more than EST_MAX_KEYS items, out of
 * memory. What the items hold is check_config's. */
int est_read_config(est_config *cfg, est_logger *lg, const char *path) {
    FILE *f = fopen(path, "r");
    char *line = NULL, key[64];
    size_t cap = 0;
    int n, off, k;
    long lineno = 0;
    if (!f) {
        est_log(lg, EST_ERROR, "cannot open %s: %s", path, strerror(errno));
        return 1;
    }
    while (getline(&line, &cap, f) != -1) {
        lineno++;
        if (sscanf(line, "%63s %n", key, &off) < 1 || key[0] == '#') continue;
        for (k = 0; k < cfg->n_got; k++)
            if (!strcmp(cfg->got_key[k], key)) break;
        if (k < cfg->n_got) {
            est_log(lg, EST_ERROR, "%s: line %ld: item %s is given twice", path, lineno, key);
            goto fail;
        }
        if (cfg->n_got == EST_MAX_KEYS) {
            est_log(lg, EST_ERROR, "%s: line %ld: more than %d items", path, lineno, EST_MAX_KEYS);
            goto fail;
        }
        snprintf(cfg->got_key[cfg->n_got], sizeof cfg->got_key[0], "%s", key);
        cfg->got_n[cfg->n_got++] = 1;
        if (!strcmp(key, "plant_id")) { sscanf(line + off, "%511s", cfg->plant_id); continue; }
        if (!strcmp(key, "plant_guid") || !strcmp(key, "token")) {
            /* the rest of the line: a token may hold spaces */
            sscanf(line + off, "%511[^\r\n]", key[0] == 't' ? cfg->token : cfg->plant_guid);
            continue;
        }
        if (!strcmp(key, "plant_binary")) {
            sscanf(line + off, "%1023s", cfg->plant_binary);
            continue;
        }
        if (!strcmp(key, "log_categories")) {
            if (read_categories(lg, line + off)) {
                est_log(lg, EST_ERROR, "%s: out of memory", path);
                goto fail;
            }
            continue;
        }
        double *v = numbers(line + off, &n);
        if (!v) { est_log(lg, EST_ERROR, "%s: out of memory", path); goto fail; }
        cfg->got_n[cfg->n_got - 1] = n;
#define ARR(name) if (!strcmp(key, #name)) { cfg->name = v; continue; }
#define INT(name) if (!strcmp(key, #name)) {                                            \
            if (n && est_whole_in(v[0], -1e6, 1e6)) cfg->name = (int)v[0];              \
            else if (n && !cfg->bad_key[0])                                              \
                snprintf(cfg->bad_key, sizeof cfg->bad_key, "%s", key);                  \
            free(v); continue; }
#define DBL(name) if (!strcmp(key, #name)) { if (n) cfg->name = v[0]; free(v); continue; }
#define REF(name) if (!strcmp(key, #name)) {                                            \
            cfg->name = refs(cfg, key, v, n); free(v);                                   \
            if (!cfg->name && !cfg->bad_key[0]) {                                        \
                est_log(lg, EST_ERROR, "%s: out of memory", path);                       \
                goto fail;                                                               \
            }                                                                            \
            continue; }
        INT(nx) INT(nu) INT(ny) INT(kind) INT(sqrt_form) INT(joseph) INT(jac_route)
        INT(out_route) INT(stages) INT(par_init) INT(par_Q) INT(par_P0) INT(par_R) INT(joint)
        INT(has_gate) INT(gate_limit) INT(has_bounds) INT(npr) INT(npi) INT(plant_fmi) INT(np)
        INT(events) INT(nz) INT(needs_completed) INT(follow) INT(max_events)
        INT(plant_serialize)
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
        est_log(lg, EST_ERROR, "%s: cannot read line %ld", path, lineno + 1);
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
static int check_counts(const est_config *cfg, est_logger *lg, const char *path) {
    const struct { const char *key; int v, lo, hi; } count[] = {
        {"nx", cfg->nx, 1, MAX_DIM}, {"nu", cfg->nu, 0, MAX_DIM}, {"ny", cfg->ny, 0, MAX_DIM},
        {"np", cfg->np, 0, cfg->nx - 1}, {"stages", cfg->stages, 1, 64},
        {"npr", cfg->npr, 0, 1000000}, {"npi", cfg->npi, 0, 1000000},
        {"kind", cfg->kind, 0, 1}, {"plant_fmi", cfg->plant_fmi, 2, 3},
        {"gate_limit", cfg->gate_limit, 1, 1000000},
        {"events", cfg->events, 0, 1}, {"nz", cfg->nz, 0, 1000000},
        {"needs_completed", cfg->needs_completed, 0, 1}, {"follow", cfg->follow, 0, 1},
        {"max_events", cfg->max_events, 1, 1000000},
        {"plant_serialize", cfg->plant_serialize, 0, 1},
    };
    size_t i;
    if (cfg->bad_key[0]) {
        est_log(lg, EST_ERROR, "%s: item %s holds a number that is not a whole number in its "
                "range", path, cfg->bad_key);
        return 1;
    }
    for (i = 0; i < sizeof count / sizeof count[0]; i++)
        if (count[i].v < count[i].lo || count[i].v > count[i].hi) {
            est_log(lg, EST_ERROR, "%s: item %s is %d (must be %d to %d)", path, count[i].key,
                    count[i].v, count[i].lo, count[i].hi);
            return 1;
        }
    return 0;
}

/* Every item the filter needs, with its length: 0 when all are there, else logged. */
int est_check_config(const est_config *cfg, est_logger *lg, const char *path) {
    if (check_counts(cfg, lg, path)) return 1;
    const int n = cfg->nx, nu = cfg->nu, ny = cfg->ny, st = cfg->stages, np_ = cfg->np;
    const struct { const char *key; int len; } need[] = {
        {"nx", 1}, {"ny", 1}, {"nu", 1}, {"stages", 1}, {"period", 1}, {"step", 1},
        {"plant_fmi", 1},
        {"A", st * st}, {"b", st}, {"c", st}, {"Q", n * n}, {"Qs", n * n}, {"R", ny * ny},
        {"lower", n}, {"upper", n}, {"nominals", n}, {"P0d", n}, {"x0", n}, {"PL0", n * n},
        {"u0", nu}, {"u_vr", nu}, {"y_vr", ny}, {"x_vr", n - np_}, {"dx_vr", n - np_},
        {"np", 1}, {"p_vr", np_}, {"p_kind", np_}, {"p_min", np_}, {"p_max", np_},
        {"p_init", np_}, {"p_P0", np_}, {"p_Q", np_},
        {"Wm", cfg->kind == 0 ? 2 * n + 1 : 1}, {"Wc", cfg->kind == 0 ? 2 * n + 1 : 1},
        {"pr_vr", cfg->npr}, {"pr_val", cfg->npr}, {"pi_vr", cfg->npi}, {"pi_val", cfg->npi},
        {"gate", cfg->has_gate ? (cfg->joint ? ny + ny * ny : ny) : 0}, {"gate_limit", 1},
        {"events", 1}, {"nz", 1}, {"needs_completed", 1}, {"follow", 1}, {"max_events", 1},
        {"plant_serialize", 1},
    };
    size_t i;
    int k;
    if (!cfg->plant_id[0] || !cfg->plant_guid[0] || !cfg->plant_binary[0] || !cfg->token[0] || n < 1
        || st < 1 || !(cfg->period > 0.0) || !isfinite(cfg->period) || !isfinite(cfg->step)
        || np_ < 0 || np_ >= n) {
        est_log(lg, EST_ERROR, "%s: no plant, token, states, tableau or period", path);
        return 1;
    }
    for (i = 0; i < sizeof need / sizeof need[0]; i++) {
        for (k = 0; k < cfg->n_got; k++)
            if (!strcmp(cfg->got_key[k], need[i].key)) break;
        if (k == cfg->n_got || cfg->got_n[k] < need[i].len) {
            est_log(lg, EST_ERROR, "%s: item %s %s (needs %d numbers)", path,
                    need[i].key, k == cfg->n_got ? "is missing" : "is too short", need[i].len);
            return 1;
        }
    }
    for (k = 0; k < np_; k++)
        if (cfg->p_kind[k] > FE_P_LOGIT) {
            est_log(lg, EST_ERROR, "%s: item p_kind holds %u (must be 0 to %d)", path,
                    cfg->p_kind[k], FE_P_LOGIT);
            return 1;
        }
    return 0;
}

void est_config_free(est_config *cfg) {
    free(cfg->A); free(cfg->b); free(cfg->c); free(cfg->Q); free(cfg->Qs); free(cfg->R);
    free(cfg->Wm); free(cfg->Wc); free(cfg->lower); free(cfg->upper); free(cfg->nominals);
    free(cfg->x0); free(cfg->PL0); free(cfg->gate); free(cfg->u0); free(cfg->P0d);
    free(cfg->u_vr); free(cfg->y_vr); free(cfg->x_vr); free(cfg->dx_vr);
    free(cfg->pr_vr); free(cfg->pi_vr); free(cfg->pr_val); free(cfg->pi_val);
    free(cfg->p_vr); free(cfg->p_kind); free(cfg->p_min); free(cfg->p_max); free(cfg->p_init);
    free(cfg->p_P0); free(cfg->p_Q);
}
