/*
 * The estimator's messages to the wrapper's logger: its own (est_log) and the nested
 * plant's (est_plant_logger2, est_plant_logger3, the plant's FMI 2 / FMI 3 callbacks), each
 * logged where its category is on (est_debug_logging, the host's fmi2SetDebugLogging /
 * fmi3SetDebugLogging).
 */
#include "messages.h"
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* The message fmt / ap to the wrapper's logger, whole: formatted on the stack, or on the
 * heap where it is longer (a path may take 4095 bytes, and the reason follows it); cut to
 * the stack's 1024 bytes only when out of memory. */
static void log_v(est_logger *lg, int s, const char *category, const char *fmt, va_list ap) {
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
    lg->fn(lg->env, s, category, buf);
    if (buf != small) free(buf);
}

/* Whether messages of `category` are logged (est_debug_logging). */
static int category_on(const est_logger *lg, const char *category) {
    for (int i = 0; i < lg->n_cat; i++)
        if (!strcmp(lg->cat_name[i], category)) return lg->cat_on[i];
    return !lg->cat_named;
}

void est_log(est_logger *lg, int s, const char *fmt, ...) {
    const char *category = s == EST_DISCARD ? "logStatusDiscard" : "logStatusError";
    va_list ap;
    if (!lg->fn || (s == EST_OK && !lg->logging) || !category_on(lg, category)) return;
    va_start(ap, fmt);
    log_v(lg, s, category, fmt, ap);
    va_end(ap);
}

/* fmi2SetDebugLogging / fmi3SetDebugLogging (FMI 2.0 section 2.1.5, FMI 3.0 section 3.2.1):
 * with no categories, debug messages on or off and every category logged again; with
 * categories and on, only those logged (debug messages among them); with categories and
 * off, those no longer logged. A name the model description does not declare is an error
 * naming it, which changes nothing; `call` names the host's call in messages. */
int est_debug_logging(est_logger *lg, int on, size_t n, const char *const cats[],
                      const char *call) {
    size_t i;
    int k;
    if (n && !cats) {
        est_log(lg, EST_ERROR, "%s: the categories array is NULL with %zu categories", call, n);
        return EST_ERROR;
    }
    for (i = 0; i < n; i++) {
        for (k = 0; cats[i] && k < lg->n_cat; k++)
            if (!strcmp(lg->cat_name[k], cats[i])) break;
        if (!cats[i] || k == lg->n_cat) {
            est_log(lg, EST_ERROR, "%s: log category %s%s%s is not one the model description "
                    "declares", call, cats[i] ? "'" : "", cats[i] ? cats[i] : "NULL",
                    cats[i] ? "'" : "");
            return EST_ERROR;
        }
    }
    if (n == 0 || on) {
        lg->logging = on;
        lg->cat_named = n > 0;
        for (k = 0; k < lg->n_cat; k++) lg->cat_on[k] = n == 0;
    }
    for (i = 0; i < n; i++)
        for (k = 0; k < lg->n_cat; k++)
            if (!strcmp(lg->cat_name[k], cats[i])) lg->cat_on[k] = (unsigned char)(on != 0);
    return EST_OK;
}

/* ---- the plant's messages (the plant's environment is the logger) ---- */

void est_plant_logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status s,
                       fmi2String category, fmi2String fmt, ...) {
    est_logger *lg = env;
    va_list ap;
    (void)name;
    if (!lg->fn || !fmt || (s == fmi2OK && !lg->logging)
        || !category_on(lg, category ? category : "")) return;
    va_start(ap, fmt);
    log_v(lg, (int)s, category ? category : "", fmt, ap);
    va_end(ap);
}

void est_plant_logger3(fmi3InstanceEnvironment env, fmi3Status s, fmi3String category,
                       fmi3String message) {
    est_logger *lg = env;
    if (!lg->fn || (s == fmi3OK && !lg->logging) || !category_on(lg, category ? category : ""))
        return;
    lg->fn(lg->env, (int)s, category ? category : "", message ? message : "");
}

void est_logger_free(est_logger *lg) {
    free(lg->cat_buf);
    free(lg->cat_name);
    free(lg->cat_on);
    lg->cat_buf = NULL;
    lg->cat_name = NULL;
    lg->cat_on = NULL;
    lg->n_cat = 0;
}
