/*
 * The outputs at one state (fe_output) and a whole run of rows (fe_run): the loop of
 * fmukf.filters.run_filter without Python between rows.
 */
#include "engine.h"
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "ekf.h"
#include "fmu_calls.h"
#include "gate.h"
#include "linalg.h"
#include "model.h"
#include "parameters.h"
#include "ukf.h"

/* y = h(x, u, t) for one state. */
FE_API int fe_output(fe_model *m, const double *x, const double *u, double t, double *y) {
    m->err_kind = FE_OK;
    m->at_known = 0;
    TRY(fe_reals(m, 1, m->u_vr, m->nu, (double *)u, -1));
    return fe_output_members(m, t, x, 1, y);
}

static void clip_mean(const fe_model *m, double *x) { fe_clip_points(m, x, 1); }

/* fe_run's arguments in one struct, for fe_run_packed: a caller that runs rows again and
 * again (the online step, one row per call) fills it once and makes each call with two
 * pointers. Beyond fe_run's arguments: z (K x ny, or NULL) receives each row's predicted
 * outputs, those of its update (with nothing measured or every element gated: the outputs
 * at the prior mean, as Filter.update gives them); means, covs and outs may be NULL (not
 * written; outs NULL also skips the call for the outputs at the posterior mean); check != 0
 * refuses rows k0..K-1 whose inputs are not finite or whose measurements are infinite
 * (returns -1, nothing run); lost (out) is 1 when the call ended after a row that started
 * the gate's recovery rule, else 0. */
typedef struct fe_run_args {
    int kind, sqrt_form, k0, K;
    const double *t, *U, *Y, *Wm, *Wc;
    double gamma;
    const double *Q, *Qs, *R;
    int joseph, jac_route, out_route;
    double *mean, *PL, *means, *covs, *outs, *innov, *Sout, *nis;
    int *dof;
    double *loglik;
    const double *Rrows, *gate;
    unsigned char *gated;
    int joint;
    int *gate_run;
    unsigned char *gate_off;
    int gate_limit;
    double *z;
    int check, lost;
} fe_run_args;

static int run_rows(fe_model *m, fe_run_args *a);

/* Scratch of record_link for a filter of dimension n. */
static size_t record_scratch(int n) {
    const size_t N = 2 * (size_t)n + 1, p = N + n;
    return 2 * (size_t)n * n + 2 * N * n + 2 * (size_t)n * p;
}

/* The smoother's link into a row (engine.h, fe_model.smooth_rec) at out: the prior mean
 * x1, the gain G = C P-^-1 and the row's sqrt_form-dependent parts. C: the UKF predict's
 * cross-covariance and deviations dX, dY (fe_ukf_predict_factors' C_out) or, for the EKF,
 * C = P F^T from the estimate before the step (PL: P, or its factor L) and the step's
 * Jacobian F; the rest of C is scratch (record_scratch). P1: the prior's covariance (dense:
 * stored as it is; L1 its lower factor, or NULL to factor it here) or its factor (sqrt_form:
 * then M = tria([sqrt(w_i) E_i (w_i > 0)]^T, G Q^(1/2)) with E = A - B G^T is stored, and
 * v = sqrt(-w_0) E_0 where w_0 < 0, fmukf.filters.smoother's rows A, B, w). */
static int record_link(fe_model *m, int kind, int sqrt_form, int n, const double *PL,
                       const double *x1, const double *P1, const double *F, const double *Qs,
                       const double *Wc, double *C, const double *L1, double *out) {
    const int N = 2 * n + 1;
    const size_t nn = (size_t)n * n;
    double *dX = C + nn, *dY = dX + (size_t)N * n, *L = dY + (size_t)N * n, *A = L + nn;
    double *W = A + (size_t)n * (N + n), *X = out + n, *G = out + n + nn, *v = out + n + 2 * nn;
    int i, j, q, cols = 0;
    if (kind == 1 && !sqrt_form) fe_matmul_bt(n, n, n, PL, F, C);   /* P F^T */
    if (kind == 1 && sqrt_form) {                                   /* L (F L)^T */
        fe_matmul(n, n, n, F, PL, L);
        fe_matmul_bt(n, n, n, PL, L, C);
    }
    if (sqrt_form) {
        L1 = P1;
    } else if (!L1) {
        if (fe_chol(n, P1, W)) return m->err_kind = FE_NOT_PD;
        L1 = W;
    }
    fe_gain(n, n, C, L1, G);
    memcpy(out, x1, sizeof(double) * n);
    for (i = 0; i < n; i++) v[i] = NAN;
    if (!sqrt_form) {
        memcpy(X, P1, sizeof(double) * nn);
        return FE_OK;
    }
    if (kind == 1) {   /* E^T = L - G F L (w = 1), F L in L */
        cols = 2 * n;
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) {
                double s = 0.0;
                for (q = 0; q < n; q++) s += G[(size_t)i * n + q] * L[(size_t)q * n + j];
                A[(size_t)i * cols + j] = PL[(size_t)i * n + j] - s;
            }
    } else {           /* E_i = dX_i - G dY_i, the columns of weight > 0 */
        int c = 0;
        for (i = 0; i < N; i++) cols += Wc[i] > 0.0;
        cols += n;
        for (i = 0; i < N; i++) {
            const double *dx = dX + (size_t)i * n, *dy = dY + (size_t)i * n;
            if (Wc[i] == 0.0) continue;
            for (j = 0; j < n; j++) {
                double s = 0.0;
                for (q = 0; q < n; q++) s += dy[q] * G[(size_t)j * n + q];
                W[j] = dx[j] - s;
            }
            if (Wc[i] < 0.0) {
                for (j = 0; j < n; j++) v[j] = sqrt(-Wc[i]) * W[j];
                continue;
            }
            for (j = 0; j < n; j++) A[(size_t)j * cols + c] = sqrt(Wc[i]) * W[j];
            c++;
        }
    }
    for (i = 0; i < n; i++)   /* G Q^(1/2), the last n columns */
        for (j = 0; j < n; j++) {
            double s = 0.0;
            for (q = 0; q < n; q++) s += G[(size_t)i * n + q] * Qs[(size_t)q * n + j];
            A[(size_t)i * cols + cols - n + j] = s;
        }
    fe_tria(n, cols, A, X, W);
    return FE_OK;
}

/* fmukf.filters.run_filter's loop without Python between rows: row 0 (when k0 == 0) is an
 * update only, row k > 0 predicts from t[k-1] with U[k-1] then updates with Y[k] (NaN: not
 * measured), the means clipped into the bounds after each. Each row's posterior mean, its
 * covariance, the outputs at that mean, innovation (NaN where unmeasured), its covariance
 * S, NIS, measured count and log-likelihood go to the row's slots. mean / PL hold the
 * estimate before row k0 on entry and after the last row done on return. Returns the
 * first row not done: K, or a row whose step met trouble (mean / PL then hold the
 * estimate before it, for the Python path to redo it); err_kind says which. kind: 0 UKF,
 * 1 EKF; jac_route, out_route as for fe_ekf_predict / fe_ekf_update.
 *
 * Rrows (K x ny, or NULL: R for every row) holds each row's measurement variances (R is
 * then diag(Rrows[k])). gate (ny, or NULL: no gate) holds the innovation gate's per-output
 * chi2(1) limits (INFINITY: not gated), the element test of fmukf.filters.gating
 * (fe_element_reject): a measured element with !(nu_i^2 <= gate_i S_ii) is skipped, the
 * update redone without it, its innovation and S_ii kept, and gated[k * ny + i] set (0 or
 * 1). joint != 0: gate holds the joint gate's probabilities and limits instead
 * (fe_joint_reject). gate_run / gate_off (ny, or NULL: no recovery rule) carry the gate's
 * recovery rule across rows and calls (fe_gate_follow, with gate_limit): a row at which an
 * output's rejections reach gate_limit ends the call after it, so that the caller can say
 * so; the rows after it go on with that output taken ungated. */
FE_API int fe_run(fe_model *m, int kind, int sqrt_form, int k0, int K, const double *t,
                  const double *U, const double *Y, const double *Wm, const double *Wc,
                  double gamma, const double *Q, const double *Qs, const double *R, int joseph,
                  int jac_route, int out_route, double *mean, double *PL, double *means,
                  double *covs, double *outs, double *innov, double *Sout, double *nis, int *dof,
                  double *loglik, const double *Rrows, const double *gate,
                  unsigned char *gated, int joint, int *gate_run, unsigned char *gate_off,
                  int gate_limit) {
    fe_run_args a = {kind, sqrt_form, k0, K, t, U, Y, Wm, Wc, gamma, Q, Qs, R, joseph,
                     jac_route, out_route, mean, PL, means, covs, outs, innov, Sout, nis, dof,
                     loglik, Rrows, gate, gated, joint, gate_run, gate_off, gate_limit, NULL, 0,
                     0};
    return run_rows(m, &a);
}

/* fe_run with its arguments in a (see fe_run_args). */
FE_API int fe_run_packed(fe_model *m, fe_run_args *a) {
    m->err_kind = FE_OK;
    a->lost = 0;
    if (a->check) {
        const int nu = m->nu, ny = m->ny;
        int k, i;
        for (k = a->k0 > 0 ? a->k0 - 1 : 0; k < a->K; k++)
            for (i = 0; i < nu; i++)
                if (!isfinite(a->U[(size_t)k * nu + i])) return -1;
        for (k = a->k0; k < a->K; k++)
            for (i = 0; i < ny; i++)
                if (isinf(a->Y[(size_t)k * ny + i])) return -1;
    }
    return run_rows(m, a);
}

/* The estimate and the gate's state back to what they were before a row (run_rows' defer). */
static void undo_row(int n, int ny, double *mean, double *PL, const double *was_mean,
                     const double *was_PL, int *gate_run, unsigned char *gate_off,
                     const int *was_run, const unsigned char *was_off) {
    memcpy(mean, was_mean, sizeof(double) * n);
    memcpy(PL, was_PL, sizeof(double) * n * n);
    if (was_run) {
        memcpy(gate_run, was_run, sizeof(int) * ny);
        memcpy(gate_off, was_off, (size_t)ny);
    }
}

static int run_rows(fe_model *m, fe_run_args *a) {
    const int kind = a->kind, sqrt_form = a->sqrt_form, k0 = a->k0, K = a->K;
    const double *t = a->t, *U = a->U, *Y = a->Y, *Wm = a->Wm, *Wc = a->Wc, gamma = a->gamma;
    const double *Q = a->Q, *Qs = a->Qs, *R = a->R, *Rrows = a->Rrows, *gate = a->gate;
    const int joseph = a->joseph, jac_route = a->jac_route, out_route = a->out_route;
    double *mean = a->mean, *PL = a->PL, *means = a->means, *covs = a->covs, *outs = a->outs;
    double *innov = a->innov, *Sout = a->Sout, *nis = a->nis, *loglik = a->loglik, *zo = a->z;
    int *dof = a->dof, *gate_run = a->gate_run;
    unsigned char *gated = a->gated, *gate_off = a->gate_off;
    const int joint = a->joint, gate_limit = a->gate_limit;
    const int n = fe_dim(m), ny = m->ny, nu = m->nu;
    const double log2pi = log(2.0 * 3.14159265358979323846);
    double *x1 = malloc(sizeof(double) * n), *P1 = malloc(sizeof(double) * n * n);
    double *x2 = malloc(sizeof(double) * n), *P2 = malloc(sizeof(double) * n * n);
    double *F = malloc(sizeof(double) * n * n), *z = malloc(sizeof(double) * (ny + 1));
    double *Rm = malloc(sizeof(double) * (ny * ny + 1));
    double *Rs = malloc(sizeof(double) * (ny * ny + 1));
    double *Ls = malloc(sizeof(double) * (ny * ny + 1)), stats[2];
    double *jw = malloc(sizeof(double) * (ny + 1));
    int *mask = malloc(sizeof(int) * (ny + 1)), *idx = malloc(sizeof(int) * (ny + 1));
    /* dense UKF: lower factors of PL (the estimate before the row), P1 (the prior) and P2
     * (the posterior), handed from each step's positive-definiteness check to the next
     * step's sigma points (ukf_predict); Lc_ok, L1_ok, L2_ok: they hold them */
    const int reuse = kind == 0 && !sqrt_form;
    /* On a pool of threads the predict and the update leave their results unchecked: the
     * next step factors each while its members are already on the way (fe_threads_factored).
     * A prior that is not positive definite fails its row at the update as at the predict;
     * a posterior that is not fails the next row's predict, which then undoes the row it
     * came from (the estimate before it and the gate's state kept in was_mean, was_PL,
     * was_run, was_off; pending: the last row's posterior is not yet factored), so the call
     * ends where one thread ends it. The last row's is factored before the call returns.
     * Not with the smoother's record or the reference state along the mean, which take
     * the prior as checked. */
    const int defer = reuse && m->pool && !m->smooth_rec && !m->follow;
    double *was_mean = defer ? malloc(sizeof(double) * n) : NULL;
    double *was_PL = defer ? malloc(sizeof(double) * n * n) : NULL;
    int *was_run = defer && gate_run ? malloc(sizeof(int) * (ny + 1)) : NULL;
    unsigned char *was_off = defer && gate_run ? malloc((size_t)ny + 1) : NULL;
    int pending = 0;
    double *Lc = reuse ? malloc(sizeof(double) * n * n) : NULL;
    double *L1 = reuse ? malloc(sizeof(double) * n * n) : NULL;
    double *L2 = reuse ? malloc(sizeof(double) * n * n) : NULL;
    int Lc_ok = 0, L1_ok = 0, L2_ok = 0;
    /* the smoother's record (fe_model.smooth_rec); C: record_link's scratch */
    double *rec = m->smooth_rec;
    double *C = rec ? malloc(sizeof(double) * record_scratch(n)) : NULL;
    const size_t rec_w = 2 * (size_t)n + 2 * (size_t)n * n;
    int k, i, j, rc = FE_OK;
    m->err_kind = FE_OK;
    m->at_known = 0;
    a->lost = 0;
    if (!x1 || !P1 || !x2 || !P2 || !F || !z || !Rm || !Rs || !Ls || !mask || !idx || !jw
        || (reuse && (!Lc || !L1 || !L2)) || (rec && !C)
        || (defer && (!was_mean || !was_PL || (gate_run && (!was_run || !was_off))))) {
        rc = m->err_kind = FE_NOMEM;
        k = k0;
        goto done;
    }
    for (k = k0; k < K; k++) {
        const double *y = Y + (size_t)k * ny, *u = U + (size_t)k * nu;
        const double *r = Rrows ? Rrows + (size_t)k * ny : NULL;
        double *Sk = Sout + (size_t)k * ny * ny;
        int mm, pass, lost = 0;
        L1_ok = 0;
        if (k == 0) {   /* no predict: the prior is the estimate (a predict writes x1, P1, L1) */
            memcpy(x1, mean, sizeof(double) * n);
            memcpy(P1, PL, sizeof(double) * n * n);
            if (reuse && Lc_ok) { memcpy(L1, Lc, sizeof(double) * n * n); L1_ok = 1; }
        } else {
            if (m->follow && m->events) {   /* the mean fe_follow advances after the predict */
                m->follow_x = mean;
                m->follow_u = U + (size_t)(k - 1) * nu;
                m->follow_t0 = t[k - 1];
                m->follow_t1 = t[k];
            }
            rc = kind == 0
                ? fe_ukf_predict_factors(m, mean, PL, sqrt_form, U + (size_t)(k - 1) * nu,
                                         t[k - 1], t[k], Wm, Wc, gamma, Q, Qs, x1, P1,
                                         reuse ? Lc : NULL, &Lc_ok, L1, !defer, C)
                : fe_ekf_predict(m, mean, PL, sqrt_form, U + (size_t)(k - 1) * nu, t[k - 1], t[k],
                                 jac_route, Q, Qs, x1, P1, F);
            if (!rc && m->follow)   /* Filter.predict: the reference FMU state along the mean */
                rc = fe_follow(m, mean, U + (size_t)(k - 1) * nu, t[k - 1], t[k], x2);
            m->follow_x = NULL;
            m->follow_ready = 0;
            if (rc && pending && !Lc_ok) {   /* row k - 1 not done: its posterior unfactored */
                k--;
                undo_row(n, ny, mean, PL, was_mean, was_PL, gate_run, gate_off, was_run,
                         was_off);
                break;
            }
            pending = 0;
            if (rc) break;
            L1_ok = reuse && !defer;   /* the predict's check factored P1 into L1 */
            clip_mean(m, x1);
            if (rec && (rc = record_link(m, kind, sqrt_form, n, PL, x1, P1, F, Qs, Wc, C,
                                         L1_ok ? L1 : NULL, rec + rec_w * k)))
                break;
        }
        if (was_run) {   /* the gate's state before this row's update */
            memcpy(was_run, gate_run, sizeof(int) * ny);
            memcpy(was_off, gate_off, (size_t)ny);
        }
        for (i = 0; i < ny; i++) mask[i] = y[i] == y[i];
        mm = fe_measured(ny, mask, idx);
        for (i = 0; i < ny; i++) innov[(size_t)k * ny + i] = NAN;
        for (i = 0; i < ny * ny; i++) Sk[i] = NAN;
        if (gated && ny > 0) memset(gated + (size_t)k * ny, 0, (size_t)ny);
        for (pass = 0; mm > 0; pass++) {
            int ng = 0;
            fe_R_block(ny, mm, idx, R, r, Rm);
            if (fe_chol(mm, Rm, Rs)) { rc = m->err_kind = FE_NOT_PD; break; }
            rc = kind == 0
                ? fe_ukf_update_factors(m, x1, P1, sqrt_form, u, t[k], y, mask, Rm, Rs, Wm, Wc,
                                        gamma, x2, P2, z, Ls, stats, reuse ? L1 : NULL, &L1_ok,
                                        L2, !defer)
                : fe_ekf_update(m, x1, P1, sqrt_form, u, t[k], y, mask, Rm, Rs, joseph,
                                out_route, x2, P2, z, Ls, stats);
            if (rc || pass > 0 || !gate) break;
            if (joint) {
                if (fe_joint_reject(ny, mm, idx, y, z, Ls, gate, jw)) ng = mm;
            } else {
                ng = fe_element_reject(mm, idx, y, z, Ls, gate, jw);
            }
            if (gate_run) ng = fe_gate_follow(mm, idx, jw, gate_run, gate_off, gate_limit, &lost);
            for (i = 0; i < mm && ng; i++) {
                if (jw[i] == 0.0) continue;
                gated[(size_t)k * ny + idx[i]] = 1;
                innov[(size_t)k * ny + idx[i]] = y[idx[i]] - z[idx[i]];
                Sk[idx[i] * ny + idx[i]] = fe_row_sq(mm, Ls, i);
            }
            for (i = 0; i < mm && ng; i++)
                if (jw[i] != 0.0) mask[idx[i]] = 0;
            if (ng == 0) break;
            mm = fe_measured(ny, mask, idx);
        }
        if (rc) break;
        if (mm == 0 && defer && k > 0 && !L1_ok) {   /* nothing measured: the prior checked here */
            if (fe_chol(n, P1, L1)) { rc = m->err_kind = FE_NOT_PD; break; }
            L1_ok = 1;
        }
        if (mm == 0) {
            memcpy(x2, x1, sizeof(double) * n);
            memcpy(P2, P1, sizeof(double) * n * n);
            if (L1_ok) memcpy(L2, L1, sizeof(double) * n * n);   /* P2 = P1 */
            L2_ok = L1_ok;
            nis[k] = NAN;
            dof[k] = 0;
            loglik[k] = 0.0;
        } else {
            L2_ok = reuse && !defer;   /* the update's check factored P2 into L2 */
            clip_mean(m, x2);
            for (i = 0; i < mm; i++) innov[(size_t)k * ny + idx[i]] = y[idx[i]] - z[idx[i]];
            for (i = 0; i < mm; i++)
                for (j = 0; j < mm; j++) {
                    double s = 0.0;
                    int q;
                    for (q = 0; q < mm; q++) s += Ls[i * mm + q] * Ls[j * mm + q];
                    Sk[idx[i] * ny + idx[j]] = s;
                }
            nis[k] = stats[0];
            dof[k] = mm;
            loglik[k] = -0.5 * (stats[0] + mm * log2pi + stats[1]);
        }
        if (outs || (zo && mm == 0)) {
            double *o = outs ? outs + (size_t)k * ny : zo + (size_t)k * ny;
            rc = fe_output(m, x2, u, t[k], o);
            if (rc) break;
            if (zo && outs && mm == 0) memcpy(zo + (size_t)k * ny, o, sizeof(double) * ny);
        }
        if (zo && mm > 0) memcpy(zo + (size_t)k * ny, z, sizeof(double) * ny);
        if (defer) {
            memcpy(was_mean, mean, sizeof(double) * n);
            memcpy(was_PL, PL, sizeof(double) * n * n);
        }
        memcpy(mean, x2, sizeof(double) * n);
        memcpy(PL, P2, sizeof(double) * n * n);
        if (reuse) { double *sw = Lc; Lc = L2; L2 = sw; Lc_ok = L2_ok; }
        pending = defer && !Lc_ok;
        if (means) memcpy(means + (size_t)k * n, x2, sizeof(double) * n);
        if (covs && sqrt_form) fe_matmul_bt(n, n, n, P2, P2, covs + (size_t)k * n * n);
        else if (covs) memcpy(covs + (size_t)k * n * n, P2, sizeof(double) * n * n);
        if (lost) { a->lost = 1; k++; break; }
    }
    if (pending && !rc && fe_chol(n, PL, Lc)) {   /* the last row's posterior */
        k--;
        a->lost = 0;
        rc = m->err_kind = FE_NOT_PD;
        undo_row(n, ny, mean, PL, was_mean, was_PL, gate_run, gate_off, was_run, was_off);
    }
done:
    free(x1); free(P1); free(x2); free(P2); free(F); free(z); free(Rm); free(Rs); free(Ls);
    free(mask); free(idx); free(jw); free(Lc); free(L1); free(L2); free(C);
    free(was_mean); free(was_PL); free(was_run); free(was_off);
    (void)rc;
    return k;
}
