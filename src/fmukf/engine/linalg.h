/* Dense linear algebra, row-major; lower factors L with P = L L^T (linalg.c). */
#ifndef FMUKF_ENGINE_LINALG_H
#define FMUKF_ENGINE_LINALG_H

#include <math.h>
#include <string.h>
#include <stddef.h>
#include "engine.h"

/* nonzero when every one of the n values is finite */
static inline int fe_all_finite(const double *x, size_t n) {
    size_t i;
    for (i = 0; i < n; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

#if defined(__GNUC__)
typedef double fe_pair __attribute__((vector_size(16)));   /* two doubles, one SIMD register */
#endif

/* dst[e] = x[e] + a y[e] for n elements (dst may be x or y): each element rounded as the
 * scalar expression rounds it, two at a time where the compiler has vector types */
static inline void fe_axpy_to(double *dst, const double *x, double a, const double *y,
                              size_t n) {
    size_t e = 0;
#if defined(__GNUC__)
    const fe_pair av = {a, a};
    for (; e + 2 <= n; e += 2) {
        fe_pair xv, yv;
        memcpy(&xv, x + e, sizeof xv);
        memcpy(&yv, y + e, sizeof yv);
        xv += av * yv;
        memcpy(dst + e, &xv, sizeof xv);
    }
#endif
    for (; e < n; e++) dst[e] = x[e] + a * y[e];
}

/* dst[e] = a y[e] for n elements, as fe_axpy_to */
static inline void fe_scale_to(double *dst, double a, const double *y, size_t n) {
    size_t e = 0;
#if defined(__GNUC__)
    const fe_pair av = {a, a};
    for (; e + 2 <= n; e += 2) {
        fe_pair yv;
        memcpy(&yv, y + e, sizeof yv);
        yv *= av;
        memcpy(dst + e, &yv, sizeof yv);
    }
#endif
    for (; e < n; e++) dst[e] = a * y[e];
}

/* L (n x n, lower) with A = L L^T; FE_NOT_PD when A is not positive definite */
FE_API int fe_chol(int n, const double *A, double *L);
/* fe_chol calling done(ctx, j + 1) once column j of L is final (-1: not positive definite) */
int fe_chol_columns(int n, const double *A, double *L, void (*done)(void *, int), void *ctx);
/* x := L^-1 x */
void fe_solve_lower(int n, const double *L, double *x);
/* x := L^-T x */
void fe_solve_lower_t(int n, const double *L, double *x);
/* P := (P + P^T) / 2 */
void fe_symmetrize(int n, double *P);
/* C (r x c) = A (r x k) B (k x c) */
void fe_matmul(int r, int k, int c, const double *A, const double *B, double *C);
/* C (r x c) = A (r x k) B^T (B c x k) */
void fe_matmul_bt(int r, int k, int c, const double *A, const double *B, double *C);
/* L (n x n, lower, non-negative diagonal) with L L^T = A A^T, A n x p; W: n x p scratch */
void fe_tria(int n, int p, const double *A, double *L, double *W);
/* L := chol(L L^T + sign x x^T); x is overwritten */
int fe_rank_one(int n, double *L, double *x, double sign);
/* FE_NOT_PD unless L is finite with a positive diagonal */
int fe_check_chol(int n, const double *L);
/* K (n x mm) = Pxz S^-1, S = Ls Ls^T */
void fe_gain(int n, int mm, const double *Pxz, const double *Ls, double *K);
/* out = (|Ls^-1 nu|^2, log det S); w: mm scratch, Ls^-1 nu on return */
void fe_nis_logdet(int mm, const double *Ls, const double *nu, double *w, double *out);

#endif
