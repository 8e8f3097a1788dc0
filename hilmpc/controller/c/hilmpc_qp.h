/* The O2 QP's blocks solved by DAQP (hilmpc_qp.c); internal to the controller. */
#ifndef HILMPC_QP_H
#define HILMPC_QP_H

#include "hilmpc.h"

/* HILMPC_QP_INF (hilmpc_config.h): DAQP's infinity, a bound beyond it binds nothing. */

/* DAQP's default settings (tolerances; the iteration cap is set per block). */
void hilmpc_qp_defaults(DAQPSettings *s);

/* The block's QP from its Hessian b->H and constraint rows b->A (b->n variables, b->m
 * constraints: the simple bounds, then the rows): the LDP transformation (Cholesky of H),
 * an empty working set. Returns 0, or < 0 when H is not positive definite. */
int hilmpc_qp_setup(hilmpc_qp_block *b, DAQPSettings *s);

/* Solve the block's QP for its gradient b->f and bounds b->bl, b->bu (the simple bounds,
 * then the rows), warm from the working set of its last solve, at most b->iter_cap
 * iterations. Returns 0 with the solution in b->x, or -1
 * (not solved: the working set is emptied, the next solve starts cold). *iterations:
 * DAQP's iterations. */
int hilmpc_qp_solve(hilmpc_qp_block *b, DAQPSettings *s, int *iterations);

#endif
