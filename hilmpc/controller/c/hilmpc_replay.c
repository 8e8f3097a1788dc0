/* Replay recorded measurements through the controller.
 *   hilmpc_replay IN OUT
 * IN: one line per control period, whitespace-separated:
 *   t_k t_sample effort[NC] speed[NC] load[NL]  (load: the rock load cell, if any)
 * OUT: one line per period: command[NC] speed_hat[NC] effort_des[NC] status
 * (%.17g). Exit code 0, or 2 with a one-line message on bad input. */
#include <stdio.h>

#include "hilmpc.h"

static hilmpc_controller ctl; /* static: no stack or heap for the large struct */

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: %s IN OUT\n", argv[0]);
        return 2;
    }
    FILE *in = fopen(argv[1], "r");
    if (!in) {
        fprintf(stderr, "%s: cannot open for reading\n", argv[1]);
        return 2;
    }
    FILE *out = fopen(argv[2], "w");
    if (!out) {
        fprintf(stderr, "%s: cannot open for writing\n", argv[2]);
        fclose(in);
        return 2;
    }
    int code = hilmpc_init(&ctl, NULL);
    if (code != 0) {
        fprintf(stderr, "hilmpc_init: %s\n", hilmpc_strerror(code));
        return 2;
    }
    double t_k, t_s, eff[HILMPC_NC], spd[HILMPC_NC], cmd[HILMPC_NC], sh[HILMPC_NC],
        des[HILMPC_NC], loads[HILMPC_NL > 0 ? HILMPC_NL : 1];
    long line = 0;
    for (;;) {
        int n = fscanf(in, "%lf %lf", &t_k, &t_s);
        if (n == EOF) break;
        line++;
        for (int i = 0; i < HILMPC_NC && n == 2; ++i) n = 2 * (fscanf(in, "%lf", &eff[i]) == 1);
        for (int i = 0; i < HILMPC_NC && n == 2; ++i) n = 2 * (fscanf(in, "%lf", &spd[i]) == 1);
        for (int i = 0; i < HILMPC_NL && n == 2; ++i) n = 2 * (fscanf(in, "%lf", &loads[i]) == 1);
        if (n != 2) {
            fprintf(stderr, "%s: line %ld: expected %d numbers\n", argv[1], line,
                    2 + 2 * HILMPC_NC + HILMPC_NL);
            fclose(in);
            fclose(out);
            return 2;
        }
        if (HILMPC_NL > 0) hilmpc_set_loads(&ctl, loads);
        int status = hilmpc_step(&ctl, t_k, t_s, eff, spd, cmd, sh, des);
        for (int i = 0; i < HILMPC_NC; ++i) fprintf(out, "%.17g ", cmd[i]);
        for (int i = 0; i < HILMPC_NC; ++i) fprintf(out, "%.17g ", sh[i]);
        for (int i = 0; i < HILMPC_NC; ++i) fprintf(out, "%.17g ", des[i]);
        fprintf(out, "%d\n", status);
    }
    fclose(in);
    return fclose(out) == 0 ? 0 : 2;
}
