/*
 * fmukf's compiled core: whole filter steps on a Model Exchange FMU.
 *
 * One step of a UKF, SR-UKF, EKF or SR-EKF (predict or update) runs here with no
 * Python between FMI calls: the sigma points (or finite-difference columns, or
 * sensitivity seeds) go through every stage of an explicit Runge-Kutta method by
 * the FMU's own C functions, then the step's linear algebra (Cholesky, triangular
 * solves, Householder QR, rank-one updates) forms the next estimate. The
 * arithmetic mirrors fmukf's Python filters operation by operation (same
 * sub-steps, same stage sums, same symmetrization), so both agree to rounding.
 *
 * The units, each with its header:
 *   model.c       the filter's dimension, the bounds, scratch memory (fe_release)
 *   fmu_calls.c   the FMI 2 / FMI 3 calls, their count, breadcrumb and error record
 *   rk.c          explicit Runge-Kutta: propagation and its sensitivity
 *   parameters.c  estimated parameters: transforms, event-mode writes, member groups
 *   linalg.c      dense linear algebra
 *   ukf.c         the UKF and SR-UKF steps (fe_ukf_predict, fe_ukf_update)
 *   ekf.c         the EKF and SR-EKF steps, output Jacobians (fe_ekf_*, fe_output_stds)
 *   gate.c        a row's measured set, its R block and the innovation gates
 *   run.c         the outputs (fe_output) and a whole run (fe_run)
 *   events.c      the event protocol: each member from the reference FMU state, event
 *                 indicators, state events located, time and step events (fe_follow)
 *   brent.c       Brent's root finder, as scipy.optimize.brentq (fe_brentq)
 *   smoother.c    the RTS backward pass over fe_run's record (fe_rts_backward)
 *   threads.c     a batch's members on several FMU instances, one thread each
 *                 (fe_threads_start, fe_threads_stop)
 * This header holds what they share and the API the Python face (fmukf.engine.kernel)
 * calls; internal functions are prefixed fe_ and hidden in the shared library.
 *
 * All matrices are dense, row-major. Lower Cholesky factors: P = L L^T.
 *
 * Return codes (fe_model.err_kind holds the same):
 *   FE_OK        the outputs are written
 *   FE_FMI       an FMI call failed: err_fn, err_status, err_time, err_member and
 *                err_state say which, when and where (the Python face raises it
 *                through the FMU instance's error choke point); or it returned a
 *                non-finite value: err_status FE_NON_FINITE, err_ref its variable
 *   FE_NOT_PD    a covariance lost positive definiteness, or a state became
 *                non-finite: nothing is written; the caller reruns the step on
 *                the Python path, which raises or repairs exactly as it always does
 *   FE_NOMEM     out of memory
 *   FE_EVENT     an event the core does not handle itself (termination asked, an event
 *                iteration that does not settle, more than max_events events, a failing
 *                CompletedIntegratorStep; event_cause says which, see events.c): nothing
 *                is written; the caller reruns the step on the Python path, which raises
 *                or decides as always
 *
 * Compile with -ffp-contract=off: fused multiply-adds would change the rounding
 * against the Python reference.
 */
#ifndef FMUKF_ENGINE_H
#define FMUKF_ENGINE_H

#include <stddef.h>

#if defined(_WIN32)
#define FE_API __declspec(dllexport)
#else
#define FE_API __attribute__((visibility("default")))
#endif

#define FE_OK 0
#define FE_FMI 1
#define FE_NOT_PD 2
#define FE_NOMEM 3
#define FE_EVENT 4

/* err_fn: which FMI function failed */
#define FN_SET_TIME 0
#define FN_SET_STATES 1
#define FN_GET_DERIVATIVES 2
#define FN_SET_REAL 3
#define FN_GET_REAL 4
#define FN_DIRECTIONAL 5
#define FN_ENTER_EVENT 6
#define FN_DISCRETE 7
#define FN_ENTER_CONTINUOUS 8
#define FN_EVENT_INDICATORS 9
#define FN_COMPLETED_STEP 10
#define FN_GET_STATES 11
#define FN_SET_FMU_STATE 12
#define FN_GET_FMU_STATE 13
#define FN_COUNT 14

/* err_status when a call returned a NaN or an infinity with an OK status (err_ref names the
 * variable): the FMU's equations failed, which the Python face raises as a
 * NonFiniteValueError */
#define FE_NON_FINITE (-2)

/* The FMU, its variables and the integrator; filled in by the Python face
 * (fmukf.engine.kernel._FeModel mirrors it field by field) or by the exported
 * estimator (fmukf/export/plant.c). */
typedef struct {
    int fmi3;
    int nx, nu, ny;
    /* the FMU's functions, called as FMI 2 or FMI 3 spells them (fmu_calls.c) */
    void *instance;
    void *set_time, *set_states, *get_der, *set_real, *get_real, *get_dd;
    const unsigned *u_vr, *y_vr, *x_vr, *dx_vr;
    int stages;
    const double *A, *b, *c;  /* Butcher tableau, A row-major stages x stages */
    double step;              /* nominal step; <= 0: one step per interval */
    const double *lower, *upper;
    int has_bounds;
    const double *nominals;
    /* what went wrong */
    int err_kind, err_fn, err_status, err_member;
    double err_time;
    double *err_state;        /* nx */
    long long n_calls;
    /* scratch (model.c) */
    double *work;
    size_t work_cap, work_used;
    double t_now;             /* last time set */
    /* the isolation breadcrumb (fmukf.isolation.breadcrumb): before each FMI call its
     * code goes to *crumb_fn, and each time set to *crumb_time; NULL: none */
    int *crumb_fn;
    double *crumb_time;
    int crumb_code[FN_COUNT]; /* per FN_*: "fe_run (compiled filter): fmi2GetDerivatives" */
    /* estimated parameters (fmukf.models.parameters, parameters.c): np of them follow the
     * nx plant states in every filter vector as unconstrained zeta_j, theta_j = g_j(zeta_j)
     * by p_kind[j] (FE_P_*), written through SetReal at p_vr in event mode (Model Exchange
     * takes a tunable parameter there). The filter's dimension is nx + np. */
    int np;
    const unsigned *p_vr;
    const int *p_kind;
    const double *p_min, *p_max;
    double *p_force;          /* np: the values the FMU holds (NaN: unknown) */
    double *p_lo, *p_hi;      /* np: the lowest and highest value written */
    long long p_writes;       /* parameter writes (event-mode entries) */
    void *enter_event, *discrete, *enter_continuous;
    double *pwork;            /* scratch of the per-member parameter groups */
    size_t pwork_cap;
    unsigned err_ref;         /* FE_NON_FINITE: the value reference of the value */
    double err_value;         /* FE_NON_FINITE: the value */
    /* the event protocol (events.c). events != 0: the plant has event indicators, time
     * events, discrete state or a CompletedIntegratorStep need, as
     * fmukf.models.fmu_me.FmuMEModel handles them: each member runs alone, started from the
     * reference FMU state (*snapshot, NULL: none) with the inputs u_keep and the event
     * iteration at its own (t0, x); after each RK step its nz indicators are compared
     * with those before it and CompletedIntegratorStep is called (needs_completed); a
     * state event (located), a time event or a step event is handled in event mode and
     * integration resumes after it. follow != 0: fe_run advances the reference state along
     * the mean (fe_follow). */
    int events, nz, needs_completed, follow;
    void *get_z, *completed, *get_states, *set_fmu_state, *get_fmu_state;
    void **snapshot;
    double *u_keep;           /* nu: the inputs last set */
    double *z_work;           /* 5 nz + 4 nx scratch */
    long long n_restores;     /* reference-state restores (SetFMUstate) */
    /* events handled in place (events.c): at most max_events within one member's
     * propagation (the Zeno guard; more end the step with FE_EVENT); the times of those in
     * the last member's propagation (last_event_times, max_events, or NULL: not kept), their
     * count, and the count over all calls */
    int max_events, n_last_events;
    double *last_event_times;
    long long n_events;
    /* events != 0: the FMU is known to hold the time t_now (at_known & 1) and the states
     * err_state (at_known & 2), so that setting them again is skipped (each member alone
     * sets the same point for its indicators, CompletedIntegratorStep and the next stage).
     * Cleared at each API call, at a restored FMU state and at event mode. */
    int at_known;
    /* more than one core (threads.c): pool != NULL (fe_threads_start) spreads the members
     * of a batch (RK propagation, outputs) over its FMU instances, one thread each; chunk
     * != 0 while this model runs members chunk_base, chunk_base + 1, ... of a larger batch
     * (errors name those members). Zero: one thread. */
    void *pool;
    int chunk, chunk_base;
    /* fe_run's hint to the event protocol: follow_x (NULL: none) the mean fe_follow will
     * advance next, from follow_t0 to follow_t1 with the inputs follow_u. A batch whose
     * member 0 is that mean (the UKF's first sigma point, a difference Jacobian's base)
     * runs it last, so that the FMU is left where fe_follow would leave it; then
     * follow_ready != 0, its end state is in z_work's last nx, follow_calls counts the FMI
     * calls up to it, and fe_follow takes the FMU state there instead of propagating the
     * mean again (events.c). */
    const double *follow_x, *follow_u;
    double follow_t0, follow_t1;
    int follow_ready;
    long long follow_calls;
    int event_cause;          /* after FE_EVENT: which of FE_EV_* the core left (events.c) */
    /* the smoother's record (fmukf.filters.smoother): smooth_rec != NULL (rows like fe_run's
     * outputs, 2 n + 2 n^2 doubles each, n = fe_dim) makes fe_run write at each row k it
     * predicts to the link into k: the prior mean m-_k (n); X (n x n): dense forms the prior
     * covariance P-_k, square-root forms M = tria([sqrt(w_i) E_i (w_i > 0)]^T, G Q^(1/2));
     * the smoother gain G = C (P-_k)^-1 (n x n) with C = cov(x_k-1, x_k | y_1..k-1) (UKF: sum
     * Wc_i dX_i dY_i^T over the predict's sigma points; EKF: P_k-1 F^T); v (n): square-root
     * forms sqrt(-w_0) E_0 where w_0 < 0, else NaN. E = A - B G^T, A, B, w the predict's rows
     * of fmukf.filters.smoother's docstring. Rows it does not predict to are not written.
     * fe_rts_backward runs the backward pass over the record. */
    double *smooth_rec;
} fe_model;

/* fe_model.event_cause: why a step ended with FE_EVENT */
#define FE_EV_TERMINATE 1     /* the FMU asked to terminate */
#define FE_EV_UNSETTLED 2     /* its event iteration did not settle */
#define FE_EV_NON_FINITE 3    /* an event indicator was not finite */
#define FE_EV_COMPLETED 4     /* CompletedIntegratorStep failed */
#define FE_EV_LOCATE 5        /* a crossing could not be bracketed for location */
#define FE_EV_TOO_MANY 6      /* more than max_events events in one member's step */
#define FE_EV_TIME_ORDER 7    /* a time event not after the current one */

#define FE_P_IDENTITY 0
#define FE_P_MIN 1            /* theta = min + exp(zeta) */
#define FE_P_MAX 2            /* theta = max - exp(zeta) */
#define FE_P_LOGIT 3          /* theta = min + (max - min) / (1 + exp(-zeta)) */

/* Return the nonzero code of expr. */
#define TRY(expr) do { int rc_ = (expr); if (rc_) return rc_; } while (0)

/* ---- the API (argument conventions at each definition) ---- */

FE_API void fe_release(fe_model *m);                                            /* model.c */
FE_API int fe_ukf_predict(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                          const double *u, double t0, double t1, const double *Wm,
                          const double *Wc, double gamma, const double *Q, const double *Qs,
                          double *mean_out, double *PL_out);                    /* ukf.c */
FE_API int fe_ukf_update(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                         const double *u, double t, const double *y, const int *mask,
                         const double *Rm, const double *Rs, const double *Wm, const double *Wc,
                         double gamma, double *mean_out, double *PL_out, double *z_out,
                         double *Ls_out, double *stats);
FE_API int fe_ekf_predict(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                          const double *u, double t0, double t1, int route, const double *Q,
                          const double *Qs, double *mean_out, double *PL_out,
                          double *F_out);                                       /* ekf.c */
FE_API int fe_ekf_update(fe_model *m, const double *mean, const double *PL, int sqrt_form,
                         const double *u, double t, const double *y, const int *mask,
                         const double *Rm, const double *Rs, int joseph, int route,
                         double *mean_out, double *PL_out, double *yhat, double *Ls_out,
                         double *stats);
FE_API int fe_output_stds(fe_model *m, int K, const double *t, const double *U,
                          const double *means, const double *covs, int route, double *sd);
FE_API int fe_threads_start(fe_model *m, int n, fe_model *extra);            /* threads.c */
FE_API void fe_threads_stop(fe_model *m);
FE_API int fe_rts_backward(int sqrt_form, int n, int K, const double *means, const double *covs,
                           const double *links, const double *next_link, double *ms,
                           double *Ps, double *sm, double *ssd, double *scov);  /* smoother.c */
FE_API int fe_output(fe_model *m, const double *x, const double *u, double t,
                     double *y);                                                /* run.c */
FE_API int fe_follow(fe_model *m, const double *x, const double *u, double t0, double t1,
                     double *x1);                                            /* events.c */
FE_API int fe_run(fe_model *m, int kind, int sqrt_form, int k0, int K, const double *t,
                  const double *U, const double *Y, const double *Wm, const double *Wc,
                  double gamma, const double *Q, const double *Qs, const double *R, int joseph,
                  int jac_route, int out_route, double *mean, double *PL, double *means,
                  double *covs, double *outs, double *innov, double *Sout, double *nis, int *dof,
                  double *loglik, const double *Rrows, const double *gate,
                  unsigned char *gated, int joint, int *gate_run, unsigned char *gate_off,
                  int gate_limit);

#endif
