/*
 * The plain C reference of bench_engine.py: what a careful programmer writes by
 * hand for a UKF and an EKF on a Model Exchange FMU (FMI 2), with the same FMU
 * calls and the same linear algebra as fmukf's filters, and nothing else: no
 * checks, no fallbacks, no bookkeeping. Classical RK4 with n equal steps per
 * sample; UKF with Merwe scaled sigma points, P- = sum Wc D D^T + Q, gain by
 * Cholesky solves, P+ = P- - K S K^T; EKF with F by the sensitivity through the
 * RK4 step (Jacobians from fmi2GetDirectionalDerivative, one column per call),
 * P- = F P F^T + Q, the Joseph update; ref_ekf_fd the same EKF with F by forward
 * differences of the whole RK4 step (n + 1 members).
 *
 * ref_ukf / ref_ekf / ref_ekf_fd run K samples (predict with u[k-1] then update with y[k]) and
 * leave the final mean and covariance in x, P.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef int (*set_time_t)(void *, double);
typedef int (*set_states_t)(void *, const double *, size_t);
typedef int (*get_der_t)(void *, double *, size_t);
typedef int (*real_t)(void *, const unsigned *, size_t, double *);
typedef int (*dd_t)(void *, const unsigned *, size_t, const unsigned *, size_t, const double *,
                    double *);

typedef struct {
    void *c;
    set_time_t set_time;
    set_states_t set_states;
    get_der_t get_der;
    real_t set_real, get_real;
    dd_t dd;
    int nx, ny;
    const unsigned *u_vr, *y_vr, *x_vr, *dx_vr;
} Fmu;

static void f(const Fmu *m, double t, const double *x, double *dx) {
    m->set_time(m->c, t);
    m->set_states(m->c, x, m->nx);
    m->get_der(m->c, dx, m->nx);
}

static void jac(const Fmu *m, double t, const double *x, double *J, double *seed, double *col) {
    int i, j, n = m->nx;
    m->set_time(m->c, t);
    m->set_states(m->c, x, n);
    memset(seed, 0, sizeof(double) * n);
    for (j = 0; j < n; j++) {
        seed[j] = 1.0;
        m->dd(m->c, m->dx_vr, n, m->x_vr, n, seed, col);
        seed[j] = 0.0;
        for (i = 0; i < n; i++) J[i * n + j] = col[i];
    }
}

static void matmul(int n, const double *A, const double *B, double *C) {
    int i, j, k;
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            double s = 0.0;
            for (k = 0; k < n; k++) s += A[i * n + k] * B[k * n + j];
            C[i * n + j] = s;
        }
}

/* RK4 of x over [t0, t0 + dt] in nsub steps; with Phi (n x n) also the sensitivity */
static void rk4(const Fmu *m, double t0, double dt, int nsub, double *x, double *Phi, double *w) {
    const int n = m->nx, nn = n * n;
    double *k1 = w, *k2 = k1 + n, *k3 = k2 + n, *k4 = k3 + n, *xs = k4 + n;
    double *J = xs + n, *d1 = J + nn, *d2 = d1 + nn, *d3 = d2 + nn, *d4 = d3 + nn, *ds = d4 + nn;
    double *seed = ds + nn, *col = seed + n;
    const double h = dt / nsub;
    int s, i;
    for (s = 0; s < nsub; s++) {
        const double t = t0 + s * h;
        f(m, t, x, k1);
        if (Phi) { jac(m, t, x, J, seed, col); matmul(n, J, Phi, d1); }
        for (i = 0; i < n; i++) xs[i] = x[i] + 0.5 * h * k1[i];
        f(m, t + 0.5 * h, xs, k2);
        if (Phi) {
            for (i = 0; i < nn; i++) ds[i] = Phi[i] + 0.5 * h * d1[i];
            jac(m, t + 0.5 * h, xs, J, seed, col); matmul(n, J, ds, d2);
        }
        for (i = 0; i < n; i++) xs[i] = x[i] + 0.5 * h * k2[i];
        f(m, t + 0.5 * h, xs, k3);
        if (Phi) {
            for (i = 0; i < nn; i++) ds[i] = Phi[i] + 0.5 * h * d2[i];
            jac(m, t + 0.5 * h, xs, J, seed, col); matmul(n, J, ds, d3);
        }
        for (i = 0; i < n; i++) xs[i] = x[i] + h * k3[i];
        f(m, t + h, xs, k4);
        if (Phi) {
            for (i = 0; i < nn; i++) ds[i] = Phi[i] + h * d3[i];
            jac(m, t + h, xs, J, seed, col); matmul(n, J, ds, d4);
            for (i = 0; i < nn; i++) Phi[i] += h / 6.0 * (d1[i] + 2.0 * d2[i] + 2.0 * d3[i] + d4[i]);
        }
        for (i = 0; i < n; i++) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
}

static void chol(int n, const double *A, double *L) {
    int i, j, k;
    memset(L, 0, sizeof(double) * n * n);
    for (j = 0; j < n; j++) {
        double d = A[j * n + j];
        for (k = 0; k < j; k++) d -= L[j * n + k] * L[j * n + k];
        d = sqrt(d);
        L[j * n + j] = d;
        for (i = j + 1; i < n; i++) {
            double v = A[i * n + j];
            for (k = 0; k < j; k++) v -= L[i * n + k] * L[j * n + k];
            L[i * n + j] = v / d;
        }
    }
}

/* K (n x m) = B S^-1, S = L L^T (m x m) */
static void gain(int n, int m, const double *B, const double *L, double *K) {
    int r, i, k;
    for (r = 0; r < n; r++) {
        double *x = K + r * m;
        memcpy(x, B + r * m, sizeof(double) * m);
        for (i = 0; i < m; i++) {
            for (k = 0; k < i; k++) x[i] -= L[i * m + k] * x[k];
            x[i] /= L[i * m + i];
        }
        for (i = m - 1; i >= 0; i--) {
            for (k = i + 1; k < m; k++) x[i] -= L[k * m + i] * x[k];
            x[i] /= L[i * m + i];
        }
    }
}

/* X (2n+1 x n): the Merwe sigma points of (x, P) with spread gamma; L: P's factor */
static void sigma_points(int n, const double *x, const double *P, double gamma, double *L,
                         double *X) {
    int i, j;
    chol(n, P, L);
    for (i = 0; i < 2 * n + 1; i++) memcpy(X + i * n, x, sizeof(double) * n);
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            X[(1 + i) * n + j] += gamma * L[j * n + i];
            X[(1 + n + i) * n + j] -= gamma * L[j * n + i];
        }
}

/* the UKF's correction of (x, P) with the measurement yk, from the sigma points X and their
 * outputs Z (N x ny); z, S, Ls, Pxz, Kg scratch */
static void ukf_correct(int n, int ny, int N, const double *Wm, const double *Wc,
                        const double *X, const double *Z, const double *R, const double *yk,
                        double *x, double *P, double *z, double *S, double *Ls, double *Pxz,
                        double *Kg) {
    int i, j, a, b;
    for (j = 0; j < ny; j++) {
        z[j] = 0.0;
        for (i = 0; i < N; i++) z[j] += Wm[i] * Z[i * ny + j];
    }
    for (a = 0; a < ny; a++)
        for (b = 0; b < ny; b++) {
            double s = R[a * ny + b];
            for (i = 0; i < N; i++) s += Wc[i] * (Z[i * ny + a] - z[a]) * (Z[i * ny + b] - z[b]);
            S[a * ny + b] = s;
        }
    for (a = 0; a < n; a++)
        for (b = 0; b < ny; b++) {
            double s = 0.0;
            for (i = 0; i < N; i++) s += Wc[i] * (X[i * n + a] - x[a]) * (Z[i * ny + b] - z[b]);
            Pxz[a * ny + b] = s;
        }
    chol(ny, S, Ls);
    gain(n, ny, Pxz, Ls, Kg);
    for (a = 0; a < n; a++)
        for (b = 0; b < ny; b++) x[a] += Kg[a * ny + b] * (yk[b] - z[b]);
    for (a = 0; a < n; a++)   /* P -= K Pxz^T  (= K S K^T) */
        for (b = 0; b < n; b++) {
            double s = 0.0;
            for (j = 0; j < ny; j++) s += Kg[a * ny + j] * Pxz[b * ny + j];
            P[a * n + b] -= s;
        }
}

void ref_ukf(const Fmu *m, int K, const double *t, const double *u, const double *y, int nsub,
             double alpha, double beta, double kappa, const double *Q, const double *R, double *x,
             double *P) {
    const int n = m->nx, ny = m->ny, N = 2 * n + 1;
    const double lam = alpha * alpha * (n + kappa) - n, gamma = sqrt(n + lam);
    double *Wm = malloc(sizeof(double) * N), *Wc = malloc(sizeof(double) * N);
    double *L = malloc(sizeof(double) * n * n), *X = malloc(sizeof(double) * N * n);
    double *Z = malloc(sizeof(double) * N * ny), *z = malloc(sizeof(double) * ny);
    double *S = malloc(sizeof(double) * ny * ny), *Ls = malloc(sizeof(double) * ny * ny);
    double *Pxz = malloc(sizeof(double) * n * ny), *Kg = malloc(sizeof(double) * n * ny);
    double *w = malloc(sizeof(double) * (10 * n + 6 * n * n));
    int k, i, j, a, b;
    for (i = 0; i < N; i++) Wm[i] = Wc[i] = 0.5 / (n + lam);
    Wm[0] = lam / (n + lam);
    Wc[0] = Wm[0] + 1.0 - alpha * alpha + beta;
    for (k = 0; k < K; k++) {
        if (k) {  /* predict */
            sigma_points(n, x, P, gamma, L, X);
            m->set_real(m->c, m->u_vr, 1, (double *)&u[k - 1]);
            for (i = 0; i < N; i++) rk4(m, t[k - 1], t[k] - t[k - 1], nsub, X + i * n, NULL, w);
            for (j = 0; j < n; j++) {
                x[j] = 0.0;
                for (i = 0; i < N; i++) x[j] += Wm[i] * X[i * n + j];
            }
            for (a = 0; a < n; a++)
                for (b = 0; b < n; b++) {
                    double s = Q[a * n + b];
                    for (i = 0; i < N; i++) s += Wc[i] * (X[i * n + a] - x[a]) * (X[i * n + b] - x[b]);
                    P[a * n + b] = s;
                }
        }
        /* update: sigma points from the prior */
        sigma_points(n, x, P, gamma, L, X);
        m->set_real(m->c, m->u_vr, 1, (double *)&u[k]);
        m->set_time(m->c, t[k]);
        for (i = 0; i < N; i++) {
            m->set_states(m->c, X + i * n, n);
            m->get_real(m->c, m->y_vr, ny, Z + i * ny);
        }
        ukf_correct(n, ny, N, Wm, Wc, X, Z, R, y + k * ny, x, P, z, S, Ls, Pxz, Kg);
    }
    free(Wm); free(Wc); free(L); free(X); free(Z); free(z); free(S); free(Ls); free(Pxz);
    free(Kg); free(w);
}

/* The EKF's update at sample k: H by directional derivatives, the Joseph form. w: n + ny
 * scratch at least, the rest as allocated by ekf_buffers. */
typedef struct { double *F, *T, *H, *PHt, *S, *Ls, *Kg, *yh, *A, *seed, *w, *X, *h; } EkfBuf;

static EkfBuf ekf_buffers(int n, int ny) {
    EkfBuf b;
    b.F = malloc(sizeof(double) * n * n); b.T = malloc(sizeof(double) * n * n);
    b.H = malloc(sizeof(double) * ny * n); b.PHt = malloc(sizeof(double) * n * ny);
    b.S = malloc(sizeof(double) * ny * ny); b.Ls = malloc(sizeof(double) * ny * ny);
    b.Kg = malloc(sizeof(double) * n * ny); b.yh = malloc(sizeof(double) * ny);
    b.A = malloc(sizeof(double) * n * n); b.seed = malloc(sizeof(double) * n);
    b.w = malloc(sizeof(double) * (10 * n + 6 * n * n));
    b.X = malloc(sizeof(double) * (n + 1) * n); b.h = malloc(sizeof(double) * n);
    return b;
}

static void ekf_free(EkfBuf *b) {
    free(b->F); free(b->T); free(b->H); free(b->PHt); free(b->S); free(b->Ls); free(b->Kg);
    free(b->yh); free(b->A); free(b->seed); free(b->w); free(b->X); free(b->h);
}

/* P = F P F^T + Q with T scratch */
static void ekf_covariance(int n, const double *F, const double *Q, double *P, double *T) {
    int a, b, j;
    matmul(n, F, P, T);
    for (a = 0; a < n; a++)
        for (b = 0; b < n; b++) {
            double s = Q[a * n + b];
            for (j = 0; j < n; j++) s += T[a * n + j] * F[b * n + j];
            P[a * n + b] = s;
        }
}

/* The EKF's correction of (x, P) with y by the outputs yh = e->yh and H = e->H at x: the
 * gain by Cholesky solves, the Joseph form. */
static void ekf_correct(int n, int ny, const double *y, const double *R, double *x, double *P,
                        EkfBuf *e) {
    double *F = e->F, *T = e->T, *H = e->H, *PHt = e->PHt, *S = e->S, *Ls = e->Ls, *Kg = e->Kg;
    double *yh = e->yh, *A = e->A;
    int i, j, a, b;
    for (a = 0; a < n; a++)
        for (b = 0; b < ny; b++) {
            double s = 0.0;
            for (j = 0; j < n; j++) s += P[a * n + j] * H[b * n + j];
            PHt[a * ny + b] = s;
        }
    for (a = 0; a < ny; a++)
        for (b = 0; b < ny; b++) {
            double s = R[a * ny + b];
            for (j = 0; j < n; j++) s += H[a * n + j] * PHt[j * ny + b];
            S[a * ny + b] = s;
        }
    chol(ny, S, Ls);
    gain(n, ny, PHt, Ls, Kg);
    for (a = 0; a < n; a++)
        for (b = 0; b < ny; b++) x[a] += Kg[a * ny + b] * (y[b] - yh[b]);
    for (a = 0; a < n; a++)   /* A = I - K H */
        for (b = 0; b < n; b++) {
            double s = a == b ? 1.0 : 0.0;
            for (j = 0; j < ny; j++) s -= Kg[a * ny + j] * H[j * n + b];
            A[a * n + b] = s;
        }
    matmul(n, A, P, T);
    for (a = 0; a < n; a++)
        for (b = 0; b < n; b++) {
            double s = 0.0;
            for (j = 0; j < n; j++) s += T[a * n + j] * A[b * n + j];
            for (i = 0; i < ny; i++)
                for (j = 0; j < ny; j++) s += Kg[a * ny + i] * R[i * ny + j] * Kg[b * ny + j];
            F[a * n + b] = s;
        }
    memcpy(P, F, sizeof(double) * n * n);
}

static void ekf_update(const Fmu *m, double t, double u, const double *y, const double *R,
                       double *x, double *P, EkfBuf *e) {
    const int n = m->nx, ny = m->ny;
    double *H = e->H, *yh = e->yh, *seed = e->seed, *w = e->w;
    int i, j;
    m->set_real(m->c, m->u_vr, 1, &u);
    m->set_time(m->c, t);
    m->set_states(m->c, x, n);
    m->get_real(m->c, m->y_vr, ny, yh);
    memset(seed, 0, sizeof(double) * n);
    for (j = 0; j < n; j++) {
        seed[j] = 1.0;
        m->dd(m->c, m->y_vr, ny, m->x_vr, n, seed, w);
        seed[j] = 0.0;
        for (i = 0; i < ny; i++) H[i * n + j] = w[i];
    }
    ekf_correct(n, ny, y, R, x, P, e);
}

void ref_ekf(const Fmu *m, int K, const double *t, const double *u, const double *y, int nsub,
             const double *Q, const double *R, double *x, double *P) {
    const int n = m->nx;
    EkfBuf e = ekf_buffers(n, m->ny);
    int k, i;
    for (k = 0; k < K; k++) {
        if (k) {  /* predict: x- = f(x), P- = F P F^T + Q, F by the sensitivity */
            for (i = 0; i < n * n; i++) e.F[i] = 0.0;
            for (i = 0; i < n; i++) e.F[i * n + i] = 1.0;
            m->set_real(m->c, m->u_vr, 1, (double *)&u[k - 1]);
            rk4(m, t[k - 1], t[k] - t[k - 1], nsub, x, e.F, e.w);
            ekf_covariance(n, e.F, Q, P, e.T);
        }
        ekf_update(m, t[k], u[k], y + (size_t)k * m->ny, R, x, P, &e);
    }
    ekf_free(&e);
}

/* The same EKF with F by forward differences of the whole RK4 step: the n + 1 members x and
 * x + h_j e_j (h_j = eps^(1/2) max(|x_j|, 1), rounded so that x_j + h_j is exact) through
 * the step, F[:, j] = (x1(x + h_j e_j) - x1(x)) / h_j, the mean the first member. */
void ref_ekf_fd(const Fmu *m, int K, const double *t, const double *u, const double *y,
                int nsub, const double *Q, const double *R, double *x, double *P) {
    const int n = m->nx;
    EkfBuf e = ekf_buffers(n, m->ny);
    const double r = sqrt(2.220446049250313e-16);
    int k, i, j;
    for (k = 0; k < K; k++) {
        if (k) {
            m->set_real(m->c, m->u_vr, 1, (double *)&u[k - 1]);
            for (j = 0; j < n; j++) {
                const double s = fabs(x[j]) > 1.0 ? fabs(x[j]) : 1.0;
                e.h[j] = (x[j] + r * s) - x[j];
            }
            for (i = 0; i <= n; i++) {
                double *xi = e.X + (size_t)i * n;
                memcpy(xi, x, sizeof(double) * n);
                if (i) xi[i - 1] += e.h[i - 1];
                rk4(m, t[k - 1], t[k] - t[k - 1], nsub, xi, NULL, e.w);
            }
            for (i = 0; i < n; i++)
                for (j = 0; j < n; j++)
                    e.F[i * n + j] = (e.X[(size_t)(1 + j) * n + i] - e.X[i]) / e.h[j];
            memcpy(x, e.X, sizeof(double) * n);
            ekf_covariance(n, e.F, Q, P, e.T);
        }
        ekf_update(m, t[k], u[k], y + (size_t)k * m->ny, R, x, P, &e);
    }
    ekf_free(&e);
}

/* ---- plants with events ---------------------------------------------------------------
 * The same UKF and EKF on an FMU with events, as a careful programmer writes the FMI 2
 * Model Exchange protocol by hand: every member (sigma point, difference column, the mean)
 * starts from the reference FMU state (fmi2SetFMUstate) with the event iteration at its own
 * (t0, x); after each RK4 step its event indicators and fmi2CompletedIntegratorStep; a
 * sign change is located by the Illinois method on the RK4 step from the step's start to
 * 1e-13 s, the FMU sees the crossing, event mode, the iteration, the states read back;
 * time events and step events the same; the sub-steps restart from each event. After
 * each predict the mean is advanced the same way from the reference state, which is then
 * taken again (fmi2GetFMUstate). Inputs: nu = 0 or 1. The EKF's F is central differences
 * of the whole step (h_j = eps^(1/3) max(|x_j|, 1)).
 */
typedef struct { int new_discrete, terminate, nominals, values, next_defined; double next; }
    EventInfo2;
typedef int (*mode_fn)(void *);
typedef int (*nds_fn)(void *, EventInfo2 *);
typedef int (*z_fn)(void *, double *, size_t);
typedef int (*completed_fn)(void *, int, int *, int *);
typedef int (*state_set_fn)(void *, void *);
typedef int (*state_get_fn)(void *, void **);

typedef struct {
    Fmu fmu;
    int nu, nz, needs_completed;
    mode_fn enter_event, enter_continuous;
    nds_fn new_discrete;
    z_fn get_z, get_states;
    completed_fn completed;
    state_set_fn set_state;
    state_get_fn get_state;
    void *snapshot;
} EventFmu;

/* event mode at the time and states set: the iteration, x the states after it; returns the
 * next time event (INFINITY: none) */
static double iterate(const EventFmu *e, double *x) {
    EventInfo2 info;
    int values = 0;
    e->enter_event(e->fmu.c);
    do {
        memset(&info, 0, sizeof info);
        e->new_discrete(e->fmu.c, &info);
        values |= info.values;
    } while (info.new_discrete && !info.terminate);
    e->enter_continuous(e->fmu.c);
    if (values) e->get_states(e->fmu.c, x, e->fmu.nx);
    return info.next_defined ? info.next : INFINITY;
}

static void indicators(const EventFmu *e, double t, const double *x, double *z) {
    e->fmu.set_time(e->fmu.c, t);
    e->fmu.set_states(e->fmu.c, x, e->fmu.nx);
    e->get_z(e->fmu.c, z, e->nz);
}

static int crossed(double a, double b) { return (a > 0 && b <= 0) || (a < 0 && b >= 0); }

/* one RK4 step of length h from (t, xa) into x */
static void step_from(const EventFmu *e, double t, const double *xa, double h, double *x,
                      double *w) {
    memcpy(x, xa, sizeof(double) * e->fmu.nx);
    if (h > 0) rk4(&e->fmu, t, h, 1, x, NULL, w);
}

/* the earliest root in (ta, tb] of the indicators crossed between za and zb (Illinois), the
 * far side of it in *te, its state in x */
static void locate_root(const EventFmu *e, double ta, double tb, const double *xa,
                        const double *za, const double *zb, double *x, double *te, double *z,
                        double *w) {
    double best = tb;
    int i, it;
    for (i = 0; i < e->nz; i++) {
        double a = ta, b = best, fa = za[i], fb, c = b;
        int side = 0;
        if (!crossed(za[i], zb[i])) continue;
        step_from(e, ta, xa, best - ta, x, w);
        indicators(e, best, x, z);
        fb = z[i];
        if (!crossed(fa, fb)) continue;
        for (it = 0; it < 100 && b - a > 1e-13; it++) {
            c = (a * fb - b * fa) / (fb - fa);
            if (!(c > a && c < b)) c = 0.5 * (a + b);
            step_from(e, ta, xa, c - ta, x, w);
            indicators(e, c, x, z);
            if (crossed(fa, z[i])) {
                b = c; fb = z[i];
                if (side == -1) fa *= 0.5;
                side = -1;
            } else {
                a = c; fa = z[i];
                if (side == 1) fb *= 0.5;
                side = 1;
            }
        }
        if (b < best) best = b;
    }
    step_from(e, ta, xa, best - ta, x, w);
    *te = best;
}

static int step_event(const EventFmu *e, double t, const double *x) {
    int enter = 0, stop = 0;
    if (!e->needs_completed) return 0;
    e->fmu.set_time(e->fmu.c, t);
    e->fmu.set_states(e->fmu.c, x, e->fmu.nx);
    e->completed(e->fmu.c, 0, &enter, &stop);
    return enter;
}

/* one member x from the reference state over [t0, t1] in sub-steps of about dt / nsub */
static void member(const EventFmu *e, const double *u, double t0, double t1, int nsub,
                   double *x, double *w) {
    const int n = e->fmu.nx, nz = e->nz;
    double *xa = w + 10 * n + 6 * n * n, *xs = xa + n, *z0 = xs + n, *z1 = z0 + nz;
    double *z = z1 + nz, *rk = w, t = t0, t_next;
    const double h0 = (t1 - t0) / nsub;
    e->set_state(e->fmu.c, e->snapshot);
    if (e->nu) e->fmu.set_real(e->fmu.c, e->fmu.u_vr, 1, (double *)u);
    e->fmu.set_time(e->fmu.c, t0);
    e->fmu.set_states(e->fmu.c, x, n);
    t_next = iterate(e, x);
    while (t < t1) {
        const double t_end = t_next < t1 ? t_next : t1;
        int s, steps, event = 0;
        double h;
        if (t_end > t) {
            steps = (int)ceil((t_end - t) / h0 - 1e-9);
            if (steps < 1) steps = 1;
            h = (t_end - t) / steps;
            if (nz) indicators(e, t, x, z0);
            for (s = 0; s < steps && !event; s++) {
                const double ts = t;
                memcpy(xa, x, sizeof(double) * n);
                rk4(&e->fmu, ts, h, 1, x, NULL, rk);
                t = s == steps - 1 ? t_end : ts + h;
                if (nz) {
                    int i;
                    indicators(e, t, x, z1);
                    for (i = 0; i < nz && !event; i++) event = crossed(z0[i], z1[i]);
                    if (event) {
                        locate_root(e, ts, t, xa, z0, z1, xs, &t, z, rk);
                        memcpy(x, xs, sizeof(double) * n);
                    }
                    memcpy(z0, z1, sizeof(double) * nz);
                }
                if (step_event(e, t, x)) event = 1;
            }
            if (!event && t < t_next) break;
        }
        e->fmu.set_time(e->fmu.c, t);
        e->fmu.set_states(e->fmu.c, x, n);
        t_next = iterate(e, x);
    }
}

/* the workspace of member(): rk4's, then xa, xs (n each) and three indicator vectors */
static double *event_work(int n, int nz) {
    return malloc(sizeof(double) * (10 * n + 6 * n * n + 2 * n + 3 * nz + 1));
}

static void member_outputs(const EventFmu *e, const double *u, double t, const double *x,
                           double *y, double *xe) {
    memcpy(xe, x, sizeof(double) * e->fmu.nx);
    e->set_state(e->fmu.c, e->snapshot);
    if (e->nu) e->fmu.set_real(e->fmu.c, e->fmu.u_vr, 1, (double *)u);
    e->fmu.set_time(e->fmu.c, t);
    e->fmu.set_states(e->fmu.c, xe, e->fmu.nx);
    iterate(e, xe);
    e->fmu.get_real(e->fmu.c, e->fmu.y_vr, e->fmu.ny, y);
}

/* the reference state advanced along the mean x over [t0, t1] */
static void follow(EventFmu *e, const double *u, double t0, double t1, int nsub,
                   const double *x, double *xf, double *w) {
    memcpy(xf, x, sizeof(double) * e->fmu.nx);
    member(e, u, t0, t1, nsub, xf, w);
    e->get_state(e->fmu.c, &e->snapshot);
}

void ref_ukf_events(EventFmu *e, int K, const double *t, const double *u, const double *y,
                    int nsub, double alpha, double beta, double kappa, const double *Q,
                    const double *R, double *x, double *P) {
    const int n = e->fmu.nx, ny = e->fmu.ny, N = 2 * n + 1;
    const double lam = alpha * alpha * (n + kappa) - n, gamma = sqrt(n + lam);
    double *Wm = malloc(sizeof(double) * N), *Wc = malloc(sizeof(double) * N);
    double *L = malloc(sizeof(double) * n * n), *X = malloc(sizeof(double) * N * n);
    double *Z = malloc(sizeof(double) * N * ny), *z = malloc(sizeof(double) * ny);
    double *S = malloc(sizeof(double) * ny * ny), *Ls = malloc(sizeof(double) * ny * ny);
    double *Pxz = malloc(sizeof(double) * n * ny), *Kg = malloc(sizeof(double) * n * ny);
    double *xp = malloc(sizeof(double) * n), *w = event_work(n, e->nz);
    int k, i, j, a, b;
    for (i = 0; i < N; i++) Wm[i] = Wc[i] = 0.5 / (n + lam);
    Wm[0] = lam / (n + lam);
    Wc[0] = Wm[0] + 1.0 - alpha * alpha + beta;
    for (k = 0; k < K; k++) {
        const double *uk = u + k * (e->nu ? 1 : 0);
        if (k) {
            const double *up = u + (k - 1) * (e->nu ? 1 : 0);
            sigma_points(n, x, P, gamma, L, X);
            for (i = 0; i < N; i++) member(e, up, t[k - 1], t[k], nsub, X + i * n, w);
            follow(e, up, t[k - 1], t[k], nsub, x, xp, w);
            for (j = 0; j < n; j++) {
                x[j] = 0.0;
                for (i = 0; i < N; i++) x[j] += Wm[i] * X[i * n + j];
            }
            for (a = 0; a < n; a++)
                for (b = 0; b < n; b++) {
                    double s = Q[a * n + b];
                    for (i = 0; i < N; i++) s += Wc[i] * (X[i * n + a] - x[a]) * (X[i * n + b] - x[b]);
                    P[a * n + b] = s;
                }
        }
        sigma_points(n, x, P, gamma, L, X);
        for (i = 0; i < N; i++) member_outputs(e, uk, t[k], X + i * n, Z + i * ny, xp);
        ukf_correct(n, ny, N, Wm, Wc, X, Z, R, y + k * ny, x, P, z, S, Ls, Pxz, Kg);
    }
    free(Wm); free(Wc); free(L); free(X); free(Z); free(z); free(S); free(Ls); free(Pxz);
    free(Kg); free(xp); free(w);
}

void ref_ekf_events(EventFmu *e, int K, const double *t, const double *u, const double *y,
                    int nsub, const double *Q, const double *R, double *x, double *P) {
    const int n = e->fmu.nx, ny = e->fmu.ny;
    const double c3 = cbrt(2.220446049250313e-16);
    EkfBuf b = ekf_buffers(n, ny);
    double *hs = malloc(sizeof(double) * n), *Xp = malloc(sizeof(double) * 2 * n * n);
    double *xp = malloc(sizeof(double) * n), *Yp = malloc(sizeof(double) * 2 * n * ny);
    double *w = event_work(n, e->nz);
    int k, i, j;
    for (k = 0; k < K; k++) {
        const double *uk = u + k * (e->nu ? 1 : 0);
        for (j = 0; j < n; j++) {
            double s = fabs(x[j]) > 1.0 ? fabs(x[j]) : 1.0;
            hs[j] = (x[j] + c3 * s) - x[j];
        }
        if (k) {  /* predict: columns x +- h_j e_j and the mean, each from the reference */
            const double *up = u + (k - 1) * (e->nu ? 1 : 0);
            for (j = 0; j < 2 * n; j++) {
                memcpy(Xp + j * n, x, sizeof(double) * n);
                Xp[j * n + j % n] += j < n ? hs[j] : -hs[j - n];
                member(e, up, t[k - 1], t[k], nsub, Xp + j * n, w);
            }
            for (i = 0; i < n; i++)
                for (j = 0; j < n; j++) b.F[i * n + j] = (Xp[j * n + i] - Xp[(n + j) * n + i]) / (2 * hs[j]);
            follow(e, up, t[k - 1], t[k], nsub, x, xp, w);
            memcpy(x, xp, sizeof(double) * n);
            ekf_covariance(n, b.F, Q, P, b.T);
            for (j = 0; j < n; j++) {
                double s = fabs(x[j]) > 1.0 ? fabs(x[j]) : 1.0;
                hs[j] = (x[j] + c3 * s) - x[j];
            }
        }
        /* update: H by central differences of the outputs */
        member_outputs(e, uk, t[k], x, b.yh, xp);
        for (j = 0; j < 2 * n; j++) {
            memcpy(b.A, x, sizeof(double) * n);
            b.A[j % n] += j < n ? hs[j] : -hs[j - n];
            member_outputs(e, uk, t[k], b.A, Yp + j * ny, xp);
        }
        for (i = 0; i < ny; i++)
            for (j = 0; j < n; j++) b.H[i * n + j] = (Yp[j * ny + i] - Yp[(n + j) * ny + i]) / (2 * hs[j]);
        ekf_correct(n, ny, y + (size_t)k * ny, R, x, P, &b);
    }
    ekf_free(&b);
    free(hs); free(Xp); free(xp); free(Yp); free(w);
}
