/*
 * More than one core: the members of a batch (the sigma points of a UKF step, the columns
 * of a finite-difference Jacobian, their outputs) spread over n FMU instances, each driven
 * by its own thread. The caller's thread takes the first chunk on the model's own instance;
 * n - 1 persistent workers (created by fe_threads_start, joined by fe_threads_stop) take
 * the others, each on its own fe_model (its own instance, arena and error record; the rest
 * copied from the caller's) with the inputs the caller last set (fe_model.u_keep).
 *
 * Exactness: fe_rk_substep and fe_output_batch treat each member by its own arithmetic
 * (row by row, the same operations in the same order whatever the batch), so a member
 * computed in a chunk has the bits it has in the whole batch; only the partition changes.
 * Members are cut into contiguous chunks, each as long on its core as the workers' measured
 * speed makes it (fe_pool.speed; at the start, N = q n + r into chunks of q + 1, the first
 * r, and q). The weighted outer product of the UKF's predicted covariance
 * (fe_weighted_outer_rows: about n^3 products, as much work as the FMU's on a large plant)
 * is shared out by rows the same way (TASK_OUTER): each element still sums its terms in
 * point order; a symmetric product sums each row up to the diagonal only, so its rows are
 * cut where the chunks get their shares of the elements (outer_rows_of).
 *
 * The factor of a covariance and the sigma points it gives (TASK_FACTORED,
 * fe_threads_factored): the caller factors column by column while the workers make and run
 * the members whose columns are done (the UKF's Cholesky-Crout is final column by column,
 * and X_i = x +/- gamma L[:, i]); the same bits as the factor made first.
 *
 * Errors: where any chunk fails (an FMI call, a non-finite state) the batch is rerun on
 * the caller's instance alone, from the members as they came in, so the step ends with
 * exactly the error (member, time, state) or the result that one thread gives.
 *
 * The isolation breadcrumb (fe_model.crumb_fn, crumb_time) is the process's one, which the
 * caller's thread writes before its calls. A worker writes its own cell (fe_crumb_cell, a
 * cache line of its own: one line written by every thread before every FMI call cost a
 * fifth of a step on the 100-state chain where the two vCPUs' caches are far apart), and
 * the caller, waiting on a worker past the spin window, copies a busy worker's cell into
 * the breadcrumb every CRUMB_COPY_NS, so that a worker's call that does not return is the
 * one a watchdog names; a crash inside a worker's call is named by the last call the
 * caller made or copied.
 *
 * Without POSIX threads (Windows) fe_threads_start refuses (FE_NOMEM) and nothing changes.
 */
#include "threads.h"
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "fmu_calls.h"
#include "linalg.h"
#include "model.h"
#include "rk.h"
#include "ukf.h"

#define TASK_PROPAGATE 1
#define TASK_OUTPUTS 2
#define TASK_OUTER 3      /* rows of a weighted outer product (no FMU call) */
#define TASK_FACTORED 4   /* sigma points from a factor made meanwhile, then their batch */

#ifndef _WIN32
#include <pthread.h>
#include <stdatomic.h>

#include <sched.h>

#include <time.h>

/* A hand-off first polls for up to SPIN_NS before it sleeps on the condition variable: on a
 * quiet machine a batch changes hands in well under a microsecond instead of a wake-up's
 * tens to hundreds (a virtual machine's idle core is woken by its host). The first
 * PAUSE_ROUNDS polls wait with the processor's spin-wait hint (a few microseconds, which
 * covers most hand-offs within a step, and fewer polls than a hypervisor's pause-loop
 * detection counts before it takes the core away); the later ones yield the core between
 * polls, so that on a loaded machine the thread being waited for can run (a yield costs
 * about a microsecond). The window spans the serial part of a step between two batches
 * (its Cholesky factors and moments: tens of microseconds at 50 states; at 100 states it
 * sometimes outlasts the window, and a thread sleeps between two batches). */
#define SPIN_NS 200000L
#define PAUSE_ROUNDS 256

static inline void relax(int round) {
#if defined(__GNUC__) && (defined(__x86_64__) || defined(__i386__))
    if (round < PAUSE_ROUNDS) { __builtin_ia32_pause(); return; }
#elif defined(__GNUC__) && defined(__aarch64__)
    if (round < PAUSE_ROUNDS) { __asm__ __volatile__("yield"); return; }
#endif
    (void)round;
    sched_yield();
}

static long long now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

/* Poll for at most SPIN_NS until *word differs from value (spin_wait_ulong) or is zero
 * (spin_wait_zero); nonzero when the wait is over, 0 when the caller must sleep on it. */
static int spin_wait_ulong(atomic_ulong *word, unsigned long value) {
    const long long end = now_ns() + SPIN_NS;
    int round = 0;
    while (atomic_load(word) == value) {
        relax(round);
        if ((++round & 15) == 0 && now_ns() > end) return 0;
    }
    return 1;
}

static int spin_wait_zero(atomic_int *word) {
    const long long end = now_ns() + SPIN_NS;
    int round = 0;
    while (atomic_load(word)) {
        relax(round);
        if ((++round & 15) == 0 && now_ns() > end) return 0;
    }
    return 1;
}

typedef struct fe_pool fe_pool;

/* A worker's breadcrumb (its code and time, as fe_model.crumb_fn / crumb_time), busy while
 * it runs a chunk; one cache line each. */
typedef struct {
    int fn;
    atomic_int busy;
    double time;
    char line[48];
} fe_crumb_cell;

_Static_assert(sizeof(fe_crumb_cell) == 64, "a breadcrumb cell is one cache line");

#define CRUMB_COPY_NS 20000000L

typedef struct {
    fe_pool *pool;
    int index;
    pthread_t thread;
} fe_slot;

struct fe_pool {
    int n;                 /* instances, the caller's included */
    fe_crumb_cell *cells;  /* n (the workers' 1 .. n - 1), or NULL: no breadcrumb */
    fe_model **models;     /* n: models[0] is the caller's */
    fe_slot *slots;        /* n - 1 workers */
    int *rc;               /* n: each chunk's outcome */
    double *X0;            /* the batch as it came in (each chunk copies its members) */
    size_t X0_cap;
    pthread_mutex_t mu;
    pthread_cond_t go, done;
    atomic_ulong generation;  /* one more per task (written under mu) */
    atomic_int pending;       /* workers still on the task */
    atomic_int stop;
    /* the task */
    int kind, N;
    double t0, t1;
    double *X, *Y;
    int outer_N, outer_a, outer_b;        /* TASK_OUTER: N points, P a x b (rows: N above) */
    const double *W, *Da, *Db;
    /* TASK_FACTORED (fe_threads_factored): the caller factors fP into fL, publishing each
     * column as it is final (columns: how many, -1 where fP is not positive definite),
     * then takes members 0 .. first - 1; each worker makes its members' sigma points of
     * fmean as their columns come (fDx: their deviations) and runs them as task sub */
    int sub;
    const double *fP, *fmean;
    double *fL, *fDx, fgamma;
    double *fLt;           /* fL by columns: the workers read a column once made, from lines
                            * the caller no longer writes */
    size_t fLt_cap;
    char line0[64];        /* columns alone on its cache line: the workers poll it */
    atomic_int columns;
    char line1[64];
    int first;
    double shift[2];       /* per sub: the caller's members fewer than its share */
    /* the split follows the cores as they run: speed is a worker's work per second over
     * the caller's (1 at the start, then from each task long enough to time: another
     * process on a core, or a virtual machine's host, slows one thread and not the other),
     * and each chunk's share of the work is as long on its core (caller_share) */
    double speed;
    long long t_start, *end_ns;   /* the task's start, each chunk's end */
    double *work;                 /* each chunk's work (members or products) */
};

/* Tasks shorter than this on any core leave speed as it is (a wake-up's latency would
 * weigh in them). */
#define TIMED_NS 50000LL

/* The caller's share of a task, the workers' time per unit of work speed times its own. */
static double caller_share(const fe_pool *p) {
    return 1.0 / (1.0 + (p->n - 1) * p->speed);
}

/* Chunk i of N units after the caller's first: the caller 0 .. first - 1, the workers
 * the rest evenly. */
static void chunk_after(const fe_pool *p, int first, int i, int *lo, int *cnt) {
    const int rest = p->N - first, q = rest / (p->n - 1), r = rest % (p->n - 1), j = i - 1;
    if (i == 0) {
        *lo = 0;
        *cnt = first;
        return;
    }
    *cnt = q + (j < r);
    *lo = first + j * q + (j < r ? j : r);
}

/* The caller's units of N (members, or rows of a product): its share, one at least and
 * one at least left for each worker; at speed 1, N = q n + r is cut into chunks of q + 1
 * (the first r) and q. */
static int caller_units(const fe_pool *p) {
    int first;
    if (p->speed == 1.0 || p->N < p->n) return p->N / p->n + (p->N % p->n > 0);
    first = (int)lround(p->N * caller_share(p));
    return first < 1 ? 1 : first > p->N - (p->n - 1) ? p->N - (p->n - 1) : first;
}

/* Chunk i of the rows of a symmetric outer product, which sums row r's first r + 1
 * elements: rows a sqrt(F_i) .. a sqrt(F_(i+1)), F_i the work before chunk i (the
 * caller's share, then the rest evenly), so that each chunk's elements take as long. */
static void outer_rows_of(const fe_pool *p, int i, int *lo, int *cnt) {
    const int a = p->outer_a;
    const double f = caller_share(p);
    const double F0 = i == 0 ? 0.0 : f + (1.0 - f) * (i - 1) / (p->n - 1);
    const double F1 = f + (1.0 - f) * i / (p->n - 1);
    const int b0 = (int)floor(a * sqrt(F0) + 0.5);
    const int b1 = i == p->n - 1 ? a : (int)floor(a * sqrt(F1) + 0.5);
    *lo = b0;
    *cnt = b1 - b0;
}

/* speed from the task just done (its chunks' work and ends), a moving average. */
static void measure_speed(fe_pool *p) {
    const long long t0 = p->end_ns[0] - p->t_start;
    long long tw = 0;
    double ww = 0.0, seen;
    int i;
    if (p->kind == TASK_FACTORED || t0 < TIMED_NS || p->work[0] <= 0.0) return;
    for (i = 1; i < p->n; i++) {
        const long long ti = p->end_ns[i] - p->t_start;
        if (ti < TIMED_NS || p->work[i] <= 0.0) return;
        tw += ti;
        ww += p->work[i];
    }
    seen = (ww / (double)tw) / (p->work[0] / (double)t0);
    seen = 0.75 * p->speed + 0.25 * seen;
    p->speed = seen < 0.25 ? 0.25 : seen > 4.0 ? 4.0 : seen;
}

/* The column of the factor sigma point i of 2 d + 1 is made from (-1: none, the mean). */
static int column_of(int d, int i) {
    return i == 0 ? -1 : i <= d ? i - 1 : i - d - 1;
}

/* Column j = columns - 1 of the factor copied to fLt; the count published every eighth of
 * the columns (each store takes the polled line from the workers' cores; below 16 columns,
 * once at the end), or -1 at once. */
static void publish_column(void *ctx, int columns) {
    fe_pool *p = (fe_pool *)ctx;
    const int n = p->models[0]->nx, every = n < 16 ? n : n / 8;
    if (columns > 0) {
        const int j = columns - 1;
        double *c = p->fLt + (size_t)j * n;
        int i;
        for (i = 0; i < j; i++) c[i] = 0.0;
        for (i = j; i < n; i++) c[i] = p->fL[(size_t)i * n + j];
        if (columns % every != 0 && columns != n) return;
    }
    atomic_store_explicit(&p->columns, columns, memory_order_release);
}

/* Members lo .. lo + cnt - 1 of task sub on instance w (K, Xi, acc: its scratch). */
static int sub_batch(fe_pool *p, fe_model *w, int lo, int cnt, double *K, double *Xi,
                     double *acc) {
    const fe_model *m = p->models[0];
    int rc;
    w->chunk = 1;
    w->chunk_base = lo;
    rc = p->sub == TASK_PROPAGATE
        ? fe_rk_propagate(w, p->X + (size_t)lo * m->nx, cnt, p->t0, p->t1, K, Xi, acc)
        : fe_output_batch(w, p->t0, p->X + (size_t)lo * m->nx, cnt, p->Y + (size_t)lo * m->ny);
    w->chunk = 0;
    return rc;
}

/* Members lo .. hi - 1, all on one side of the mean (or the mean and those after it), so
 * each needs a later column than the one before: as many at a time as have their columns. */
static int factored_side(fe_pool *p, fe_model *w, int lo, int hi, double *K, double *Xi,
                         double *acc) {
    const fe_model *m = p->models[0];
    const int d = m->nx;
    int round = 0;
    while (lo < hi) {
        const int ready = atomic_load_explicit(&p->columns, memory_order_acquire);
        int end = lo;
        if (ready < 0) return FE_NOT_PD;
        while (end < hi && column_of(d, end) < ready) end++;
        if (end == lo) {
            relax(round++);
            continue;
        }
        fe_sigma_rows(m, p->fmean, p->fLt, 1, m->nx, p->fgamma, p->X, p->fDx, lo, end - lo);
        TRY(sub_batch(p, w, lo, end - lo, K, Xi, acc));
        lo = end;
    }
    return FE_OK;
}

/* TASK_FACTORED's members lo .. lo + cnt - 1: the side whose columns come first, first. */
static int factored_members(fe_pool *p, fe_model *w, int lo, int cnt, double *K, double *Xi,
                            double *acc) {
    const int d = p->models[0]->nx, hi = lo + cnt;
    const int plus_hi = hi < d + 1 ? hi : d + 1, minus_lo = lo > d + 1 ? lo : d + 1;
    if (plus_hi > lo && minus_lo < hi && column_of(d, minus_lo) < column_of(d, lo)) {
        TRY(factored_side(p, w, minus_lo, hi, K, Xi, acc));
        return factored_side(p, w, lo, plus_hi, K, Xi, acc);
    }
    if (plus_hi > lo) TRY(factored_side(p, w, lo, plus_hi, K, Xi, acc));
    return minus_lo < hi ? factored_side(p, w, minus_lo, hi, K, Xi, acc) : FE_OK;
}

/* Chunk i of the task on instance i; the caller's chunk (i = 0) in its scratch K, Xi, acc. */
static int run_chunk(fe_pool *p, int i, double *K, double *Xi, double *acc) {
    fe_model *w = p->models[i], *m = p->models[0];
    const int nx = m->nx;
    const int sym = p->kind == TASK_OUTER
                    && fe_outer_symmetric(p->outer_a, p->outer_b, p->Da, p->Db);
    int lo, cnt, rc;
    if (sym)
        outer_rows_of(p, i, &lo, &cnt);
    else   /* a factored task's caller share is p->first (balance) */
        chunk_after(p, p->kind == TASK_FACTORED ? p->first : caller_units(p), i, &lo, &cnt);
    if (p->kind == TASK_FACTORED && i == 0
        && fe_chol_columns(nx, p->fP, p->fL, publish_column, p))
        return FE_NOT_PD;
    p->work[i] = p->kind != TASK_OUTER ? cnt
                 : sym ? (double)cnt * lo + 0.5 * cnt * (cnt + 1.0) : (double)cnt * p->outer_b;
    if (cnt == 0) return FE_OK;
    if (p->kind == TASK_OUTER) {
        fe_weighted_outer_rows(p->outer_N, p->outer_a, p->outer_b, p->W, p->Da, p->Db, p->Y,
                               lo, cnt);
        return FE_OK;
    }
    if (p->kind == TASK_PROPAGATE)   /* its members as they came in (a failure reruns them) */
        memcpy(p->X0 + (size_t)lo * nx, p->X + (size_t)lo * nx, sizeof(double) * cnt * nx);
    if (i > 0) {
        w->err_kind = FE_OK;
        TRY(fe_reals(w, 1, w->u_vr, w->nu, m->u_keep, -1));
        if (p->kind == TASK_PROPAGATE || (p->kind == TASK_FACTORED && p->sub == TASK_PROPAGATE)) {
            if (fe_arena(w, fe_rk_scratch(w, cnt))) return FE_NOMEM;
            K = fe_take(w, (size_t)w->stages * cnt * nx);
            Xi = fe_take(w, (size_t)cnt * nx);
            acc = fe_take(w, (size_t)cnt * nx);
        }
    }
    if (p->kind == TASK_FACTORED) return factored_members(p, w, lo, cnt, K, Xi, acc);
    w->chunk = 1;
    w->chunk_base = lo;
    if (p->kind == TASK_PROPAGATE)
        rc = fe_rk_propagate(w, p->X + (size_t)lo * nx, cnt, p->t0, p->t1, K, Xi, acc);
    else
        rc = fe_output_batch(w, p->t0, p->X + (size_t)lo * nx, cnt, p->Y + (size_t)lo * m->ny);
    w->chunk = 0;
    return rc;
}

static void *worker_main(void *arg) {
    fe_slot *s = (fe_slot *)arg;
    fe_pool *p = s->pool;
    unsigned long seen = 0;
    for (;;) {
        if (!spin_wait_ulong(&p->generation, seen)) {
            pthread_mutex_lock(&p->mu);
            while (atomic_load(&p->generation) == seen && !atomic_load(&p->stop))
                pthread_cond_wait(&p->go, &p->mu);
            pthread_mutex_unlock(&p->mu);
        }
        if (atomic_load(&p->stop)) return NULL;
        seen = atomic_load(&p->generation);
        if (p->cells) atomic_store(&p->cells[s->index].busy, 1);
        p->rc[s->index] = run_chunk(p, s->index, NULL, NULL, NULL);
        p->end_ns[s->index] = now_ns();
        if (p->cells) atomic_store(&p->cells[s->index].busy, 0);
        if (atomic_fetch_sub(&p->pending, 1) == 1) {   /* the last: wake the caller */
            pthread_mutex_lock(&p->mu);
            pthread_cond_signal(&p->done);
            pthread_mutex_unlock(&p->mu);
        }
    }
}

/* A busy worker's breadcrumb into the process's (the caller waits on it). */
static void show_worker_crumb(fe_pool *p) {
    const fe_model *m = p->models[0];
    int i;
    if (!p->cells) return;
    for (i = 1; i < p->n; i++)
        if (atomic_load(&p->cells[i].busy)) {
            *m->crumb_fn = p->cells[i].fn;
            if (m->crumb_time) *m->crumb_time = p->cells[i].time;
            return;
        }
}

/* The task on every instance; FE_OK, or the first chunk's nonzero code. The workers' FMI
 * calls are added to the caller's count. */
static int dispatch(fe_pool *p, double *K, double *Xi, double *acc) {
    int i, rc = FE_OK;
    pthread_mutex_lock(&p->mu);
    atomic_store(&p->pending, p->n - 1);
    p->t_start = now_ns();
    atomic_fetch_add(&p->generation, 1);
    pthread_cond_broadcast(&p->go);
    pthread_mutex_unlock(&p->mu);
    p->rc[0] = run_chunk(p, 0, K, Xi, acc);
    p->end_ns[0] = now_ns();
    if (!spin_wait_zero(&p->pending)) {
        pthread_mutex_lock(&p->mu);
        while (atomic_load(&p->pending)) {
            struct timespec until;
            show_worker_crumb(p);
            clock_gettime(CLOCK_REALTIME, &until);
            until.tv_nsec += CRUMB_COPY_NS;
            if (until.tv_nsec >= 1000000000L) { until.tv_sec++; until.tv_nsec -= 1000000000L; }
            pthread_cond_timedwait(&p->done, &p->mu, &until);
        }
        pthread_mutex_unlock(&p->mu);
    }
    for (i = 0; i < p->n; i++) {
        if (i > 0) {
            p->models[0]->n_calls += p->models[i]->n_calls;
            p->models[i]->n_calls = 0;
        }
        if (p->rc[i] && !rc) rc = p->rc[i];
    }
    if (rc == FE_OK) measure_speed(p);
    return rc;
}

/* Room for len doubles in the pool's buffer *buf (capacity *cap): the batch as it came in,
 * which each chunk copies there before it propagates its members (a failed chunk reruns
 * the batch), or the factor by columns; FE_NOMEM when out of memory. */
static int room(fe_model *m, double **buf, size_t *cap, size_t len) {
    if (len > *cap) {
        double *w = (double *)realloc(*buf, len * sizeof(double));
        if (!w) { m->err_kind = FE_NOMEM; return FE_NOMEM; }
        *buf = w;
        *cap = len;
    }
    return FE_OK;
}

/* The batch on the caller's instance alone, as one thread runs it (after a failed chunk). */
static int rerun_alone(fe_model *m, int kind, double *X, int N, double t0, double t1,
                       double *K, double *Xi, double *acc, double *Y) {
    int rc;
    m->err_kind = FE_OK;
    m->chunk = 1;       /* the members keep their numbers (N > 1) and the pool stays out */
    m->chunk_base = 0;
    rc = kind == TASK_PROPAGATE ? fe_rk_propagate(m, X, N, t0, t1, K, Xi, acc)
                                : fe_output_batch(m, t0, X, N, Y);
    m->chunk = 0;
    return rc;
}

int fe_threads_propagate(fe_model *m, double *X, int N, double t0, double t1, double *K,
                         double *Xi, double *acc) {
    fe_pool *p = (fe_pool *)m->pool;
    const size_t len = (size_t)N * m->nx;
    TRY(room(m, &p->X0, &p->X0_cap, len));
    p->kind = TASK_PROPAGATE;
    p->N = N;
    p->t0 = t0;
    p->t1 = t1;
    p->X = X;
    if (dispatch(p, K, Xi, acc) == FE_OK) return FE_OK;
    memcpy(X, p->X0, len * sizeof(double));
    return rerun_alone(m, TASK_PROPAGATE, X, N, t0, t1, K, Xi, acc, NULL);
}

int fe_threads_outputs(fe_model *m, double t, const double *X, int N, double *Y) {
    fe_pool *p = (fe_pool *)m->pool;
    p->kind = TASK_OUTPUTS;
    p->N = N;
    p->t0 = p->t1 = t;
    p->X = (double *)X;
    p->Y = Y;
    if (dispatch(p, NULL, NULL, NULL) == FE_OK) return FE_OK;
    return rerun_alone(m, TASK_OUTPUTS, (double *)X, N, t, t, NULL, NULL, NULL, Y);
}

/* The caller's share of the next TASK_FACTORED of kind sub, from the last one's ends: its
 * members fewer than caller_units by shift[sub], which counts the factor's time in members.
 * A member moved from the caller to the workers takes about tau n / (n - 1) off the
 * difference of their ends, tau a worker's time per member; shift moves a quarter of the
 * way there each task (at most one member), so that a late wake-up or the first task's
 * cold caches do not throw the split. Only the timing depends on the split, not the bits. */
static void balance(fe_pool *p, int sub) {
    const int rest = p->N - p->first, per = (rest + p->n - 2) / (p->n - 1);
    const int base = caller_units(p);
    long long workers = 0;
    double tau, step, shift;
    int i;
    for (i = 1; i < p->n; i++)
        if (p->end_ns[i] - p->t_start > workers) workers = p->end_ns[i] - p->t_start;
    if (per == 0 || workers <= 0) return;
    tau = (double)workers / per;
    step = 0.25 * (double)(p->end_ns[0] - p->t_start - workers) / (tau * p->n / (p->n - 1));
    step = step > 1.0 ? 1.0 : step < -1.0 ? -1.0 : step;
    shift = p->shift[sub] + step;   /* first = base - shift in 0 .. N - (n - 1) */
    p->shift[sub] = shift < base - (p->N - (p->n - 1)) ? base - (p->N - (p->n - 1))
                    : shift > base ? base : shift;
}

int fe_threads_factored(fe_model *m, int outputs, const double *P, double *L,
                        const double *mean, double gamma, double *X, double *Dx, double t0,
                        double t1, double *K, double *Xi, double *acc, double *Y) {
    fe_pool *p = (fe_pool *)m->pool;
    const int d = m->nx, N = 2 * d + 1, sub = outputs ? TASK_OUTPUTS : TASK_PROPAGATE;
    int base, rc;
    TRY(room(m, &p->fLt, &p->fLt_cap, (size_t)d * d));
    p->kind = TASK_FACTORED;
    p->sub = sub;
    p->N = N;
    p->t0 = t0;
    p->t1 = t1;
    p->X = X;
    p->Y = Y;
    p->fP = P;
    p->fL = L;
    p->fmean = mean;
    p->fgamma = gamma;
    p->fDx = Dx;
    base = caller_units(p);
    p->first = base - (int)lround(p->shift[outputs]);
    if (p->first > N - (p->n - 1)) p->first = N - (p->n - 1);   /* a member for each worker */
    if (p->first < 0) p->first = 0;
    atomic_store(&p->columns, 0);
    rc = dispatch(p, K, Xi, acc);
    if (atomic_load(&p->columns) < 0) {
        m->err_kind = FE_NOT_PD;
        return FE_NOT_PD;
    }
    if (rc == FE_OK) {
        balance(p, outputs);
        return FE_OK;
    }
    fe_sigma_rows(m, mean, L, d, 1, gamma, X, Dx, 0, N);   /* a chunk failed: all again, alone */
    return rerun_alone(m, sub, X, N, t0, t1, K, Xi, acc, Y);
}

/* An outer product of fewer products runs on the caller's thread: sharing it out costs two
 * hand-offs (a few microseconds), more than half of 32768 products take. */
#define OUTER_MIN_PRODUCTS 32768

int fe_threads_outer(fe_model *m, int N, int a, int b, const double *W, const double *Da,
                     const double *Db, double *P) {
    fe_pool *p = (fe_pool *)m->pool;
    if (!p || m->chunk || a < 2 * p->n || (size_t)N * a * b < OUTER_MIN_PRODUCTS) return 0;
    p->kind = TASK_OUTER;
    p->N = a;   /* the rows are shared out */
    p->outer_N = N;
    p->outer_a = a;
    p->outer_b = b;
    p->W = W;
    p->Da = Da;
    p->Db = Db;
    p->Y = P;
    dispatch(p, NULL, NULL, NULL);
    return 1;
}

static void free_pool(fe_pool *p) {
    free(p->models);
    free(p->slots);
    free(p->rc);
    free(p->X0);
    free(p->end_ns);
    free(p->cells);
    free(p->work);
    free(p->fLt);
    free(p);
}

/* n instances: m's own and extra[0 .. n-2], each an fe_model filled as m is but for its
 * FMU instance (and its own err_state, work, pwork); m->u_keep must hold nu doubles. The
 * workers start and wait; FE_NOMEM when they cannot (nothing changed). */
FE_API int fe_threads_start(fe_model *m, int n, fe_model *extra) {
    fe_pool *p;
    int i, started = 0;
    fe_threads_stop(m);
    if (n <= 1) return FE_OK;
    if (!m->u_keep && m->nu > 0) return FE_NOMEM;
    p = (fe_pool *)calloc(1, sizeof(fe_pool));
    if (!p) return FE_NOMEM;
    p->n = n;
    p->models = (fe_model **)calloc((size_t)n, sizeof(fe_model *));
    p->slots = (fe_slot *)calloc((size_t)n, sizeof(fe_slot));
    p->rc = (int *)calloc((size_t)n, sizeof(int));
    p->end_ns = (long long *)calloc((size_t)n, sizeof(long long));
    p->work = (double *)calloc((size_t)n, sizeof(double));
    p->speed = 1.0;
    if (!p->models || !p->slots || !p->rc || !p->end_ns || !p->work) {
        free_pool(p);
        return FE_NOMEM;
    }
    if (m->crumb_fn) {
        p->cells = (fe_crumb_cell *)aligned_alloc(64, sizeof(fe_crumb_cell) * (size_t)n);
        if (!p->cells) { free_pool(p); return FE_NOMEM; }
        memset(p->cells, 0, sizeof(fe_crumb_cell) * (size_t)n);
    }
    p->models[0] = m;
    for (i = 1; i < n; i++) {
        p->models[i] = extra + (i - 1);
        p->models[i]->pool = NULL;
        p->models[i]->chunk = 0;
        if (p->cells) {   /* its own cell, not the process's line */
            p->models[i]->crumb_fn = &p->cells[i].fn;
            p->models[i]->crumb_time = m->crumb_time ? &p->cells[i].time : NULL;
        }
    }
    pthread_mutex_init(&p->mu, NULL);
    pthread_cond_init(&p->go, NULL);
    pthread_cond_init(&p->done, NULL);
    for (i = 1; i < n; i++) {
        p->slots[i].pool = p;
        p->slots[i].index = i;
        if (pthread_create(&p->slots[i].thread, NULL, worker_main, &p->slots[i])) break;
        started++;
    }
    if (started < n - 1) {   /* stop those that started */
        pthread_mutex_lock(&p->mu);
        atomic_store(&p->stop, 1);
    atomic_fetch_add(&p->generation, 1);
        pthread_cond_broadcast(&p->go);
        pthread_mutex_unlock(&p->mu);
        for (i = 1; i <= started; i++) pthread_join(p->slots[i].thread, NULL);
        pthread_mutex_destroy(&p->mu);
        pthread_cond_destroy(&p->go);
        pthread_cond_destroy(&p->done);
        free_pool(p);
        return FE_NOMEM;
    }
    m->pool = p;
    return FE_OK;
}

/* The workers joined, their arenas freed, m back to one thread (idempotent). */
FE_API void fe_threads_stop(fe_model *m) {
    fe_pool *p = (fe_pool *)m->pool;
    int i;
    if (!p) return;
    pthread_mutex_lock(&p->mu);
    atomic_store(&p->stop, 1);
    atomic_fetch_add(&p->generation, 1);
    pthread_cond_broadcast(&p->go);
    pthread_mutex_unlock(&p->mu);
    for (i = 1; i < p->n; i++) {
        pthread_join(p->slots[i].thread, NULL);
        fe_release(p->models[i]);
    }
    pthread_mutex_destroy(&p->mu);
    pthread_cond_destroy(&p->go);
    pthread_cond_destroy(&p->done);
    m->pool = NULL;
    free_pool(p);
}

#else  /* no POSIX threads: one thread */

int fe_threads_propagate(fe_model *m, double *X, int N, double t0, double t1, double *K,
                         double *Xi, double *acc) {
    return fe_rk_propagate(m, X, N, t0, t1, K, Xi, acc);
}

int fe_threads_outputs(fe_model *m, double t, const double *X, int N, double *Y) {
    return fe_output_batch(m, t, X, N, Y);
}

int fe_threads_factored(fe_model *m, int outputs, const double *P, double *L,
                        const double *mean, double gamma, double *X, double *Dx, double t0,
                        double t1, double *K, double *Xi, double *acc, double *Y) {
    const int N = 2 * m->nx + 1;
    TRY(fe_chol(m->nx, P, L));
    fe_sigma_rows(m, mean, L, m->nx, 1, gamma, X, Dx, 0, N);
    return outputs ? fe_output_batch(m, t0, X, N, Y) : fe_rk_propagate(m, X, N, t0, t1, K, Xi, acc);
}

int fe_threads_outer(fe_model *m, int N, int a, int b, const double *W, const double *Da,
                     const double *Db, double *P) {
    (void)m; (void)N; (void)a; (void)b; (void)W; (void)Da; (void)Db; (void)P;
    return 0;
}

FE_API int fe_threads_start(fe_model *m, int n, fe_model *extra) {
    (void)extra;
    return n <= 1 ? FE_OK : FE_NOMEM;
}

FE_API void fe_threads_stop(fe_model *m) { m->pool = NULL; }

#endif
