/* DAQP on the predictive controller's own MPC QPs (benchmarks/bench_qp_daqp.py writes
 * them): the workspace set up once, then per QP update_ldp(UPDATE_v | UPDATE_d) and
 * daqp_solve, warm from the previous working set (DAQP v0.5.0, as the installed casadi
 * ships it). Prints the thread CPU time per solve, the iterations, and the largest
 * difference to the reference solutions in the file.
 *   daqp_probe PREFIX N [REPEATS]   (PREFIX_H.txt, PREFIX_D.txt, PREFIX_qp.txt; N vars) */
#define _POSIX_C_SOURCE 200112L
#include <daqp/api.h>
#include <daqp/utils.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double *load(const char *path, long cols, long *rows) {
    FILE *f = fopen(path, "r");
    if (!f) { fprintf(stderr, "%s: cannot open\n", path); exit(2); }
    long cap = 1 << 16, n = 0;
    double *v = malloc((size_t)cap * sizeof *v);
    while (v && fscanf(f, "%lf", &v[n]) == 1)
        if (++n == cap) { cap *= 2; v = realloc(v, (size_t)cap * sizeof *v); }
    fclose(f);
    if (!v) exit(2);
    *rows = n / cols;
    return v;
}

static double cpu_us(void) {
    struct timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return (double)t.tv_sec * 1e6 + (double)t.tv_nsec * 1e-3;
}

static int cmp(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc < 3) { fprintf(stderr, "usage: %s PREFIX N [REPEATS]\n", argv[0]); return 2; }
    int n = atoi(argv[2]), reps = argc > 3 ? atoi(argv[3]) : 10;
    char p[512];
    long r, K;
    snprintf(p, sizeof p, "%s_H.txt", argv[1]);
    double *H = load(p, n, &r);
    snprintf(p, sizeof p, "%s_D.txt", argv[1]);
    double *D = load(p, n, &r);
    snprintf(p, sizeof p, "%s_qp.txt", argv[1]);
    double *Q = load(p, 6 * n, &K); /* per QP: q, lower bounds, upper bounds, reference x */
    double *f = malloc((size_t)n * sizeof *f), *bu = malloc(2 * (size_t)n * sizeof *bu);
    double *bl = malloc(2 * (size_t)n * sizeof *bl), *x = malloc((size_t)n * sizeof *x);
    double *lam = malloc((2 * (size_t)n + 1) * sizeof *lam);
    int *sense = calloc(2 * (size_t)n, sizeof *sense);
    double *t = malloc((size_t)(K * reps) * sizeof *t);
    memcpy(f, Q, (size_t)n * sizeof *f);
    memcpy(bl, Q + n, 2 * (size_t)n * sizeof *bl);
    memcpy(bu, Q + 3 * n, 2 * (size_t)n * sizeof *bu);
    DAQPProblem qp = {n, 2 * n, n, H, f, D, bu, bl, sense};
    DAQPSettings s;
    daqp_default_settings(&s);
    s.iter_limit = 4 * n + 10;
    DAQPWorkspace work;
    memset(&work, 0, sizeof work);
    work.settings = &s;
    if (setup_daqp(&qp, &work, NULL) < 0) { fprintf(stderr, "setup failed\n"); return 1; }
    DAQPResult res;
    res.x = x;
    res.lam = lam;
    double worst = 0.0;
    int fails = 0, max_iter = 0;
    for (int rep = 0; rep < reps; ++rep)
        for (long k = 0; k < K; ++k) {
            const double *row = Q + k * 6 * n;
            memcpy(f, row, (size_t)n * sizeof *f);
            memcpy(bl, row + n, 2 * (size_t)n * sizeof *bl);
            memcpy(bu, row + 3 * n, 2 * (size_t)n * sizeof *bu);
            double a = cpu_us();
            update_ldp(UPDATE_v + UPDATE_d, &work);
            daqp_solve(&res, &work);
            t[rep * K + k] = cpu_us() - a;
            fails += res.exitflag < 1;
            if (res.iter > max_iter) max_iter = res.iter;
            for (int i = 0; rep == 0 && i < n; ++i)
                if (fabs(x[i] - row[5 * n + i]) > worst) worst = fabs(x[i] - row[5 * n + i]);
        }
    long N = K * reps;
    qsort(t, (size_t)N, sizeof *t, cmp);
    printf("qps %ld n %d cpu_p50_us %.3f cpu_p99_us %.3f cpu_max_us %.3f failures %d "
           "max_iterations %d max_abs_difference %.3e\n", K, n, t[N / 2],
           t[(long)(0.99 * (double)(N - 1))], t[N - 1], fails, max_iter, worst);
    return 0;
}
