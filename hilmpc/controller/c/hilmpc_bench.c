/* Time hilmpc_step on recorded measurements (the replay format), replayed from the
 * start (after hilmpc_reset) until at least STEPS steps have run.
 *   hilmpc_bench IN [STEPS]
 * Prints one line: steps, mean, p50, p99, p99.9 and max step time in microseconds, by
 * the monotonic clock (wall) and then by the thread's CPU clock (cpu_*: what the step
 * itself costs, without the time the shared machine gave to others); the fraction of
 * steps that solved the MPC QP (a limit active over the horizon) and the thread CPU p99
 * of those steps. Built with -DHILMPC_PROFILE, also the thread CPU p99 and max of the
 * step's parts over the steps that ran them all: estimation (the door, O3 and the
 * identification), prediction (O1, the virtual string, the free response) and O2 (the
 * MPC, its QP, the last line). Every pass over the recording (after its reset) computes
 * the same steps, so each record's least thread CPU time over the passes is that step's
 * own cost without the machine's noise (a neighbour's cache and memory traffic, which
 * the thread CPU clock still counts): passes and the mean, p99 and max of those least
 * times over the records every full pass ran (cpu_least_*; equal to cpu_* for one pass). */
#define _POSIX_C_SOURCE 200112L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "hilmpc.h"

static hilmpc_controller ctl;

static int cmp(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s IN [STEPS]\n", argv[0]);
        return 2;
    }
    long want = argc > 2 ? atol(argv[2]) : 100000;
    FILE *in = fopen(argv[1], "r");
    if (!in) {
        fprintf(stderr, "%s: cannot open for reading\n", argv[1]);
        return 2;
    }
    long cap = 1024, n = 0;
    int width = 2 + 2 * HILMPC_NC + HILMPC_NL;
    double *rec = malloc((size_t)cap * (size_t)width * sizeof(double));
    while (rec) {
        if (n == cap) {
            cap *= 2;
            double *grown = realloc(rec, (size_t)cap * (size_t)width * sizeof(double));
            if (!grown) { free(rec); rec = NULL; break; }
            rec = grown;
        }
        int ok = 1;
        for (int i = 0; i < width && ok; ++i) ok = fscanf(in, "%lf", &rec[n * width + i]) == 1;
        if (!ok) break;
        n++;
    }
    fclose(in);
    if (!rec || n == 0 || want <= 0) {
        fprintf(stderr, "%s: no records\n", argv[1]);
        free(rec);
        return 2;
    }
    double *times = malloc((size_t)want * sizeof(double));
    double *cpu = malloc((size_t)want * sizeof(double));
    double *qp = malloc((size_t)want * sizeof(double));
    double *least = malloc((size_t)n * sizeof(double)); /* per record, over the passes */
    double *part[3];
    for (int i = 0; i < 3; ++i) part[i] = malloc((size_t)want * sizeof(double));
    if (!times || !cpu || !qp || !least || !part[0] || !part[1] || !part[2] ||
        hilmpc_init(&ctl, NULL) != 0) {
        fprintf(stderr, "setup failed\n");
        return 2;
    }
    for (long r = 0; r < n; ++r) least[r] = INFINITY;
    double cmd[HILMPC_NC], sum = 0.0, sum_cpu = 0.0;
    long n_qp = 0, n_parts = 0;
    int64_t iterations_max = 0, faults = 0; /* over every pass (a reset clears them) */
    int64_t mhe_calls = 0, mhe_iterations_max = 0;
    for (long s = 0; s <= want; ++s) {
        long r = s % n;
        if (r == 0 || s == want) {
            if (hilmpc_qp_iterations_max(&ctl) > iterations_max)
                iterations_max = hilmpc_qp_iterations_max(&ctl);
            faults += s > 0 ? hilmpc_faults(&ctl) : 0;
            mhe_calls += s > 0 ? hilmpc_mhe_qp_calls(&ctl) : 0;
            if (hilmpc_mhe_qp_iterations_max(&ctl) > mhe_iterations_max)
                mhe_iterations_max = hilmpc_mhe_qp_iterations_max(&ctl);
            if (s == want) break;
            hilmpc_reset(&ctl);
        }
        const double *row = &rec[r * width];
        struct timespec a, b, ca, cb;
        clock_gettime(CLOCK_MONOTONIC, &a);
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ca);
        int64_t calls = hilmpc_qp_calls(&ctl);
        if (HILMPC_NL > 0) hilmpc_set_loads(&ctl, row + 2 + 2 * HILMPC_NC);
        hilmpc_step(&ctl, row[0], row[1], row + 2, row + 2 + HILMPC_NC, cmd, NULL, NULL);
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &cb);
        clock_gettime(CLOCK_MONOTONIC, &b);
        times[s] = (double)(b.tv_sec - a.tv_sec) * 1e6 + (double)(b.tv_nsec - a.tv_nsec) * 1e-3;
        cpu[s] = (double)(cb.tv_sec - ca.tv_sec) * 1e6 + (double)(cb.tv_nsec - ca.tv_nsec) * 1e-3;
        sum += times[s];
        sum_cpu += cpu[s];
        if (cpu[s] < least[r]) least[r] = cpu[s];
        if (hilmpc_qp_calls(&ctl) > calls) qp[n_qp++] = cpu[s];
        if (ctl.prof[3] > 0.0) {
            for (int i = 0; i < 3; ++i) part[i][n_parts] = ctl.prof[i + 1] - ctl.prof[i];
            n_parts++;
        }
    }
    /* the records every full pass ran (all of them when the steps end on a pass) */
    long passes = want / n, covered = passes > 0 ? n : want;
    double sum_least = 0.0;
    for (long r = 0; r < covered; ++r) sum_least += least[r];
    qsort(least, (size_t)covered, sizeof(double), cmp);
    qsort(times, (size_t)want, sizeof(double), cmp);
    qsort(cpu, (size_t)want, sizeof(double), cmp);
    printf("steps %ld mean_us %.3f p50_us %.3f p99_us %.3f p999_us %.3f max_us %.3f", want,
           sum / (double)want, times[want / 2], times[(long)(0.99 * (double)(want - 1))],
           times[(long)(0.999 * (double)(want - 1))], times[want - 1]);
    printf(" cpu_mean_us %.3f cpu_p50_us %.3f cpu_p99_us %.3f cpu_p999_us %.3f cpu_max_us %.3f",
           sum_cpu / (double)want, cpu[want / 2], cpu[(long)(0.99 * (double)(want - 1))],
           cpu[(long)(0.999 * (double)(want - 1))], cpu[want - 1]);
    printf(" passes %ld cpu_least_mean_us %.3f cpu_least_p99_us %.3f cpu_least_max_us %.3f",
           passes, sum_least / (double)covered,
           least[(long)(0.99 * (double)(covered - 1))], least[covered - 1]);
    qsort(qp, (size_t)n_qp, sizeof(double), cmp);
    printf(" qp_fraction %.6f qp_cpu_p99_us %.3f qp_iterations_max %lld faults %lld",
           (double)n_qp / (double)want, n_qp ? qp[(long)(0.99 * (double)(n_qp - 1))] : 0.0,
           (long long)iterations_max, (long long)faults);
    printf(" mhe_qp_fraction %.6f mhe_qp_iterations_max %lld", (double)mhe_calls / (double)want,
           (long long)mhe_iterations_max);
    static const char *names[3] = {"estimation", "prediction", "o2"};
    for (int i = 0; i < 3 && n_parts > 0; ++i) {
        qsort(part[i], (size_t)n_parts, sizeof(double), cmp);
        printf(" %s_cpu_p99_us %.3f %s_cpu_max_us %.3f", names[i],
               part[i][(long)(0.99 * (double)(n_parts - 1))], names[i], part[i][n_parts - 1]);
    }
    printf("\n");
    for (int i = 0; i < 3; ++i) free(part[i]);
    free(least);
    free(qp);
    free(cpu);
    free(times);
    free(rec);
    return 0;
}
