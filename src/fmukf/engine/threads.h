/* A batch's members on several FMU instances, one thread each (threads.c). */
#ifndef FMUKF_ENGINE_THREADS_H
#define FMUKF_ENGINE_THREADS_H

#include "engine.h"

/* fe_rk_propagate of X (N x nx) over the pool's instances; K, Xi, acc: the caller's scratch
 * for N rows (the caller's own chunk uses it). */
int fe_threads_propagate(fe_model *m, double *X, int N, double t0, double t1, double *K,
                         double *Xi, double *acc);
/* fe_output_batch of X (N x nx) into Y (N x ny) over the pool's instances. */
int fe_threads_outputs(fe_model *m, double t, const double *X, int N, double *Y);

/* P (a x b) = sum_k W_k (Da_k Db_k^T) over N points, its rows shared out over the pool's
 * threads (fe_weighted_outer_rows); 0 (nothing done) without a pool or for few rows. */
int fe_threads_outer(fe_model *m, int N, int a, int b, const double *W, const double *Da,
                     const double *Db, double *P);

/* Whether a batch of N members goes to the pool (a pool, no events, not a chunk already). */
static inline int fe_threaded(const fe_model *m, int N) {
    return m->pool && !m->chunk && !m->events && N > 1;
}

#endif
