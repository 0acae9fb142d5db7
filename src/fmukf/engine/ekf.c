/*
 * The extended steps (EKF and SR-EKF): the Jacobian of the RK step (sensitivity, central
 * or forward differences), the output Jacobian, the parameter columns by central
 * differences, and the first-order output standard deviations of a run.
 */
#include "ekf.h"
#include "events.h"
#include <math.h>
#include <string.h>
#include "fmu_calls.h"
#include "gate.h"
#include "linalg.h"
#include "model.h"
#include "parameters.h"
#include "rk.h"

/* Finite-difference steps of fmukf.models.base.fd_steps for n entries: central
 * (eps^(1/3) max(|x_i|, nominal_i)), or forward (eps^(1/2) ...) with forward set. */
static void fd_steps_of(int n, const double *x, const double *nominals, int forward, double *h) {
    int i;
    const double e = pow(2.220446049250313e-16, forward ? 0.5 : 1.0 / 3.0);
    for (i = 0; i < n; i++) {
        double s = fmax(fabs(x[i]), fabs(nominals[i]));
        double hi;
        if (!(s > 0.0)) s = 1.0;
        hi = e * s;
        h[i] = (x[i] + hi) - x[i];
    }
}

static void fd_steps(int n, const double *x, const double *nominals, double *h) {
    fd_steps_of(n, x, nominals, 0, h);
}

/* Batch [x, x + E] with E = diag(h) (forward differences). */
static void fd_forward_batch(int n, const double *x, const double *h, double *X) {
    int i;
    for (i = 0; i < n + 1; i++) memcpy(X + (size_t)i * n, x, n * sizeof(double));
    for (i = 0; i < n; i++) X[(size_t)(1 + i) * n + i] = x[i] + h[i];
}

/* J (r x n, row stride ld) from the forward batch results Y (n+1 x r):
 * J[:, i] = (Y_{1+i} - Y_0) / h_i */
static void fd_forward_jacobian(int n, int r, const double *Y, const double *h, double *J,
                                int ld) {
    int i, j;
    for (j = 0; j < r; j++)
        for (i = 0; i < n; i++)
            J[(size_t)j * ld + i] = (Y[(size_t)(1 + i) * r + j] - Y[j]) / h[i];
}

/* Batch [x, x + E, x - E] with E = diag(h). */
static void fd_batch(int n, const double *x, const double *h, double *X) {
    int i;
    for (i = 0; i < 2 * n + 1; i++) memcpy(X + (size_t)i * n, x, n * sizeof(double));
    for (i = 0; i < n; i++) {
        X[(size_t)(1 + i) * n + i] = x[i] + h[i];
        X[(size_t)(1 + n + i) * n + i] = x[i] - h[i];
    }
}

/* J (r x n, row stride ld) from the central batch results Y (2n+1 x r):
 * J[:, i] = (Y_{1+i} - Y_{1+n+i}) / 2h_i */
static void fd_jacobian(int n, int r, const double *Y, const double *h, double *J, int ld) {
    int i, j;
    for (j = 0; j < r; j++)
        for (i = 0; i < n; i++)
            J[(size_t)j * ld + i] = (Y[(size_t)(1 + i) * r + j] - Y[(size_t)(1 + n + i) * r + j])
                                    / (2.0 * h[i]);
}

/* The central-difference rows of the parameter columns (fmukf.models.parameters,
 * ParameterAugmentedModel._parameter_columns): X (2 np x dim) holds x with zeta_j + h_j
 * (row j) and zeta_j - h_j (row np + j), h the steps of fd_steps with nominal 1. */
static void parameter_rows(const fe_model *m, const double *x, double *h, double *X) {
    const int n = fe_dim(m), nx = m->nx, np_ = m->np;
    int j;
    fd_steps(np_, x + nx, m->nominals + nx, h);
    for (j = 0; j < 2 * np_; j++) memcpy(X + (size_t)j * n, x, n * sizeof(double));
    for (j = 0; j < np_; j++) {
        X[(size_t)j * n + nx + j] = x[nx + j] + h[j];
        X[(size_t)(np_ + j) * n + nx + j] = x[nx + j] - h[j];
    }
}

/* J[:, nx + j] (rows r, row stride dim) = (Y_j - Y_{np+j}) / 2h_j for the results Y (2 np x c)
 * of parameter_rows, c >= r columns of which the first r are taken. */
static void parameter_columns(const fe_model *m, int r, int c, const double *Y, const double *h,
                              double *J) {
    const int n = fe_dim(m), np_ = m->np;
    int i, j;
    for (i = 0; i < r; i++)
        for (j = 0; j < np_; j++)
            J[(size_t)i * n + m->nx + j] = (Y[(size_t)j * c + i] - Y[(size_t)(np_ + j) * c + i])
                                           / (2.0 * h[j]);
}

/* yhat = h(x) and H (ny x n) = dh/dx at time t, the inputs already set, as
 * fmukf.models.fmu_me.FmuMEModel.output_jacobian: route 0 directional derivatives (one
 * unit seed per column), 1 central differences over the batch X (2n+1 x n) with outputs
 * Y (2n+1 x ny). seed, h: n scratch each. */
int fe_output_jacobian(fe_model *m, const double *x, double t, int route, double *H,
                       double *yhat, double *X, double *Y, double *seed, double *h) {
    const int n = fe_dim(m), nx = m->nx, ny = m->ny;
    int i, j;
    TRY(fe_parameters_of(m, x));   /* the plant columns at the mean parameters */
    if (route == 0) {
        if (m->events) {   /* as FmuMEModel._place: the member made ready at (t, x) */
            double t_next;
            TRY(fe_prepare_member(m, t, x, h, &t_next, -1));   /* the FMU holds h */
        } else {
            TRY(fe_set_time(m, t));
            TRY(fe_set_states(m, x, -1));
        }
        TRY(fe_reals(m, 0, m->y_vr, ny, yhat, -1));
        for (i = 0; i < nx; i++) seed[i] = 0.0;
        for (j = 0; j < nx; j++) {
            if (j) seed[j - 1] = 0.0;
            seed[j] = 1.0;
            TRY(fe_directional(m, m->y_vr, ny, m->x_vr, nx, seed, Y));
            for (i = 0; i < ny; i++) H[i * n + j] = Y[i];
        }
    } else {
        fd_steps(nx, x, m->nominals, h);
        fd_batch(nx, x, h, X);
        TRY(fe_output_batch(m, t, X, 2 * nx + 1, Y));
        memcpy(yhat, Y, ny * sizeof(double));
        fd_jacobian(nx, ny, Y, h, H, n);
    }
    if (m->np) {   /* dh/dzeta by central differences */
        parameter_rows(m, x, h, X);
        TRY(fe_output_members(m, t, X, 2 * m->np, Y));
        parameter_columns(m, ny, ny, Y, h, H);
    }
    return FE_OK;
}

/* route: 0 sensitivity through the RK step from directional derivatives; 1 central finite
 * differences of the whole step (2 nx + 1 members); 2 forward differences of the whole step
 * (nx + 1 members, the mean the first). F_out (n x n) receives the Jacobian. A plant with
 * events takes route 1 for route 0 (sensitivities do not hold across an event). */
FE_API int fe_ekf_predict(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                          const double *u, double t0, double t1, int route, const double *Q,
                          const double *Qs, double *mean_out, double *PL_out, double *F_out) {
    const int n = fe_dim(m), nx = m->nx, N = 2 * n + 1;
    double *FP, *h, *X, *scratch, *A, *W, *Fx, *K, *Xi, *acc;
    int i, j;
    const size_t need = 5 * (size_t)n * n + (size_t)nx * nx + n + (size_t)N * n
                        + fe_rk_scratch(m, N) + (route == 0 ? fe_sens_scratch(m) : 0);
    m->err_kind = FE_OK;
    m->at_known = 0;
    if (m->events && route == 0) route = 1;   /* sensitivities do not hold across events */
    if (fe_arena(m, need)) return FE_NOMEM;
    FP = fe_take(m, (size_t)n * n);
    A = fe_take(m, 2 * (size_t)n * n);
    W = fe_take(m, 2 * (size_t)n * n);
    Fx = fe_take(m, (size_t)nx * nx);
    h = fe_take(m, n);
    X = fe_take(m, (size_t)N * n);
    scratch = fe_take(m, fe_rk_scratch(m, N));
    K = scratch;
    Xi = scratch + (size_t)m->stages * N * n;
    acc = scratch + (size_t)(m->stages + 1) * N * n;
    TRY(fe_reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    TRY(fe_parameters_of(m, mean));   /* the plant block at the mean parameters */
    if (route == 0) {
        memcpy(mean_out, mean, nx * sizeof(double));
        for (i = 0; i < nx * nx; i++) Fx[i] = 0.0;
        for (i = 0; i < nx; i++) Fx[i * nx + i] = 1.0;
        TRY(fe_failed(m, fe_rk_sensitivity(m, mean_out, Fx, t0, t1,
                                           fe_take(m, fe_sens_scratch(m)))));
    } else if (route == 2) {
        fd_steps_of(nx, mean, m->nominals, 1, h);
        fd_forward_batch(nx, mean, h, X);
        TRY(fe_failed(m, fe_rk_propagate(m, X, nx + 1, t0, t1, K, Xi, acc)));
        memcpy(mean_out, X, nx * sizeof(double));
        fd_forward_jacobian(nx, nx, X, h, Fx, nx);
    } else {
        fd_steps(nx, mean, m->nominals, h);
        fd_batch(nx, mean, h, X);
        TRY(fe_failed(m, fe_rk_propagate(m, X, 2 * nx + 1, t0, t1, K, Xi, acc)));
        memcpy(mean_out, X, nx * sizeof(double));
        fd_jacobian(nx, nx, X, h, Fx, nx);
    }
    if (m->np == 0) {
        memcpy(F_out, Fx, sizeof(double) * n * n);
    } else {
        /* F = [[dx1/dx, dx1/dzeta], [0, I]], dx1/dzeta by central differences */
        for (i = 0; i < n * n; i++) F_out[i] = 0.0;
        for (i = 0; i < nx; i++)
            memcpy(F_out + (size_t)i * n, Fx + (size_t)i * nx, nx * sizeof(double));
        parameter_rows(m, mean, h, X);
        TRY(fe_failed(m, fe_propagate_members(m, X, 2 * m->np, t0, t1, K, Xi, acc)));
        parameter_columns(m, nx, n, X, h, F_out);
        for (i = nx; i < n; i++) {
            F_out[(size_t)i * n + i] = 1.0;
            mean_out[i] = mean[i];
        }
    }
    if (sqrt_form) {  /* L- = fe_tria([F L, Qs]) */
        fe_matmul(n, n, n, F_out, PL, FP);
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) {
                A[(size_t)i * 2 * n + j] = FP[i * n + j];
                A[(size_t)i * 2 * n + n + j] = Qs[i * n + j];
            }
        fe_tria(n, 2 * n, A, PL_out, W);
        return fe_failed(m, fe_check_chol(n, PL_out));
    }
    fe_matmul(n, n, n, F_out, PL, FP);
    fe_matmul_bt(n, n, n, FP, F_out, PL_out);
    for (i = 0; i < n * n; i++) PL_out[i] += Q[i];
    fe_symmetrize(n, PL_out);
    return fe_failed(m, fe_chol(n, PL_out, FP));
}

/* route: 0 directional derivatives of the outputs, 1 central finite differences. */
FE_API int fe_ekf_update(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                         const double *u, double t, const double *y, const int *mask,
                         const double *Rm, const double *Rs, int joseph, int route,
                         double *mean_out, double *PL_out, double *yhat, double *Ls_out,
                         double *stats) {
    const int n = fe_dim(m), ny = m->ny, N = 2 * n + 1;
    int idx[ny > 0 ? ny : 1];
    double *H, *Hm, *PHt, *S, *K, *nu, *w, *T1, *T2, *h, *X, *Y;
    int i, j, k, mm;
    m->err_kind = FE_OK;
    m->at_known = 0;
    mm = fe_measured(ny, mask, idx);
    {
        const int p = mm + n;
        if (fe_arena(m, 2 * (size_t)ny * n + 3 * (size_t)n * mm + (size_t)mm * mm + 2 * (size_t)mm
                         + 2 * (size_t)n * n + n + (size_t)N * n + (size_t)N * ny
                         + 3 * (size_t)p * p))
            return FE_NOMEM;
    }
    H = fe_take(m, (size_t)ny * n);
    Hm = fe_take(m, (size_t)ny * n);
    PHt = fe_take(m, (size_t)n * mm);
    K = fe_take(m, (size_t)n * mm);
    T2 = fe_take(m, (size_t)n * mm);
    S = fe_take(m, (size_t)mm * mm);
    nu = fe_take(m, mm);
    w = fe_take(m, mm);
    T1 = fe_take(m, 2 * (size_t)n * n);
    h = fe_take(m, n);
    X = fe_take(m, (size_t)N * n);
    Y = fe_take(m, (size_t)N * ny);
    TRY(fe_reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    TRY(fe_output_jacobian(m, mean, t, route, H, yhat, X, Y, T1, h));
    for (i = 0; i < mm; i++) {
        memcpy(Hm + (size_t)i * n, H + (size_t)idx[i] * n, n * sizeof(double));
        nu[i] = y[idx[i]] - yhat[idx[i]];
    }
    /* issue a per-element innovation gate here: it would drop entries of idx */
    if (sqrt_form) {
        /* fe_tria([[Rs, H L], [0, L]]) = [[S^(1/2), 0], [K S^(1/2), L+]] */
        const int p = mm + n;
        double *pre = fe_take(m, (size_t)p * p), *post = fe_take(m, (size_t)p * p);
        double *Wq = fe_take(m, (size_t)p * p);
        double *HL = T2;  /* mm x n fits n x mm */
        memset(pre, 0, sizeof(double) * p * p);
        fe_matmul(mm, n, n, Hm, PL, HL);
        for (i = 0; i < mm; i++) {
            for (j = 0; j < mm; j++) pre[(size_t)i * p + j] = Rs[i * mm + j];
            for (j = 0; j < n; j++) pre[(size_t)i * p + mm + j] = HL[(size_t)i * n + j];
        }
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) pre[(size_t)(mm + i) * p + mm + j] = PL[i * n + j];
        fe_tria(p, p, pre, post, Wq);
        for (i = 0; i < mm; i++)
            for (j = 0; j < mm; j++) Ls_out[i * mm + j] = post[(size_t)i * p + j];
        TRY(fe_failed(m, fe_check_chol(mm, Ls_out)));
        fe_nis_logdet(mm, Ls_out, nu, w, stats);  /* w = Ls^-1 nu */
        for (i = 0; i < n; i++) {
            double v = 0.0;
            for (k = 0; k < mm; k++) v += post[(size_t)(mm + i) * p + k] * w[k];
            mean_out[i] = mean[i] + v;
            for (j = 0; j < n; j++) PL_out[i * n + j] = post[(size_t)(mm + i) * p + mm + j];
        }
        return fe_failed(m, fe_check_chol(n, PL_out));
    }
    /* PHt = P H^T; S = H PHt + R; K = PHt S^-1 */
    fe_matmul_bt(n, n, mm, PL, Hm, PHt);
    fe_matmul(mm, n, mm, Hm, PHt, S);
    for (i = 0; i < mm * mm; i++) S[i] += Rm[i];
    fe_symmetrize(mm, S);
    TRY(fe_failed(m, fe_chol(mm, S, Ls_out)));
    fe_gain(n, mm, PHt, Ls_out, K);
    for (i = 0; i < n; i++) {
        double v = 0.0;
        for (j = 0; j < mm; j++) v += K[(size_t)i * mm + j] * nu[j];
        mean_out[i] = mean[i] + v;
    }
    fe_nis_logdet(mm, Ls_out, nu, w, stats);
    if (joseph) {
        /* (I - K H) P (I - K H)^T + K R K^T */
        double *IKH = T1, *M1 = T1 + (size_t)n * n;
        fe_matmul(n, mm, n, K, Hm, IKH);
        for (i = 0; i < n * n; i++) IKH[i] = -IKH[i];
        for (i = 0; i < n; i++) IKH[i * n + i] += 1.0;
        fe_matmul(n, n, n, IKH, PL, M1);
        fe_matmul_bt(n, n, n, M1, IKH, PL_out);
        fe_matmul(n, mm, mm, K, Rm, T2);
        fe_matmul_bt(n, mm, n, T2, K, M1);
        for (i = 0; i < n * n; i++) PL_out[i] += M1[i];
    } else {
        double *M1 = T1;
        fe_matmul(n, mm, mm, K, S, T2);
        fe_matmul_bt(n, mm, n, T2, K, M1);
        for (i = 0; i < n * n; i++) PL_out[i] = PL[i] - M1[i];
    }
    fe_symmetrize(n, PL_out);
    return fe_failed(m, fe_chol(n, PL_out, T1));
}

/* The first-order standard deviations of the outputs over K rows (fmukf.estimator's
 * output_stds): sd[k, i] = sqrt(max((H P_k H^T)_ii, 0)) with H = dh/dx at means[k], inputs
 * U[k] (nu per row), time t[k], covariance covs[k] (n x n); NaN stays NaN. route as for
 * fe_ekf_update. Returns the rows done: K, or fewer when an FMI call failed (err_kind). */
FE_API int fe_output_stds(fe_model *m, int K, const double *t, const double *U,
                          const double *means, const double *covs, int route, double *sd) {
    const int n = fe_dim(m), ny = m->ny, N = 2 * n + 1;
    double *H, *X, *Y, *seed, *h, *yhat;
    int k, i, j, l;
    m->err_kind = FE_OK;
    m->at_known = 0;
    if (fe_arena(m, (size_t)ny * n + (size_t)N * n + (size_t)N * ny + 2 * (size_t)n + ny + 1))
        return 0;
    H = fe_take(m, (size_t)ny * n);
    X = fe_take(m, (size_t)N * n);
    Y = fe_take(m, (size_t)N * ny);
    seed = fe_take(m, n);
    h = fe_take(m, n);
    yhat = fe_take(m, ny + 1);
    for (k = 0; k < K; k++) {
        const double *x = means + (size_t)k * n, *P = covs + (size_t)k * n * n;
        if (fe_reals(m, 1, m->u_vr, m->nu, (double *)(U + (size_t)k * m->nu), -1)
            || fe_output_jacobian(m, x, t[k], route, H, yhat, X, Y, seed, h))
            return k;
        for (i = 0; i < ny; i++) {
            const double *Hi = H + (size_t)i * n;
            double v = 0.0;
            for (j = 0; j < n; j++)
                for (l = 0; l < n; l++) v += Hi[j] * P[j * n + l] * Hi[l];
            sd[(size_t)k * ny + i] = v < 0.0 ? 0.0 : sqrt(v);
        }
    }
    return K;
}
