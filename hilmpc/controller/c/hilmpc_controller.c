/* hilmpc rig controller: the logic of one control step around the generated functions
 * (hilmpc_model.c), the one implementation of the step: the Python HIL loop runs this
 * file too (hilmpc.controller.predictive.PredictiveController, through ctypes); see README.md. */
#if defined(HILMPC_PROFILE) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200112L
#endif
#include <math.h>
#include <string.h>

#include "hilmpc.h"
#include "hilmpc_model.h"
#include "hilmpc_qp.h"

/* Built with -DHILMPC_PROFILE (the bench), each step marks the thread CPU time [us] at
 * its start, before O1, before O2 and at its end in c->prof (0: not reached). */
#ifdef HILMPC_PROFILE
#include <time.h>
static double cpu_now_us(void) {
    struct timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return (double)t.tv_sec * 1e6 + (double)t.tv_nsec * 1e-3;
}
#define MARK(c, i) ((c)->prof[i] = cpu_now_us())
#else
#define MARK(c, i) ((void)(c))
#endif

#define NC HILMPC_NC
#define NX HILMPC_NX
#define NXA HILMPC_NXA
#define NZ HILMPC_NZ
#define NH HILMPC_HORIZON
#define NY HILMPC_NY

typedef int (*hm_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *,
                     int);

static int call(hilmpc_controller *c, hm_fn f) { return f(c->arg, c->res, c->iw, c->w, 0); }

static int all_finite(const double *v, int n) {
    for (int i = 0; i < n; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

static int params_valid(const hilmpc_params *p) {
    if (!(p->Tc > 0.0) || !isfinite(p->Tc) || p->n_a < 0 || !isfinite(p->nis_limit) ||
        !(p->nis_gate > 0.0) ||
        !(p->blind_time > 0.0) || !isfinite(p->blind_time) || p->max_gap < 1 ||
        p->max_gap + p->n_a + 8 > HILMPC_HIST)
        return 0;
    for (int i = 0; i < NC; ++i)
        if (!(p->limit[i] > 0.0) || !(p->rate[i] > 0.0) || !isfinite(p->limit[i]) ||
            !isfinite(p->rate[i]) || !isfinite(p->effort0[i]))
            return 0;
    for (int i = 0; i < NZ; ++i)
        if (!(p->scale[i] > 0.0)) return 0;
    if (HILMPC_MHE && !(all_finite(p->mhe_Kz, HILMPC_NZE * HILMPC_MHE_N * NY) &&
                        all_finite(p->mhe_EN, NX * HILMPC_NZE) &&
                        all_finite(p->mhe_E1, NX * HILMPC_NZE) &&
                        all_finite(p->mhe_H, HILMPC_NZE * HILMPC_NZE)))
        return 0;
    return all_finite(p->mpc_gain, NZ * NZ) && all_finite(p->G, NZ * NZ) &&
           all_finite(p->K_ss, NX * NY) && all_finite(p->S_inv_ss, NY * NY) &&
           all_finite(p->P_prior_ss, NX * NX) && all_finite(p->P_post_ss, NX * NX) &&
           all_finite(p->Q, NX * NX) && all_finite(p->R, NY * NY) && all_finite(p->H, NZ * NZ) &&
           all_finite(p->x0, NX) && all_finite(p->xa0, NXA) && all_finite(p->w0, NC) &&
           all_finite(p->P0, NX * NX) && all_finite(p->x_sw0, HILMPC_NSW);
}

size_t hilmpc_controller_size(void) { return sizeof(hilmpc_controller); }
size_t hilmpc_params_size(void) { return sizeof(hilmpc_params); }
int64_t hilmpc_faults(const hilmpc_controller *c) { return c->faults; }
int64_t hilmpc_qp_calls(const hilmpc_controller *c) { return c->qp_calls; }
int64_t hilmpc_qp_iterations_max(const hilmpc_controller *c) { return c->qp_iterations_max; }
int64_t hilmpc_mhe_qp_calls(const hilmpc_controller *c) { return c->mhe_qp_calls; }
int64_t hilmpc_mhe_qp_iterations_max(const hilmpc_controller *c) {
    return c->mhe_qp_iterations_max;
}
int64_t hilmpc_time_faults(const hilmpc_controller *c) { return c->time_faults; }
int64_t hilmpc_clamps(const hilmpc_controller *c) { return c->clamps; }
int hilmpc_in_safe_mode(const hilmpc_controller *c) { return c->safe_mode; }
int64_t hilmpc_corrections(const hilmpc_controller *c) { return c->n_nis; }

int64_t hilmpc_estimate(const hilmpc_controller *c, double *x) {
    memcpy(x, c->x_obs, sizeof c->x_obs);
    return c->j_obs;
}

int64_t hilmpc_identified(const hilmpc_controller *c, double *law) {
#if HILMPC_ROCK_ID
    memcpy(law, c->theta, sizeof c->theta);
    return (int64_t)c->mem[2];
#else
    (void)c; (void)law;
    return -1;
#endif
}

/* O2's QP blocks (hilmpc.control.stand_mpc.qp_blocks: the channels of each, from the
 * generation) with their part of the Hessian and the rate rows, set up for DAQP with an
 * empty working set. Returns < 0 when a block's Hessian is not positive definite. */
static int qp_setup(hilmpc_controller *c) {
    static const int block_of[NC] = HILMPC_QP_BLOCK_OF;
    static const int iter_cap[HILMPC_QPB] = HILMPC_QP_ITER_CAP;
    int ok = 0;
    hilmpc_qp_defaults(&c->qp_settings);
    for (int b = 0; b < HILMPC_QPB; ++b) {
        hilmpc_qp_block *blk = &c->qp[b];
        int n = 0;
        for (int ch = 0; ch < NC; ++ch)
            for (int i = 0; block_of[ch] == b && i < NH; ++i) blk->z[n++] = ch * NH + i;
        blk->n = n;
        blk->m = 2 * n;
        blk->iter_cap = iter_cap[b];
        for (int r = 0; r < n; ++r)
            for (int k = 0; k < n; ++k) {
                blk->H[r * n + k] = c->p.H[blk->z[k] * NZ + blk->z[r]];
                /* rate row of move z_r: u_r - u_(r-1) within its channel */
                blk->A[r * n + k] = k == r ? 1.0 :
                    (k == r - 1 && blk->z[r] % NH != 0) ? -1.0 : 0.0;
            }
        if (hilmpc_qp_setup(blk, &c->qp_settings) < 0) ok = -1;
    }
#if HILMPC_MHE
    /* the window QP in y = z / s, s_i = H_ii^-1/2: its Hessian's diagonal one (the window
     * Hessian spans the units of angles, speeds and torques, condition 1e18; scaled 1e13) */
    hilmpc_qp_block *w = &c->mhe_qp;
    const int NZE = HILMPC_NZE;
    w->n = w->m = NZE;
    w->iter_cap = HILMPC_MHE_ITER_CAP;
    for (int i = 0; i < NZE; ++i) {
        double h = c->p.mhe_H[i * NZE + i];
        if (!(h > 0.0)) return -1;
        c->mhe_s[i] = 1.0 / sqrt(h);
    }
    for (int r = 0; r < NZE; ++r)
        for (int k = 0; k < NZE; ++k)
            w->H[r * NZE + k] = c->mhe_s[r] * c->p.mhe_H[k * NZE + r] * c->mhe_s[k];
    if (hilmpc_qp_setup(w, &c->qp_settings) < 0) ok = -1;
#endif
    return ok;
}

void hilmpc_reset(hilmpc_controller *c) {
    const hilmpc_params *p = &c->p;
    memcpy(c->x_obs, p->x0, sizeof c->x_obs);
    memcpy(c->xa_obs, p->xa0, sizeof c->xa_obs);
    memcpy(c->w_obs, p->w0, sizeof c->w_obs);
    memcpy(c->P, p->P0, sizeof c->P);
    memcpy(c->x_sw, p->x_sw0, sizeof c->x_sw);
    memcpy(c->T_prev, p->effort0, sizeof c->T_prev);
    qp_setup(c); /* its Hessian checked by hilmpc_init */
    c->qp_iterations_max = c->mhe_qp_iterations_max = 0;
    c->j_obs = c->j_corrected = 0;
    c->steady = c->P_is_post = 1;
    c->n_commands = c->n_nis = 0;
    c->safe_mode = 0;
    c->faults = c->mpc_failures = c->qp_calls = c->mhe_qp_calls = 0;
    c->time_faults = c->clamps = c->held_periods = c->k_last = 0;
    c->has_k_last = 0;
    c->t_sample_last = -INFINITY;
    c->t_good = 0.0;
    c->n_win = c->mhe_j0 = 0;
    c->mhe_started = c->mhe_irregular = 0;
    memset(c->loads, 0, sizeof c->loads);
    c->loads_new = 0;
    memcpy(c->law, p->law0, sizeof c->law);
#if HILMPC_ROCK_ID
    memcpy(c->theta, p->theta0, sizeof c->theta);
    memcpy(c->P_theta, p->P_theta0, sizeof c->P_theta);
    memcpy(c->mem, p->mem0, sizeof c->mem);
#endif
    c->j_identified = -1;
    for (int i = 0; i < HILMPC_TQ_HIST; ++i) c->tq_j[i] = -1;
}

/* The bit law's inputs of a prediction: the law in use, no measured torque. */
static void rock_prediction(const hilmpc_controller *c, double *rock) {
    rock[0] = c->law[0]; rock[1] = c->law[1]; rock[2] = c->law[2];
    rock[3] = 0.0; rock[4] = 0.0;
}

/* The bit law's inputs of the observer's period [j Tc, (j+1) Tc): the torque measured at
 * its end, if recorded, else the law. */
static void rock_input(const hilmpc_controller *c, int64_t j, double *rock) {
    rock_prediction(c, rock);
    int64_t i = (j + 1) % HILMPC_TQ_HIST;
    if (j + 1 >= 0 && c->tq_j[i] == j + 1) {
        rock[3] = c->tq_v[i];
        rock[4] = 1.0;
    }
}

void hilmpc_set_loads(hilmpc_controller *c, const double *loads) {
    for (int i = 0; i < HILMPC_NL; ++i) c->loads[i] = loads[i];
    c->loads_new = HILMPC_NL > 0;
}

const char *hilmpc_strerror(int code) {
    switch (code) {
    case 0: return "no error";
    case HILMPC_E_NULL: return "a null pointer";
    case HILMPC_E_PARAM: return "a parameter out of range (non-finite, Tc <= 0, limits, or a "
                                "QP Hessian that is not positive definite)";
    case HILMPC_E_MODEL: return "the parameters were generated for another model (their "
                                "model_hash is not this project's HILMPC_MODEL_HASH)";
    default: return "unknown error";
    }
}

int hilmpc_init(hilmpc_controller *c, const hilmpc_params *p) {
    if (!c) return HILMPC_E_NULL;
    if (!p) p = &hilmpc_default_params;
    if (p->model_hash != HILMPC_MODEL_HASH) return HILMPC_E_MODEL;
    if (!params_valid(p)) return HILMPC_E_PARAM;
    c->p = *p;
    if (qp_setup(c) < 0) return HILMPC_E_PARAM;
    hilmpc_reset(c);
    return 0;
}

/* Commands acting during period [j Tc, (j+1) Tc): issued at tick j - n_a. */
static const double *applied(hilmpc_controller *c, int64_t j, int *status) {
    int64_t i = j - c->p.n_a;
    if (i < 0 || i >= c->n_commands) return c->p.effort0;
    if (c->n_commands - i > HILMPC_HIST) {
        *status |= HILMPC_STALE_HISTORY;
        i = c->n_commands - HILMPC_HIST;
    }
    return c->hist[i % HILMPC_HIST];
}

static void push_command(hilmpc_controller *c, const double *cmd) {
    memcpy(c->hist[c->n_commands % HILMPC_HIST], cmd, NC * sizeof(double));
    c->n_commands++;
}

/* One period of the nominal model with the bit law's inputs rock, in place on
 * (x, xa, w); y gets its outputs. */
static void advance(hilmpc_controller *c, double *x, double *xa, double *w,
                    const double *cmd, const double *rock, double *y) {
    double x1[NX], xa1[NXA], w1[NC];
    c->arg[0] = x; c->arg[1] = xa; c->arg[2] = w; c->arg[3] = cmd; c->arg[4] = rock;
    c->res[0] = x1; c->res[1] = xa1; c->res[2] = w1; c->res[3] = y;
    call(c, hm_advance);
    memcpy(x, x1, sizeof x1);
    memcpy(xa, xa1, sizeof xa1);
    memcpy(w, w1, sizeof w1);
}

static double clip(double v, double lim) { return v > lim ? lim : (v < -lim ? -lim : v); }

#if HILMPC_MHE
static double clip_to(double v, double lo, double hi) { return v > hi ? hi : (v < lo ? lo : v); }

/* The MHE's bounded window QP about its unconstrained solution z0 = c->mhe_z: min
 * 1/2 z'Hz - z0'Hz within the bounds, by DAQP in y = z / s (gradient s (-H z0)), warm from
 * its last working set; the result in c->mhe_z. Returns 0, or -1 (not solved within its
 * iterations: z0 clipped to the bounds). */
static int window_qp(hilmpc_controller *c) {
    const hilmpc_params *p = &c->p;
    const int NZE = HILMPC_NZE;
    hilmpc_qp_block *b = &c->mhe_qp;
    int iterations = 0;
    for (int i = 0; i < NZE; ++i) {
        double g = 0.0;
        for (int k = 0; k < NZE; ++k) g += p->mhe_H[k * NZE + i] * c->mhe_z[k];
        b->f[i] = -g * c->mhe_s[i];
        b->bl[i] = fmax(p->mhe_lo[i] / c->mhe_s[i], -HILMPC_QP_INF);
        b->bu[i] = fmin(p->mhe_hi[i] / c->mhe_s[i], HILMPC_QP_INF);
    }
    int flag = hilmpc_qp_solve(b, &c->qp_settings, &iterations);
    if (iterations > c->mhe_qp_iterations_max) c->mhe_qp_iterations_max = iterations;
    if (flag == 0) {
        for (int i = 0; i < NZE; ++i) c->mhe_z[i] = c->mhe_s[i] * b->x[i];
        return 0;
    }
    for (int i = 0; i < NZE; ++i) c->mhe_z[i] = clip_to(c->mhe_z[i], p->mhe_lo[i], p->mhe_hi[i]);
    return -1;
}

/* O3 by moving horizon over the last HILMPC_MHE_N periods, every period one sample on the
 * grid (hilmpc.control.estimation.MovingHorizonEstimator: z = Kz r, the box QP when a
 * bound binds; the window start moved on to the smoothed estimate). */
static int mhe_update(hilmpc_controller *c, int64_t j_s, const double *y, int *status) {
    const hilmpc_params *p = &c->p;
    const int N = HILMPC_MHE_N, NZE = HILMPC_NZE;
    double yh[NY];
    if (!c->mhe_started) {
        c->mhe_started = 1;
        c->mhe_j0 = j_s - 1;
        memcpy(c->mhe_x0, c->x_obs, sizeof c->mhe_x0);
        memcpy(c->mhe_xa0, c->xa_obs, sizeof c->mhe_xa0);
        memcpy(c->mhe_w0, c->w_obs, sizeof c->mhe_w0);
    }
    c->arg[0] = c->x_obs; c->res[0] = yh; /* the filter until the window is full */
    call(c, hm_output);
    for (int i = 0; i < NX; ++i)
        for (int j = 0; j < NY; ++j) c->x_obs[i] += p->K_ss[i * NY + j] * (y[j] - yh[j]);
    c->win_j[j_s % N] = j_s;
    memcpy(c->win_y[j_s % N], y, NY * sizeof(double));
    c->n_win++;
    int64_t j_begin = j_s - N;
    if (c->mhe_j0 > j_begin) return 0;
    if (c->n_win < N) return 0;
    for (int64_t j = j_begin + 1; j <= j_s; ++j)
        if (c->win_j[j % N] != j) return -1; /* not one sample per period */
    double y_last[3 * NC], rock[5];
    for (int64_t j = c->mhe_j0; j < j_begin; ++j) { /* move the start up to the window start */
        rock_input(c, j, rock);
        advance(c, c->mhe_x0, c->mhe_xa0, c->mhe_w0, applied(c, j, status), rock, y_last);
    }
    if (c->mhe_j0 < j_begin) c->mhe_j0 = j_begin;
    /* traj[i]: the state after i + 1 periods from the window start */
    double x[NX], xa[NXA], w[NC];
    memcpy(x, c->mhe_x0, sizeof x); memcpy(xa, c->mhe_xa0, sizeof xa);
    memcpy(w, c->mhe_w0, sizeof w);
    for (int i = 0; i <= N; ++i) {
        rock_input(c, c->mhe_j0 + i, rock);
        advance(c, x, xa, w, applied(c, c->mhe_j0 + i, status), rock, y_last);
        memcpy(c->traj_x[i], x, sizeof x);
        memcpy(c->traj_xa[i], xa, sizeof xa);
        memcpy(c->traj_w[i], w, sizeof w);
    }
    for (int i = 0; i < N; ++i) { /* residuals of the samples j0 + 1 .. j0 + N */
        int64_t j = c->mhe_j0 + 1 + i;
        c->arg[0] = c->traj_x[i]; c->res[0] = yh;
        call(c, hm_output);
        for (int k = 0; k < NY; ++k) c->mhe_r[i * NY + k] = c->win_y[j % N][k] - yh[k];
    }
    int inside = 1;
    for (int i = 0; i < NZE; ++i) {
        double s = 0.0;
        for (int k = 0; k < N * NY; ++k) s += p->mhe_Kz[i * N * NY + k] * c->mhe_r[k];
        c->mhe_z[i] = s;
        if (s < p->mhe_lo[i] || s > p->mhe_hi[i]) inside = 0;
    }
    if (!inside) {
        c->mhe_qp_calls++;
        if (window_qp(c) != 0) c->faults++;
    }
    for (int i = 0; i < NX; ++i) { /* the window end, and the arrival update */
        double sN = 0.0, s1 = 0.0;
        for (int k = 0; k < NZE; ++k) {
            sN += p->mhe_EN[i * NZE + k] * c->mhe_z[k];
            s1 += p->mhe_E1[i * NZE + k] * c->mhe_z[k];
        }
        c->x_obs[i] = c->traj_x[N - 1][i] + sN;
        c->mhe_x0[i] = c->traj_x[0][i] + s1;
    }
    memcpy(c->xa_obs, c->traj_xa[N - 1], sizeof c->xa_obs);
    memcpy(c->w_obs, c->traj_w[N - 1], sizeof c->w_obs);
    memcpy(c->mhe_xa0, c->traj_xa[0], sizeof c->mhe_xa0);
    memcpy(c->mhe_w0, c->traj_w[0], sizeof c->mhe_w0);
    c->mhe_j0 += 1;
    return 0;
}
#endif

/* Safe setpoint: the last commands moved towards zero at the rate limits. */
static void ramp_down(hilmpc_controller *c, double *command) {
    for (int i = 0; i < NC; ++i) {
        double m = fabs(c->T_prev[i]) - c->p.rate[i];
        double s = (c->T_prev[i] > 0.0) - (c->T_prev[i] < 0.0);
        c->T_prev[i] = s * (m > 0.0 ? m : 0.0);
        command[i] = c->T_prev[i];
    }
    push_command(c, c->T_prev);
}

/* Leave the loop for good: every command from now on ramps to zero (latched). */
static void enter_safe_mode(hilmpc_controller *c) {
    if (!c->safe_mode) {
        c->safe_mode = 1;
        c->faults++;
    }
}

/* A step without an estimate: no predicted speed, no desired effort. */
static void no_estimate(double *speed_hat, double *effort_des) {
    for (int i = 0; i < NC; ++i) {
        if (speed_hat) speed_hat[i] = NAN;
        if (effort_des) effort_des[i] = 0.0;
    }
}

static int safe_step(hilmpc_controller *c, double *command, double *speed_hat,
                     double *effort_des, int status) {
    ramp_down(c, command);
    no_estimate(speed_hat, effort_des);
    return status | HILMPC_SAFE_MODE;
}

/* Hold the last command for this period; held longer than HILMPC_HELD_LIMIT periods in
 * a row: safe mode. */
static int hold(hilmpc_controller *c, double *command, int status) {
    c->held_periods++;
    if (c->held_periods > HILMPC_HELD_LIMIT) enter_safe_mode(c);
    if (c->safe_mode) { /* in safe mode the ramp goes on, whatever the clock says */
        ramp_down(c, command);
        return status | HILMPC_SAFE_MODE;
    }
    push_command(c, c->T_prev);
    memcpy(command, c->T_prev, NC * sizeof(double));
    return status | HILMPC_HELD;
}

/* The last line: never faster than the rate limit from the last command sent, never
 * beyond the amplitude limit; each clamp counted. */
static void limited(hilmpc_controller *c, double *cmd) {
    int clamped = 0;
    for (int i = 0; i < NC; ++i) {
        double lo = c->T_prev[i] - c->p.rate[i], hi = c->T_prev[i] + c->p.rate[i];
        double v = cmd[i] < lo ? lo : (cmd[i] > hi ? hi : cmd[i]);
        v = clip(v, c->p.limit[i]);
        if (fabs(v - cmd[i]) > 1e-9 * c->p.limit[i]) clamped = 1;
        cmd[i] = v;
    }
    c->clamps += clamped;
}

/* Leave the steady mode: store the covariance it stood for. */
static void leave_steady(hilmpc_controller *c) {
    if (!c->steady) return;
    memcpy(c->P, c->P_is_post ? c->p.P_post_ss : c->p.P_prior_ss, sizeof c->P);
    c->steady = 0;
}



/* O2: the first commands of the MPC for the free-response error c->err. */
static int solve_mpc(hilmpc_controller *c, double *cmd) {
    const hilmpc_params *p = &c->p;
    double e[NZ], closed[NC];
    for (int z = 0; z < NZ; ++z) e[z] = c->err[z] / p->scale[z];
    for (int i = 0; i < NZ; ++i) {
        double s = 0.0;
        for (int j = 0; j < NZ; ++j) s += p->mpc_gain[i * NZ + j] * e[j];
        c->du[i] = s;
    }
    for (int ch = 0; ch < NC; ++ch)
        closed[ch] = clip(c->T_prev[ch] + c->du[ch * NH] * p->limit[ch], p->limit[ch]);
    if (!p->constrained) {
        memcpy(cmd, closed, sizeof closed);
        return 0;
    }
    int violated[NC], any = 0;
    for (int ch = 0; ch < NC; ++ch) {
        double prev = c->T_prev[ch] / p->limit[ch], r = p->rate[ch] / p->limit[ch];
        violated[ch] = 0;
        for (int i = 0; i < NH; ++i) {
            int z = ch * NH + i;
            c->lo[z] = -1.0 - prev; c->hi[z] = 1.0 - prev;
            c->lo[NZ + z] = -r; c->hi[NZ + z] = r;
            double move = c->du[z] - (i > 0 ? c->du[z - 1] : 0.0);
            if (c->du[z] < c->lo[z] || c->du[z] > c->hi[z] || move < -r || move > r)
                violated[ch] = 1;
        }
        any |= violated[ch];
    }
    if (!any) { /* convex QP: the feasible unconstrained minimiser is the optimum */
        for (int ch = 0; ch < NC; ++ch) cmd[ch] = c->T_prev[ch] + c->du[ch * NH] * p->limit[ch];
        return 0;
    }
    c->qp_calls++;
    for (int j = 0; j < NZ; ++j) {
        double s = 0.0;
        for (int i = 0; i < NZ; ++i) s += p->G[i * NZ + j] * e[i];
        c->q[j] = -2.0 * s;
    }
    /* each block with a binding limit: its QP (a block whose unconstrained minimiser is
     * feasible keeps it: the blocks are independent) */
    memcpy(c->delta, c->du, sizeof c->delta);
    for (int b = 0; b < HILMPC_QPB; ++b) {
        hilmpc_qp_block *blk = &c->qp[b];
        int binding = 0, iterations = 0, n = blk->n;
        for (int k = 0; k < n; k += NH) binding |= violated[blk->z[k] / NH];
        if (!binding) continue;
        for (int k = 0; k < n; ++k) {
            int z = blk->z[k];
            blk->f[k] = c->q[z];
            blk->bl[k] = c->lo[z]; blk->bu[k] = c->hi[z];
            blk->bl[n + k] = c->lo[NZ + z]; blk->bu[n + k] = c->hi[NZ + z];
        }
        int flag = hilmpc_qp_solve(blk, &c->qp_settings, &iterations);
        if (iterations > c->qp_iterations_max) c->qp_iterations_max = iterations;
        if (flag != 0) {
            c->mpc_failures++;
            c->faults++;
            memcpy(cmd, closed, sizeof closed);
            return HILMPC_QP_FALLBACK;
        }
        for (int k = 0; k < n; ++k) c->delta[blk->z[k]] = blk->x[k];
    }
    for (int ch = 0; ch < NC; ++ch)
        cmd[ch] = clip(c->T_prev[ch] + c->delta[ch * NH] * p->limit[ch], p->limit[ch]);
    return 0;
}

int hilmpc_window_qp(hilmpc_controller *c, const double *z0, double *z) {
#if HILMPC_MHE
    memcpy(c->mhe_z, z0, sizeof c->mhe_z);
    int status = window_qp(c);
    memcpy(z, c->mhe_z, sizeof c->mhe_z);
    return status;
#else
    (void)c; (void)z0; (void)z;
    return -2;
#endif
}

int hilmpc_mpc(hilmpc_controller *c, const double *error, const double *T_prev,
               double *command) {
    double sent[NC];
    memcpy(sent, c->T_prev, sizeof sent);
    if (T_prev) memcpy(c->T_prev, T_prev, sizeof sent);
    memcpy(c->err, error, sizeof c->err);
    int status = solve_mpc(c, command);
    memcpy(c->T_prev, sent, sizeof sent);
    return status;
}

/* hilmpc_step; missed = 1: hilmpc_miss (no sample, the stand held T_prev: no MPC). */
static int step(hilmpc_controller *c, double t_k, double t_sample, const double *efforts,
                const double *speeds, double *command, double *speed_hat,
                double *effort_des, int missed) {
    const hilmpc_params *p = &c->p;
    int status = 0;
    double y_last[3 * NC], cmd[NC], nis = 0.0, rock[5];
    memset(c->prof, 0, sizeof c->prof);
    MARK(c, 0);
    /* the door: the clock must advance; the sample must lie in [t_k - blind_time, t_k]
     * and not before the previous one */
    double k_f = isfinite(t_k) ? t_k / p->Tc : NAN;
    if (!(isfinite(k_f) && fabs(k_f) < HILMPC_MAX_TICKS) ||
        (c->has_k_last && (int64_t)llround(k_f) <= c->k_last)) {
        c->faults++;
        c->time_faults++;
        no_estimate(speed_hat, effort_des);
        return hold(c, command, status);
    }
    int64_t k = (int64_t)llround(k_f);
    c->k_last = k;
    c->has_k_last = 1;
    int fresh = isfinite(t_sample) && t_sample >= t_k - p->blind_time &&
                t_sample <= t_k + 1e-9 && t_sample >= c->t_sample_last;
    if (!fresh && !missed) {
        c->faults++;
        c->time_faults++;
    } else if (fresh) {
        c->t_sample_last = t_sample;
    }
    int64_t j_s = c->j_obs;
    if (fresh) {
        j_s = (int64_t)floor(t_sample / p->Tc + 1e-9);
        if (j_s < 0) j_s = 0;
    }
    /* running blind, or a gap too long to bridge: safe mode before any work */
    if (!c->safe_mode && (t_k - c->t_good > p->blind_time || j_s - c->j_obs > p->max_gap))
        enter_safe_mode(c);
    if (c->safe_mode) return safe_step(c, command, speed_hat, effort_des, status);
    /* the rock load cell's law readings (after the held loads): a bad one is rejected;
     * a good one's torque loads the observer's bit over the period ending at its sample */
    int rock_ok = 0;
    if (HILMPC_NR > 0 && c->loads_new) {
        rock_ok = 1; /* finite and within the load cell's plausible range */
        for (int i = 0; i < HILMPC_NR; ++i)
            rock_ok = rock_ok && fabs(c->loads[HILMPC_NH + i]) <= p->rock_range[i];
        if (!rock_ok) {
            c->faults++;
            status |= HILMPC_REJECTED_MEASUREMENT;
        } else if (HILMPC_MEAS_TORQUE && j_s > c->j_obs) {
            c->tq_j[j_s % HILMPC_TQ_HIST] = j_s;
            c->tq_v[j_s % HILMPC_TQ_HIST] = c->loads[HILMPC_NH];
        }
    }
    /* O3: advance the observer to the sample time; reject a non-finite measurement */
    int valid = fresh && all_finite(efforts, NC) && all_finite(speeds, NC);
    if (!valid) status |= HILMPC_REJECTED_MEASUREMENT;
    if (fresh && !valid) c->faults++;
    int outlier = 0, correcting = 0, steady = 0;
    double frac = 0.0, innov[NY];
    if (j_s > c->j_obs) {
        if (!(c->steady && c->P_is_post && j_s - c->j_obs == 1)) {
            leave_steady(c);
            for (int64_t j = c->j_obs; j < j_s; ++j) {
                c->arg[0] = c->P; c->arg[1] = p->Q; c->res[0] = c->P_new;
                call(c, hm_kf_predict);
                memcpy(c->P, c->P_new, sizeof c->P);
            }
        } /* else: P_post_ss predicts to P_prior_ss */
        c->P_is_post = 0;
        for (int64_t j = c->j_obs; j < j_s; ++j) {
            rock_input(c, j, rock);
            advance(c, c->x_obs, c->xa_obs, c->w_obs, applied(c, j, &status), rock, y_last);
        }
        c->j_obs = j_s;
    }
    if (valid && j_s == c->j_obs && j_s > c->j_corrected) {
        correcting = 1;
        c->j_corrected = j_s;
        for (int i = 0; i < NC; ++i) {
            c->ymeas[i] = efforts[i];
            c->ymeas[NC + i] = speeds[i];
        }
        frac = t_sample / p->Tc - (double)j_s;
        frac = frac < 0.0 ? 0.0 : (frac > 1.0 ? 1.0 : frac);
        if (frac <= 1e-9) frac = 0.0;
        steady = c->steady && frac == 0.0 && !c->P_is_post;
        if (steady) { /* the fixed gain: x + K_ss (y - C x - offset) */
            double yh[NY];
            c->arg[0] = c->x_obs; c->res[0] = yh;
            call(c, hm_output);
            for (int i = 0; i < NY; ++i) innov[i] = c->ymeas[i] - yh[i];
            for (int i = 0; i < NY; ++i)
                for (int j = 0; j < NY; ++j) nis += innov[i] * p->S_inv_ss[i * NY + j] * innov[j];
        } else {
            leave_steady(c);
            c->arg[0] = c->x_obs; c->arg[1] = c->xa_obs; c->arg[2] = c->w_obs;
            c->arg[3] = applied(c, j_s, &status); c->arg[4] = c->P; c->arg[5] = c->ymeas;
            rock_prediction(c, rock);
            c->arg[6] = &frac; c->arg[7] = p->R; c->arg[8] = rock;
            c->res[0] = c->x_new; c->res[1] = c->P_new; c->res[2] = &nis;
            call(c, hm_kf_correct);
        }
        /* its NIS beyond the gate: not a measurement of this stand, not used */
        outlier = !(nis <= p->nis_gate);
    }
    if (outlier) {
        c->faults++;
        status |= HILMPC_REJECTED_MEASUREMENT;
    } else if (valid) {
        c->t_good = t_sample;
    }
    if (correcting && !outlier) {
        c->nis[c->n_nis % HILMPC_NIS_WINDOW] = nis;
        c->n_nis++;
        if (c->n_nis >= HILMPC_NIS_WINDOW) {
            double sum = 0.0;
            for (int i = 0; i < HILMPC_NIS_WINDOW; ++i) sum += c->nis[i];
            if (sum / HILMPC_NIS_WINDOW > p->nis_limit) {
                enter_safe_mode(c);
                return safe_step(c, command, speed_hat, effort_des, status);
            }
        }
        if (!steady) memcpy(c->P, c->P_new, sizeof c->P);
        int by_mhe = 0;
#if HILMPC_MHE
        if (!c->mhe_irregular && frac != 0.0) { /* off the grid: the Kalman filter from now */
            c->mhe_irregular = 1;
            status |= HILMPC_MHE_FALLBACK;
        }
        if (!c->mhe_irregular) {
            by_mhe = 1;
            if (mhe_update(c, j_s, c->ymeas, &status) != 0) {
                c->mhe_irregular = 1; /* a missing sample in the window */
                status |= HILMPC_MHE_FALLBACK;
            }
        }
#endif
        if (!by_mhe) {
            if (steady) {
                for (int i = 0; i < NX; ++i)
                    for (int j = 0; j < NY; ++j) c->x_obs[i] += p->K_ss[i * NY + j] * innov[j];
            } else {
                memcpy(c->x_obs, c->x_new, sizeof c->x_obs);
            }
        }
        c->P_is_post = 1;
    }
#if HILMPC_ROCK_ID
    /* the bit-rock law, identified from the new sample (and the corrected state) */
    if (rock_ok && j_s == c->j_corrected && j_s > c->j_identified) {
        double th1[3], P1[9], mem1[HILMPC_NMEM];
        c->j_identified = j_s;
        c->arg[0] = c->theta; c->arg[1] = c->P_theta; c->arg[2] = c->mem;
        c->arg[3] = c->loads + HILMPC_NH; c->arg[4] = c->x_obs;
        c->res[0] = th1; c->res[1] = P1; c->res[2] = mem1; c->res[3] = c->law;
        call(c, hm_rock_update);
        memcpy(c->theta, th1, sizeof th1);
        memcpy(c->P_theta, P1, sizeof P1);
        memcpy(c->mem, mem1, sizeof mem1);
    }
#endif
    /* the measured bit loads: held from their sample on (a bad reading keeps the last) */
    if (c->loads_new) {
        c->loads_new = 0;
        if (HILMPC_NH > 0) {
            if (all_finite(c->loads, HILMPC_NH)) {
                for (int i = 0; i < HILMPC_NH; ++i) c->x_obs[NX - HILMPC_NH + i] = c->loads[i];
            } else {
                c->faults++;
                status |= HILMPC_REJECTED_MEASUREMENT;
            }
        }
    }
    /* a non-finite estimate or covariance (an overflow): safe mode, never a wedge */
    if (!all_finite(c->x_obs, NX) || (!c->steady && !all_finite(c->P, NX * NX))) {
        enter_safe_mode(c);
        return safe_step(c, command, speed_hat, effort_des, status);
    }
    /* O1: predict to the landing time of the command computed now */
    MARK(c, 1);
    int64_t n_ahead = k + p->n_a - c->j_obs;
    memcpy(c->xp, c->x_obs, sizeof c->xp);
    memcpy(c->xap, c->xa_obs, sizeof c->xap);
    memcpy(c->wp, c->w_obs, sizeof c->wp);
    double w_hat[NC];
    rock_prediction(c, rock);
    if (n_ahead > 0) {
        for (int64_t i = 0; i < n_ahead; ++i)
            advance(c, c->xp, c->xap, c->wp, applied(c, c->j_obs + i, &status), rock, c->y);
        for (int i = 0; i < NC; ++i) w_hat[i] = c->y[NC + i];
    } else { /* no delay to cross: the estimate itself */
        double ym[2 * NC];
        c->arg[0] = c->xp; c->res[0] = ym;
        call(c, hm_output);
        for (int i = 0; i < NC; ++i) w_hat[i] = ym[NC + i];
    }
    c->arg[0] = c->xp; c->arg[1] = c->xap; c->arg[2] = c->wp; c->arg[3] = c->x_sw;
    c->arg[4] = c->T_prev; c->arg[5] = rock;
    c->res[0] = c->x_sw_next; c->res[1] = c->t_des; c->res[2] = c->free_resp;
    call(c, hm_tail);
    /* O2: MPC from the predicted state */
    MARK(c, 2);
    for (int z = 0; z < NZ; ++z) c->err[z] = c->t_des[z / NH] - c->free_resp[z];
    if (missed) /* the stand held the last setpoint in this period */
        memcpy(cmd, c->T_prev, sizeof cmd);
    else
        status |= solve_mpc(c, cmd);
    for (int i = 0; i < NC; ++i) {
        if (speed_hat) speed_hat[i] = w_hat[i];
        if (effort_des) effort_des[i] = c->t_des[i];
    }
    if (!all_finite(cmd, NC) || !all_finite(w_hat, NC) || !all_finite(c->xp, NX)) {
        c->faults++;
        return hold(c, command, status);
    }
    if (!missed) c->held_periods = 0;
    memcpy(c->x_sw, c->x_sw_next, sizeof c->x_sw);
    limited(c, cmd);
    push_command(c, cmd);
    memcpy(c->T_prev, cmd, sizeof cmd);
    memcpy(command, cmd, sizeof cmd);
    (void)y_last;
    MARK(c, 3);
    return status;
}

int hilmpc_step(hilmpc_controller *c, double t_k, double t_sample, const double *efforts,
                const double *speeds, double *command, double *speed_hat,
                double *effort_des) {
    return step(c, t_k, t_sample, efforts, speeds, command, speed_hat, effort_des, 0);
}

void hilmpc_miss(hilmpc_controller *c, double t_k) {
    double none[NC], cmd[NC], held[NC];
    for (int i = 0; i < NC; ++i) none[i] = NAN;
    memcpy(held, c->T_prev, sizeof held);
    int64_t n = c->n_commands;
    (void)step(c, t_k, NAN, none, none, cmd, NULL, NULL, 1);
    /* whatever the step did (safe mode's ramp, a hold), the stand held the last setpoint:
     * the next one may move one rate step from it, no more */
    memcpy(c->T_prev, held, sizeof held);
    if (c->n_commands > n) memcpy(c->hist[(c->n_commands - 1) % HILMPC_HIST], held, sizeof held);
}
