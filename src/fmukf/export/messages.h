/* The estimator's messages to the wrapper's logger, and the log categories (messages.c).
 * Statuses are FMI's numbers, the same in FMI 2 and 3. */
#ifndef FMUKF_EXPORT_MESSAGES_H
#define FMUKF_EXPORT_MESSAGES_H

#include <stddef.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#define EST_OK 0
#define EST_WARNING 1
#define EST_DISCARD 2
#define EST_ERROR 3

/* The wrapper's logger: status in FMI numbers, the message formatted. */
typedef void est_log_fn(void *env, int status, const char *category, const char *message);

typedef struct {
    est_log_fn *fn;           /* the wrapper's logger (NULL: none) and its environment */
    void *env;
    int logging;              /* debug messages (status OK) logged */
    /* the log categories the model description declares (filter.cfg's log_categories),
     * whether each is logged, and whether the host named the ones to log (then a category
     * not declared is not logged either) */
    char *cat_buf, **cat_name;
    unsigned char *cat_on;
    int n_cat, cat_named;
} est_logger;

/* A message of status s (EST_ERROR: logStatusError, EST_DISCARD: logStatusDiscard),
 * formatted as printf does, to the logger where its category is logged. */
void est_log(est_logger *lg, int s, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
/* fmi2SetDebugLogging / fmi3SetDebugLogging; `call` names the host's call in messages. */
int est_debug_logging(est_logger *lg, int on, size_t n, const char *const cats[],
                      const char *call);
/* the plant's logger callbacks (FMI 2, FMI 3), their environment the logger */
void est_plant_logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status s,
                       fmi2String category, fmi2String fmt, ...);
void est_plant_logger3(fmi3InstanceEnvironment env, fmi3Status s, fmi3String category,
                       fmi3String message);
/* the category table freed */
void est_logger_free(est_logger *lg);

#endif
