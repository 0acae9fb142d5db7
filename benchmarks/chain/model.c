/*
 * A chain of M = N_STATES / 2 unit masses on a line: mass 1 is tied to a wall,
 * each mass to the next by a spring with a cubic hardening term and a damper,
 * and the force u pushes the last mass. With positions p_i, velocities v_i and
 * d_i = p_i - p_(i-1) (p_0 = v_0 = 0, the wall), the link force is
 *
 *   F_i = k (d_i + a d_i^3) + c (v_i - v_(i-1)),
 *   p_i' = v_i,   v_i' = F_(i+1) - F_i   (F_(M+1) = u).
 *
 * States in the order p_1, v_1, p_2, v_2, ...; outputs: p_1 and p_M.
 * A benchmark plant whose size is a parameter of plant.toml (chain_plant.py).
 */
#include <string.h>

#include "model.h"

#define M (N_STATES / 2)

static double link_force(const double *r, int i) {     /* F_i, i = 0..M-1 (0-based mass i) */
    const double p = r[STATE_VRS[2 * i]], v = r[STATE_VRS[2 * i + 1]];
    const double pl = i ? r[STATE_VRS[2 * i - 2]] : 0.0, vl = i ? r[STATE_VRS[2 * i - 1]] : 0.0;
    const double d = p - pl;
    return r[VR_k] * (d + r[VR_a] * d * d * d) + r[VR_c] * (v - vl);
}

void model_evaluate(double *r) {
    int i;
    double F = link_force(r, 0);
    for (i = 0; i < M; i++) {
        const double Fr = i + 1 < M ? link_force(r, i + 1) : r[VR_u];
        r[DERIVATIVE_VRS[2 * i]] = r[STATE_VRS[2 * i + 1]];
        r[DERIVATIVE_VRS[2 * i + 1]] = Fr - F;
        F = Fr;
    }
    r[VR_first] = r[STATE_VRS[0]];
    r[VR_last] = r[STATE_VRS[2 * M - 2]];
}

/* d F_i / d d_i */
static double link_stiffness(const double *r, int i) {
    const double p = r[STATE_VRS[2 * i]], pl = i ? r[STATE_VRS[2 * i - 2]] : 0.0;
    const double d = p - pl;
    return r[VR_k] * (1.0 + 3.0 * r[VR_a] * d * d);
}

void model_partials(const double *r, double *J) {
    enum { NC = N_STATES + N_INPUTS };
    const double c = r[VR_c];
    int i;
    memset(J, 0, sizeof(double) * (N_STATES + N_OUTPUTS) * NC);
    for (i = 0; i < M; i++) {
        double *row = J + (2 * i + 1) * NC;
        const double kl = link_stiffness(r, i);
        J[(2 * i) * NC + 2 * i + 1] = 1.0;
        /* - F_i */
        row[2 * i] -= kl;
        row[2 * i + 1] -= c;
        if (i) { row[2 * i - 2] += kl; row[2 * i - 1] += c; }
        /* + F_(i+1) */
        if (i + 1 < M) {
            const double kr = link_stiffness(r, i + 1);
            row[2 * i + 2] += kr;
            row[2 * i + 3] += c;
            row[2 * i] -= kr;
            row[2 * i + 1] -= c;
        } else {
            row[N_STATES] = 1.0;
        }
    }
    J[N_STATES * NC + 0] = 1.0;
    J[(N_STATES + 1) * NC + 2 * M - 2] = 1.0;
}

/* One column of the partials: a few nonzeros (PARTIALS_BY_COLUMN). */
void model_partials_column(const double *r, int col, double *Jcol) {
    const double c = r[VR_c];
    memset(Jcol, 0, sizeof(double) * (N_STATES + N_OUTPUTS));
    if (col == N_STATES) {                            /* u */
        Jcol[2 * M - 1] = 1.0;
        return;
    }
    {
        const int j = col / 2, is_v = col % 2;
        const double sj = is_v ? c : link_stiffness(r, j);
        const double sr = j + 1 < M ? (is_v ? c : link_stiffness(r, j + 1)) : 0.0;
        if (is_v) Jcol[2 * j] = 1.0;                  /* der(p_j) = v_j */
        Jcol[2 * j + 1] -= sj;                        /* acc_j = F_(j+1) - F_j */
        if (j + 1 < M) {
            Jcol[2 * j + 1] -= sr;
            Jcol[2 * j + 3] += sr;                    /* acc_(j+1) = F_(j+2) - F_(j+1) */
        }
        if (j) Jcol[2 * j - 1] += sj;                 /* acc_(j-1) = F_j - F_(j-1) */
        if (!is_v) {
            if (j == 0) Jcol[N_STATES] = 1.0;         /* first = p_1 */
            if (j == M - 1) Jcol[N_STATES + 1] = 1.0; /* last = p_M */
        }
    }
}
