/* hilmpc_rt's I/O from a replay file (hilmpc_rt_io.h): the recorded measurements (one line
 * per period, hilmpc_replay's input format: t_k t_sample effort[NC] speed[NC] load[NL])
 * are read into memory before the loop and handed out one per period; the setpoints are
 * kept in memory and written at the end, one line per period: command[NC] status (-1: a
 * period the loop missed). Nothing is allocated or printed inside the loop. */
#include <stdio.h>
#include <stdlib.h>

#include "hilmpc_rt_io.h"

#define WIDTH (2 + 2 * HILMPC_NC + HILMPC_NL)

static double *records, *setpoints;
static int *statuses;
static int64_t n_records, n_written;

int64_t hilmpc_rt_io_open(const char *source, double Tc) {
    (void)Tc;
    FILE *in = fopen(source, "r");
    if (!in) {
        fprintf(stderr, "%s: cannot open for reading\n", source);
        return -1;
    }
    int64_t cap = 1024;
    records = malloc((size_t)cap * WIDTH * sizeof(double));
    for (n_records = 0; records; ++n_records) {
        if (n_records == cap) {
            cap *= 2;
            double *grown = realloc(records, (size_t)cap * WIDTH * sizeof(double));
            if (!grown) break;
            records = grown;
        }
        int got = 0;
        for (int i = 0; i < WIDTH; ++i) got += fscanf(in, "%lf", &records[n_records * WIDTH + i]) == 1;
        if (got == 0) break;
        if (got != WIDTH) {
            fprintf(stderr, "%s: line %lld: expected %d numbers\n", source,
                    (long long)n_records + 1, WIDTH);
            fclose(in);
            return -1;
        }
    }
    fclose(in);
    setpoints = malloc((size_t)(n_records > 0 ? n_records : 1) * HILMPC_NC * sizeof(double));
    statuses = malloc((size_t)(n_records > 0 ? n_records : 1) * sizeof(int));
    if (!records || !setpoints || !statuses) {
        fprintf(stderr, "%s: out of memory\n", source);
        return -1;
    }
    if (n_records == 0) {
        fprintf(stderr, "%s: no records\n", source);
        return -1;
    }
    n_written = 0;
    return n_records;
}

int hilmpc_rt_io_read(int64_t k, hilmpc_rt_sample *s) {
    if (k >= n_records) return -1;
    const double *r = records + k * WIDTH;
    s->t_sample = r[1];
    for (int i = 0; i < HILMPC_NC; ++i) {
        s->efforts[i] = r[2 + i];
        s->speeds[i] = r[2 + HILMPC_NC + i];
    }
    for (int i = 0; i < HILMPC_NL; ++i) s->loads[i] = r[2 + 2 * HILMPC_NC + i];
    return 1;
}

void hilmpc_rt_io_write(int64_t k, const double *command, int status) {
    if (k >= n_records) return;
    for (int i = 0; i < HILMPC_NC; ++i) setpoints[k * HILMPC_NC + i] = command[i];
    statuses[k] = status;
    if (k + 1 > n_written) n_written = k + 1;
}

int hilmpc_rt_io_close(const char *sink) {
    int code = 0;
    if (sink) {
        FILE *out = fopen(sink, "w");
        if (!out) {
            fprintf(stderr, "%s: cannot open for writing\n", sink);
            code = -1;
        } else {
            for (int64_t k = 0; k < n_written; ++k) {
                for (int i = 0; i < HILMPC_NC; ++i) fprintf(out, "%.17g ", setpoints[k * HILMPC_NC + i]);
                fprintf(out, "%d\n", statuses[k]);
            }
            if (fclose(out) != 0) {
                fprintf(stderr, "%s: write failed\n", sink);
                code = -1;
            }
        }
    }
    free(records);
    free(setpoints);
    free(statuses);
    return code;
}
