/* The filter's dimension and bounds, and the core's scratch memory (model.c). */
#ifndef FMUKF_ENGINE_MODEL_H
#define FMUKF_ENGINE_MODEL_H

#include "engine.h"

/* The filter's dimension: the plant's states and the estimated parameters. */
static inline int fe_dim(const fe_model *m) { return m->nx + m->np; }

/* Reserve n doubles of the step's arena (FE_NOMEM when out of memory) and start taking. */
int fe_arena(fe_model *m, size_t n);
/* The next n doubles of the arena reserved by the last fe_arena(). */
double *fe_take(fe_model *m, size_t n);
/* n doubles of the parameter groups' scratch; NULL (FE_NOMEM recorded) when out of memory. */
double *fe_pscratch(fe_model *m, size_t n);
/* The N rows of X (N x dim) clipped into the bounds, when there are bounds. */
void fe_clip_points(const fe_model *m, double *X, int N);
/* rc, with FE_NOT_PD recorded in err_kind when it is that. */
int fe_failed(fe_model *m, int rc);

#endif
