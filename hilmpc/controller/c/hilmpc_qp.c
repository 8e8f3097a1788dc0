/* The O2 QP's independent blocks solved by DAQP, the dual active-set solver of Arnström,
 * Bemporad and Axehill (IEEE TAC 67(8), 2022), the blocks of hilmpc.control.stand_mpc
 * (mpc_solver = "qp-daqp"): min 0.5 x'Hx + f'x subject to
 * bl <= x <= bu (the amplitude limits) and bl <= A x <= bu (the rate rows).
 *
 * DAQP v0.5.0 (the library taken from the installed casadi when the project was
 * generated, external/daqp/) allocates its workspace with malloc in setup_daqp; here the
 * workspace's arrays are the block's own (hilmpc_qp_block, sized at generation, the sizes
 * of v0.5.0's allocate_daqp_workspace and setup_daqp_ldp for n variables, 2 n
 * constraints, no soft or binary constraints), and the LDP is formed with update_ldp:
 * nothing is allocated, in the setup or the step. Between solves the working set and its
 * LDL' factors stay in the block: the next solve starts from them (the warm start). */
#include <math.h>
#include <string.h>

#include "daqp/api.h"
#include "daqp/daqp.h"
#include "daqp/utils.h"
#include "hilmpc_qp.h"

void hilmpc_qp_defaults(DAQPSettings *s) { daqp_default_settings(s); }

/* Point the problem and the workspace at the block's arrays (they may have moved with
 * the controller struct). update_Rinv keeps a diagonal Hessian's factor in RinvD. */
static void bind(hilmpc_qp_block *b, DAQPSettings *s) {
    DAQPWorkspace *w = &b->work;
    b->qp.n = b->n; b->qp.m = b->m; b->qp.ms = b->n;
    b->qp.H = b->H; b->qp.f = b->f; b->qp.A = b->A;
    b->qp.bupper = b->bu; b->qp.blower = b->bl; b->qp.sense = b->sense;
    w->qp = &b->qp;
    w->n = b->n; w->m = b->m; w->ms = b->n;
    w->M = b->M; w->dupper = b->dupper; w->dlower = b->dlower;
    if (w->RinvD != NULL) w->RinvD = b->Rinv;
    else w->Rinv = b->Rinv;
    w->v = b->v; w->sense = b->work_sense; w->scaling = b->scaling;
    w->u = b->u; w->x = b->u; w->xold = b->xold;
    w->lam = b->lam; w->lam_star = b->lam_star;
    w->L = b->L; w->D = b->D; w->xldl = b->xldl; w->zldl = b->zldl; w->WS = b->WS;
    w->settings = s;
    w->bnb = NULL;
}

int hilmpc_qp_setup(hilmpc_qp_block *b, DAQPSettings *s) {
    memset(&b->qp, 0, sizeof b->qp);
    memset(&b->work, 0, sizeof b->work);
    for (int i = 0; i < b->n; ++i) b->f[i] = 0.0;
    for (int i = 0; i < b->m; ++i) {
        b->bl[i] = -1.0; b->bu[i] = 1.0; b->sense[i] = 0;
        b->scaling[i] = 1.0;
    }
    bind(b, s);
    reset_daqp_workspace(&b->work);
    if (update_ldp(UPDATE_Rinv + UPDATE_M + UPDATE_v + UPDATE_d + UPDATE_sense, &b->work) < 0)
        return -1;
    return activate_constraints(&b->work) < 0 ? -1 : 0;
}

int hilmpc_qp_solve(hilmpc_qp_block *b, DAQPSettings *s, int *iterations) {
    bind(b, s);
    s->iter_limit = b->iter_cap;
    *iterations = 0;
    /* daqp_solve without its profiling clock reads: the LDP, then its primal solution */
    int flag = update_ldp(UPDATE_v + UPDATE_d, &b->work);
    if (flag >= 0) {
        flag = daqp_ldp(&b->work);
        *iterations = b->work.iterations;
        if (flag > 0) ldp2qp_solution(&b->work);
    }
    int finite = 1;
    for (int i = 0; i < b->n; ++i) {
        b->x[i] = b->work.x[i];
        finite &= isfinite(b->x[i]) != 0;
    }
    if (flag < 1 || !finite) { /* not solved: forget the working set */
        deactivate_constraints(&b->work);
        reset_daqp_workspace(&b->work);
        return -1;
    }
    return 0;
}
