/*
 * Double pendulum crane: a trolley (mass m_t) on a horizontal rail, position
 * s, pushed by the force u; from it hangs rod 1 (joint rev, absolute angle a
 * from +x), from the end of rod 1 hangs rod 2 (joint revolute2, angle p
 * relative to rod 1; absolute angle b = a + p), and a point load m_l sits at
 * the end of rod 2. Each rod is a uniform cylinder of length L = length/2,
 * radius r = diameter/2, mass m_r = density*pi*r^2*L, inertia about its
 * centre J = m_r*(3r^2 + L^2)/12. Gravity g acts along -y.
 *
 * Lagrange's equations in the coordinates (s, a, b) give M(q) qdd = f with
 *
 *   M = [ m_t + 2 m_r + m_l    -A sin a          -B sin b        ]
 *       [ -A sin a              M_aa              L B cos(a - b)  ]
 *       [ -B sin b              L B cos(a - b)    M_bb            ]
 *
 *   A = m_r L/2 + (m_r + m_l) L,  B = m_r L/2 + m_l L,
 *   M_aa = m_r L^2/4 + J + (m_r + m_l) L^2,  M_bb = m_r L^2/4 + J + m_l L^2,
 *
 *   f_s = u - d_s v + A cos a w_a^2 + B cos b w_b^2
 *   f_a = -d_1 w_a + d_2 w_p - L B sin(a - b) w_b^2 - g A cos a
 *   f_b = -d_2 w_p + L B sin(a - b) w_a^2 - g B cos b
 *
 * with w_a = rev.w, w_p = revolute2.w, w_b = w_a + w_p and viscous joint
 * damping d_s, d_1, d_2 (the relative joint's torque acts on both rods).
 * der(revolute2.w) = bdd - add. The 3x3 system is solved by Gaussian
 * elimination with partial pivoting; the exact Jacobian follows from
 * d(qdd) = M^-1 (df - dM qdd).
 */
#include <math.h>
#include <string.h>

#include "model.h"

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

typedef struct {
    double A, B, L, Maa, Mbb, Mss;
} CraneConstants;

static CraneConstants constants(const double *r) {
    CraneConstants k;
    const double L = 0.5 * r[VR_length];
    const double rad = 0.5 * r[VR_diameter];
    const double m_r = r[VR_density] * M_PI * rad * rad * L;
    const double J = m_r * (3.0 * rad * rad + L * L) / 12.0;
    const double m_l = r[VR_m_load];
    k.L = L;
    k.A = m_r * L / 2.0 + (m_r + m_l) * L;
    k.B = m_r * L / 2.0 + m_l * L;
    k.Maa = m_r * L * L / 4.0 + J + (m_r + m_l) * L * L;
    k.Mbb = m_r * L * L / 4.0 + J + m_l * L * L;
    k.Mss = r[VR_m_trolley] + 2.0 * m_r + m_l;
    return k;
}

static void mass_matrix(const CraneConstants *k, double a, double p, double M[3][3]) {
    const double b = a + p;
    M[0][0] = k->Mss;
    M[0][1] = M[1][0] = -k->A * sin(a);
    M[0][2] = M[2][0] = -k->B * sin(b);
    M[1][1] = k->Maa;
    M[1][2] = M[2][1] = k->L * k->B * cos(p);
    M[2][2] = k->Mbb;
}

/* Solve M X = F for ncol right-hand sides (columns of F, overwritten with X). */
static void solve3(double M_in[3][3], double F[3][8], int ncol) {
    double M[3][3];
    int i, j, c, col;
    memcpy(M, M_in, sizeof M);
    for (col = 0; col < 3; col++) {
        int piv = col;
        for (i = col + 1; i < 3; i++)
            if (fabs(M[i][col]) > fabs(M[piv][col])) piv = i;
        if (piv != col) {
            for (j = 0; j < 3; j++) { double t = M[col][j]; M[col][j] = M[piv][j]; M[piv][j] = t; }
            for (c = 0; c < ncol; c++) { double t = F[col][c]; F[col][c] = F[piv][c]; F[piv][c] = t; }
        }
        for (i = col + 1; i < 3; i++) {
            const double f = M[i][col] / M[col][col];
            for (j = col; j < 3; j++) M[i][j] -= f * M[col][j];
            for (c = 0; c < ncol; c++) F[i][c] -= f * F[col][c];
        }
    }
    for (i = 2; i >= 0; i--)
        for (c = 0; c < ncol; c++) {
            double acc = F[i][c];
            for (j = i + 1; j < 3; j++) acc -= M[i][j] * F[j][c];
            F[i][c] = acc / M[i][i];
        }
}

/* Accelerations (sdd, add, bdd) in the coordinates (s, a, b). */
static void accelerations(const double *r, const CraneConstants *k, double acc[3]) {
    const double v = r[VR_prismatic_v], a = r[VR_rev_phi], wa = r[VR_rev_w];
    const double p = r[VR_revolute2_phi], wp = r[VR_revolute2_w], wb = wa + wp;
    const double b = a + p, g = r[VR_g];
    double M[3][3], F[3][8];
    mass_matrix(k, a, p, M);
    F[0][0] = r[VR_u] - r[VR_d_prismatic] * v + k->A * cos(a) * wa * wa + k->B * cos(b) * wb * wb;
    F[1][0] = -r[VR_d_rev] * wa + r[VR_d_revolute2] * wp + k->L * k->B * sin(p) * wb * wb - g * k->A * cos(a);
    F[2][0] = -r[VR_d_revolute2] * wp - k->L * k->B * sin(p) * wa * wa - g * k->B * cos(b);
    solve3(M, F, 1);
    acc[0] = F[0][0];
    acc[1] = F[1][0];
    acc[2] = F[2][0];
}

void model_evaluate(double *r) {
    const CraneConstants k = constants(r);
    double acc[3];
    accelerations(r, &k, acc);
    r[VR_der_prismatic_s] = r[VR_prismatic_v];
    r[VR_der_prismatic_v] = acc[0];
    r[VR_der_rev_phi] = r[VR_rev_w];
    r[VR_der_rev_w] = acc[1];
    r[VR_der_revolute2_phi] = r[VR_revolute2_w];
    r[VR_der_revolute2_w] = acc[2] - acc[1];
    r[VR_s] = r[VR_prismatic_s];
    r[VR_phi] = r[VR_rev_phi] + M_PI / 2.0;
}

/* Right-hand side of M d(qdd) = df - dM qdd for partial column c (s, v, a, w_a, p, w_p, u:
 * states, then the input) into column k of F. */
static void partial_rhs(const double *r, const CraneConstants *kc, const double acc[3], int c,
                        double F[3][8], int k) {
    const double a = r[VR_rev_phi], wa = r[VR_rev_w];
    const double p = r[VR_revolute2_phi], wp = r[VR_revolute2_w], wb = wa + wp;
    const double b = a + p, g = r[VR_g], LB = kc->L * kc->B;
    const double d1 = r[VR_d_rev], d2 = r[VR_d_revolute2];
    F[0][k] = F[1][k] = F[2][k] = 0.0;
    switch (c) {
    case 1:  /* v */
        F[0][k] = -r[VR_d_prismatic];
        break;
    case 2:  /* a, with dM/da = [[0, -A cos a, -B cos b], [-A cos a, 0, 0], [-B cos b, 0, 0]] */
        F[0][k] = -kc->A * sin(a) * wa * wa - kc->B * sin(b) * wb * wb;
        F[1][k] = g * kc->A * sin(a);
        F[2][k] = g * kc->B * sin(b);
        F[0][k] -= -kc->A * cos(a) * acc[1] - kc->B * cos(b) * acc[2];
        F[1][k] -= -kc->A * cos(a) * acc[0];
        F[2][k] -= -kc->B * cos(b) * acc[0];
        break;
    case 3:  /* w_a */
        F[0][k] = 2.0 * kc->A * cos(a) * wa + 2.0 * kc->B * cos(b) * wb;
        F[1][k] = -d1 + 2.0 * LB * sin(p) * wb;
        F[2][k] = -2.0 * LB * sin(p) * wa;
        break;
    case 4:  /* p, with dM/dp = [[0, 0, -B cos b], [0, 0, -LB sin p], [-B cos b, -LB sin p, 0]] */
        F[0][k] = -kc->B * sin(b) * wb * wb;
        F[1][k] = LB * cos(p) * wb * wb;
        F[2][k] = -LB * cos(p) * wa * wa + g * kc->B * sin(b);
        F[0][k] -= -kc->B * cos(b) * acc[2];
        F[1][k] -= -LB * sin(p) * acc[2];
        F[2][k] -= -kc->B * cos(b) * acc[0] - LB * sin(p) * acc[1];
        break;
    case 5:  /* w_p */
        F[0][k] = 2.0 * kc->B * cos(b) * wb;
        F[1][k] = d2 + 2.0 * LB * sin(p) * wb;
        F[2][k] = -d2;
        break;
    case 6:  /* u */
        F[0][k] = 1.0;
        break;
    default: /* s: no dependence */
        break;
    }
}

/* Rows of partial column c from the solved accelerations' partials X = (sdd, add, bdd)_c:
 * derivatives in state order, then the outputs s and phi. */
static void partial_column(int c, const double X[3], double *col, int stride) {
    col[0 * stride] = c == 1;                  /* der(prismatic.s) = v */
    col[1 * stride] = X[0];                    /* der(prismatic.v) = sdd */
    col[2 * stride] = c == 3;                  /* der(rev.phi) = w_a */
    col[3 * stride] = X[1];                    /* der(rev.w) = add */
    col[4 * stride] = c == 5;                  /* der(revolute2.phi) = w_p */
    col[5 * stride] = X[2] - X[1];             /* der(revolute2.w) = bdd - add */
    col[6 * stride] = c == 0;                  /* s = prismatic.s */
    col[7 * stride] = c == 2;                  /* phi = rev.phi + pi/2 */
}

/* All partials: columns s, v, a, w_a, p, w_p, u (states, then the input). */
void model_partials(const double *r, double *J) {
    enum { NC = N_STATES + N_INPUTS };
    const CraneConstants k = constants(r);
    double acc[3], M[3][3], F[3][8];
    int c;
    accelerations(r, &k, acc);
    mass_matrix(&k, r[VR_rev_phi], r[VR_revolute2_phi], M);
    for (c = 0; c < NC; c++) partial_rhs(r, &k, acc, c, F, c);
    solve3(M, F, NC);
    for (c = 0; c < NC; c++) {
        const double X[3] = {F[0][c], F[1][c], F[2][c]};
        partial_column(c, X, J + c, NC);
    }
}

/* One column of the partials (a directional derivative with a unit seed): one solve. */
void model_partials_column(const double *r, int c, double *Jcol) {
    const CraneConstants k = constants(r);
    double acc[3], M[3][3], F[3][8];
    accelerations(r, &k, acc);
    mass_matrix(&k, r[VR_rev_phi], r[VR_revolute2_phi], M);
    partial_rhs(r, &k, acc, c, F, 0);
    solve3(M, F, 1);
    {
        const double X[3] = {F[0][0], F[1][0], F[2][0]};
        partial_column(c, X, Jcol, 1);
    }
}
