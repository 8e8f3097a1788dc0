/* Time hilmpc_step on recorded measurements (the replay format), replayed from the
 * start (after hilmpc_reset) until at least STEPS steps have run.
 *   hilmpc_bench IN [STEPS]
 * Prints one line: steps, mean, p50, p99, p99.9 and max step time in microseconds. */
#define _POSIX_C_SOURCE 199309L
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
    if (!times || hilmpc_init(&ctl, NULL) != 0) {
        fprintf(stderr, "setup failed\n");
        return 2;
    }
    double cmd[HILMPC_NC], sum = 0.0;
    for (long s = 0; s < want; ++s) {
        long r = s % n;
        if (r == 0) hilmpc_reset(&ctl);
        const double *row = &rec[r * width];
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        if (HILMPC_NL > 0) hilmpc_set_loads(&ctl, row + 2 + 2 * HILMPC_NC);
        hilmpc_step(&ctl, row[0], row[1], row + 2, row + 2 + HILMPC_NC, cmd, NULL, NULL);
        clock_gettime(CLOCK_MONOTONIC, &b);
        times[s] = (double)(b.tv_sec - a.tv_sec) * 1e6 + (double)(b.tv_nsec - a.tv_nsec) * 1e-3;
        sum += times[s];
    }
    qsort(times, (size_t)want, sizeof(double), cmp);
    printf("steps %ld mean_us %.3f p50_us %.3f p99_us %.3f p999_us %.3f max_us %.3f\n", want,
           sum / (double)want, times[want / 2], times[(long)(0.99 * (double)(want - 1))],
           times[(long)(0.999 * (double)(want - 1))], times[want - 1]);
    free(times);
    free(rec);
    return 0;
}
