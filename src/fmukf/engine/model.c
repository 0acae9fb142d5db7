/*
 * The filter's bounds and the core's scratch memory: the arena of one step (fe_arena,
 * fe_take), that of the parameter groups (fe_pscratch), both freed by fe_release.
 */
#include "model.h"
#include <stdlib.h>

int fe_arena(fe_model *m, size_t n) {
    if (n > m->work_cap) {
        double *w = (double *)realloc(m->work, n * sizeof(double));
        if (!w) { m->err_kind = FE_NOMEM; return FE_NOMEM; }
        m->work = w;
        m->work_cap = n;
    }
    m->work_used = 0;
    return FE_OK;
}

/* n doubles of the arena reserved by the last fe_arena(); with -DFE_CHECK_ARENA (the sanitizer
 * build, tests/sanitize.sh) taking more than was reserved aborts, which ASan alone misses
 * inside the one allocation. */
double *fe_take(fe_model *m, size_t n) {
    double *p = m->work + m->work_used;
    m->work_used += n;
#ifdef FE_CHECK_ARENA
    if (m->work_used > m->work_cap) abort();
#endif
    return p;
}

double *fe_pscratch(fe_model *m, size_t n) {
    if (n > m->pwork_cap) {
        double *w = (double *)realloc(m->pwork, n * sizeof(double));
        if (!w) { m->err_kind = FE_NOMEM; return NULL; }
        m->pwork = w;
        m->pwork_cap = n;
    }
    return m->pwork;
}

FE_API void fe_release(fe_model *m) {
    fe_threads_stop(m);   /* the workers joined first: they use their arenas */
    free(m->work);
    m->work = NULL;
    m->work_cap = 0;
    free(m->pwork);
    m->pwork = NULL;
    m->pwork_cap = 0;
}

void fe_clip_points(const fe_model *m, double *X, int N) {
    const int n = fe_dim(m);
    int i, j;
    if (!m->has_bounds) return;
    for (i = 0; i < N; i++)
        for (j = 0; j < n; j++) {
            double *v = X + (size_t)i * n + j;
            if (*v < m->lower[j]) *v = m->lower[j];
            if (*v > m->upper[j]) *v = m->upper[j];
        }
}

int fe_failed(fe_model *m, int rc) {
    if (rc == FE_NOT_PD) m->err_kind = FE_NOT_PD;
    return rc;
}
