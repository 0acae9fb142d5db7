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

/* The sigma points of mean and L = chol(P) (X, 2 nx + 1 rows; Dx, or NULL: X_i - mean) and
 * then their batch (outputs: fe_output_batch into Y at t0; else fe_rk_propagate over
 * [t0, t1] in X with the caller's scratch K, Xi, acc), the factor made on the caller's
 * thread while the workers take the members whose columns are done; FE_NOT_PD (nothing
 * else done) where P is not positive definite. Each member has the bits one thread gives. */
int fe_threads_factored(fe_model *m, int outputs, const double *P, double *L,
                        const double *mean, double gamma, double *X, double *Dx, double t0,
                        double t1, double *K, double *Xi, double *acc, double *Y);

/* P (a x b) = sum_k W_k (Da_k Db_k^T) over N points, its rows shared out over the pool's
 * threads (fe_weighted_outer_rows); 0 (nothing done) without a pool or for few rows. */
int fe_threads_outer(fe_model *m, int N, int a, int b, const double *W, const double *Da,
                     const double *Db, double *P);

/* Whether a batch of N members goes to the pool (a pool, no events, not a chunk already). */
static inline int fe_threaded(const fe_model *m, int N) {
    return m->pool && !m->chunk && !m->events && N > 1;
}

#endif
