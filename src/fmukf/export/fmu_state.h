/* The FMU state of an estimator: get, set, free, serialize (fmu_state.c). A state is
 * opaque to the faces (FMI's fmi2FMUstate / fmi3FMUState). */
#ifndef FMUKF_EXPORT_FMU_STATE_H
#define FMUKF_EXPORT_FMU_STATE_H

#include <stddef.h>

#include "estimator.h"

/* the current state into *state (a new one when *state is NULL) */
int est_state_get(Est *e, void **state);
int est_state_set(Est *e, const void *state);
void est_state_free(Est *e, void **state);
/* the bytes the serialized `state` takes into *size (`call` names the host's call in a
 * message: a plant with events that cannot serialize its reference state) */
int est_state_size(Est *e, const void *state, size_t *size, const char *call);
int est_serialize(Est *e, const void *state, unsigned char data[], size_t size);
/* a new state from data (exactly est_state_size bytes of this estimator's) */
int est_deserialize(Est *e, const unsigned char data[], size_t size, void **state);

#endif
