/*
 * Explicit Runge-Kutta over [t0, t1] in sub-steps of the nominal step: the members
 * propagated in place (fe_rk_propagate), and one state with the exact derivative of the
 * RK map (fe_rk_sensitivity, the EKF's Jacobian from directional derivatives).
 */
#include "rk.h"
#include <math.h>
#include <string.h>
#include "fmu_calls.h"
#include "linalg.h"
#include "model.h"
#include "events.h"
#include "threads.h"

int fe_rk_substeps(const fe_model *m, double t0, double t1) {
    if (!(m->step > 0.0)) return 1;
    double n = ceil((t1 - t0) / m->step - 1e-9);
    return n < 1.0 ? 1 : (int)n;
}

#define n_substeps fe_rk_substeps
#define substep_time fe_rk_substep_time

/* One RK step of length h from t for X (N x nx) in place; scratch K (stages x N x nx),
 * Xi and acc (N x nx). */
int fe_rk_substep(fe_model *m, double *X, int N, double t, double h, double *K, double *Xi,
                  double *acc) {
    const size_t len = (size_t)N * m->nx;
    int i;
    for (i = 0; i < m->stages; i++)
        TRY(fe_rhs_batch(m, t + m->c[i] * h, fe_rk_stage_states(m, i, X, len, h, K, Xi), N,
                         K + (size_t)i * len));
    return fe_rk_combine(m, X, len, h, K, acc);
}

/* X (N x nx) from t0 to t1 in place; scratch K (stages x N x nx) and Xi (N x nx). A plant
 * with events runs each member alone through the event protocol (events.c). */
int fe_rk_propagate(fe_model *m, double *X, int N, double t0, double t1, double *K,
                    double *Xi, double *acc) {
    const int n = n_substeps(m, t0, t1);
    int k;
    if (m->events) return fe_events_propagate(m, X, N, t0, t1, K, Xi, acc);
    if (fe_threaded(m, N)) return fe_threads_propagate(m, X, N, t0, t1, K, Xi, acc);
    for (k = 0; k < n; k++) {
        const double t = substep_time(t0, t1, n, k);
        TRY(fe_rk_substep(m, X, N, t, substep_time(t0, t1, n, k + 1) - t, K, Xi, acc));
    }
    return FE_OK;
}

size_t fe_rk_scratch(const fe_model *m, int N) {
    return (size_t)(m->stages + 2) * N * fe_dim(m);
}

/* x (nx) and Phi = dx1/dx0 (nx x nx) over [t0, t1]: the exact derivative of the RK map,
 *   dX_i = Phi + h sum_j a_ij dK_j,  dK_i = J(t_i, X_i) dX_i,  Phi1 = Phi + h sum b_i dK_i,
 * with J from one directional derivative per column (unit seeds: an FMU that evaluates
 * only the requested column makes each cheap) and the product skipping J's zeros. */
int fe_rk_sensitivity(fe_model *m, double *x, double *Phi, double t0, double t1,
                      double *scratch) {
    const int nx = m->nx, s = m->stages, n = n_substeps(m, t0, t1);
    const size_t nn = (size_t)nx * nx;
    double *K = scratch, *dK = K + (size_t)s * nx, *Xi = dK + (size_t)s * nn;
    double *dXi = Xi + nx, *acc = dXi + nn, *dacc = acc + nx, *col = dacc + nn;
    double *sens = col + nx, *J = sens + nx;
    int k, i, j, q;
    size_t e;
    for (k = 0; k < n; k++) {
        const double t = substep_time(t0, t1, n, k);
        const double h = substep_time(t0, t1, n, k + 1) - t;
        int first = 1;
        for (i = 0; i < s; i++) {
            double *dKi = dK + (size_t)i * nn;
            const double ti = t + m->c[i] * h;
            memcpy(Xi, x, nx * sizeof(double));
            memcpy(dXi, Phi, nn * sizeof(double));
            for (j = 0; j < i; j++) {
                const double a = m->A[i * s + j];
                if (a != 0.0) {
                    const double ha = h * a;
                    for (e = 0; e < (size_t)nx; e++) Xi[e] = Xi[e] + ha * K[(size_t)j * nx + e];
                    for (e = 0; e < nn; e++) dXi[e] = dXi[e] + ha * dK[(size_t)j * nn + e];
                }
            }
            TRY(fe_rhs_batch(m, ti, Xi, 1, K + (size_t)i * nx));
            TRY(fe_set_time(m, ti));
            TRY(fe_set_states(m, Xi, -1));
            for (e = 0; e < (size_t)nx; e++) col[e] = 0.0;
            for (q = 0; q < nx; q++) {  /* column q of J */
                if (q) col[q - 1] = 0.0;
                col[q] = 1.0;
                TRY(fe_directional(m, m->dx_vr, nx, m->x_vr, nx, col, sens));
                for (e = 0; e < (size_t)nx; e++) J[e * nx + q] = sens[e];
            }
            fe_matmul(nx, nx, nx, J, dXi, dKi);
        }
        for (i = 0; i < s; i++) {
            const double bi = m->b[i];
            if (bi == 0.0) continue;
            if (first) {
                for (e = 0; e < (size_t)nx; e++) acc[e] = bi * K[(size_t)i * nx + e];
                for (e = 0; e < nn; e++) dacc[e] = bi * dK[(size_t)i * nn + e];
                first = 0;
            } else {
                for (e = 0; e < (size_t)nx; e++) acc[e] = acc[e] + bi * K[(size_t)i * nx + e];
                for (e = 0; e < nn; e++) dacc[e] = dacc[e] + bi * dK[(size_t)i * nn + e];
            }
        }
        for (e = 0; e < (size_t)nx; e++) acc[e] = x[e] + h * acc[e];
        for (e = 0; e < nn; e++) dacc[e] = Phi[e] + h * dacc[e];
        if (!fe_all_finite(acc, nx) || !fe_all_finite(dacc, nn)) {
            m->err_kind = FE_NOT_PD;
            return FE_NOT_PD;
        }
        memcpy(x, acc, nx * sizeof(double));
        memcpy(Phi, dacc, nn * sizeof(double));
    }
    return FE_OK;
}

size_t fe_sens_scratch(const fe_model *m) {
    const size_t nx = (size_t)m->nx, nn = nx * nx;
    return (size_t)m->stages * (nx + nn) + 3 * (nx + nn) + 2 * nx + 4;
}
