/*
 * A row's measured set: the measured outputs, their block of R, and the innovation gates
 * of fmukf.filters.gating that drop elements from it (per element, or all at once).
 */
#include "gate.h"
#include <math.h>
#include "linalg.h"

/* The measured outputs' indices, count returned. */
int fe_measured(int ny, const int *mask, int *idx) {
    int i, mm = 0;
    for (i = 0; i < ny; i++)
        if (mask[i]) idx[mm++] = i;
    return mm;
}

/* The rows' measured R block: R (ny x ny) over idx, or diag(r) for a per-row variance r. */
void fe_R_block(int ny, int mm, const int *idx, const double *R, const double *r,
                double *Rm) {
    int i, j;
    for (i = 0; i < mm; i++)
        for (j = 0; j < mm; j++)
            Rm[i * mm + j] = r ? (i == j ? r[idx[i]] : 0.0) : R[idx[i] * ny + idx[j]];
}

/* S_ii = sum_q Ls_iq^2, row i of the m x m factor */
double fe_row_sq(int mm, const double *Ls, int i) {
    double s = 0.0;
    int q;
    for (q = 0; q < mm; q++) s += Ls[i * mm + q] * Ls[i * mm + q];
    return s;
}

/* The joint gate of fmukf.filters.gating (gate_mode "joint"): the measured elements
 * with a gate (p_j finite; gate = [p (ny), T (ny x ny)], T[d-1][j] = chi2.isf(p_j, d))
 * are tested together, NIS of their innovations under their block of S against the
 * chi2(d) limit at the smallest of their p. Marks flag[i] = 1 for the measured
 * elements (of mm) to skip and returns 1 when the test failed, else 0. */
int fe_joint_reject(int ny, int mm, const int *idx, const double *y, const double *z,
                    const double *Ls, const double *gate, double *flag) {
    const double *p = gate, *T = gate + ny;
    int sub[mm > 0 ? mm : 1], ns = 0, jmin = -1, a, b, q, fail = 0;
    double stat = 0.0;
    for (a = 0; a < mm; a++) {
        flag[a] = 0.0;
        if (p[idx[a]] == p[idx[a]]) {
            sub[ns++] = a;
            if (jmin < 0 || p[idx[a]] < p[jmin]) jmin = idx[a];
        }
    }
    if (ns == 0) return 0;
    {
        double S[ns * ns], L[ns * ns], w[ns];
        for (a = 0; a < ns; a++)
            for (b = 0; b < ns; b++) {
                double v = 0.0;
                for (q = 0; q < mm; q++) v += Ls[sub[a] * mm + q] * Ls[sub[b] * mm + q];
                S[a * ns + b] = v;
            }
        if (fe_chol(ns, S, L)) {
            stat = INFINITY;
        } else {
            for (a = 0; a < ns; a++) w[a] = y[idx[sub[a]]] - z[idx[sub[a]]];
            fe_solve_lower(ns, L, w);
            for (a = 0; a < ns; a++) stat += w[a] * w[a];
        }
    }
    fail = !(stat <= T[(size_t)(ns - 1) * ny + jmin]);
    if (fail)
        for (a = 0; a < ns; a++) flag[sub[a]] = 1.0;
    return fail;
}

/* The element gate of fmukf.filters.gating: gate (ny) holds each output's chi2(1) limit
 * (INFINITY: not gated); a measured element (of mm) with !(nu_i^2 <= gate_i S_ii) is to be
 * skipped, flag[i] = 1, else 0. Returns how many are. */
int fe_element_reject(int mm, const int *idx, const double *y, const double *z,
                      const double *Ls, const double *gate, double *flag) {
    int i, ng = 0;
    for (i = 0; i < mm; i++) {
        const double v = y[idx[i]] - z[idx[i]];
        flag[i] = !(v * v <= gate[idx[i]] * fe_row_sq(mm, Ls, i)) ? 1.0 : 0.0;
        ng += flag[i] != 0.0;
    }
    return ng;
}

/* The gate's recovery rule (fmukf.filters.gating.InnovationGate.follow) on one row's flags
 * (of mm measured elements): an output whose innovation passes is gated again (run 0, off
 * 0); one that is off is taken (its flag cleared); any other flagged one stays rejected,
 * and when its run of rejections reaches limit it is off from the next row on (*lost = 1).
 * Returns how many stay rejected. */
int fe_gate_follow(int mm, const int *idx, double *flag, int *run, unsigned char *off,
                   int limit, int *lost) {
    int i, ng = 0;
    for (i = 0; i < mm; i++) {
        const int o = idx[i];
        if (flag[i] == 0.0) { run[o] = 0; off[o] = 0; continue; }
        if (off[o]) { flag[i] = 0.0; continue; }
        ng++;
        if (++run[o] >= limit) { off[o] = 1; run[o] = 0; *lost = 1; }
    }
    return ng;
}
