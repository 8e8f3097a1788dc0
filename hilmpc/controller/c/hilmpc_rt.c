/* hilmpc real-time loop: one hilmpc_step per control period, paced by absolute
 * clock_nanosleep on the monotonic clock, with what a real-time loop takes where the
 * system permits it: SCHED_FIFO, mlockall (no page fault inside the loop) and a CPU
 * (and, on Linux, no timer slack: a normal thread's sleeps are otherwise 50 us late).
 *   hilmpc_rt [-n STEPS] [-p PRIORITY] [-c CPU] [-o OUT] [-H HISTOGRAM] IN
 * IN and OUT go to the I/O of hilmpc_rt_io.h (as shipped: IN the recorded measurements
 * of a replay file, OUT one line per period, command[NC] status, -1 for a missed
 * period). PRIORITY: SCHED_FIFO's (default 80; 0: none asked). CPU: the CPU to run on
 * (default: none chosen). HISTOGRAM: the wake-up latency histogram, one line per
 * microsecond bin with at least one wake-up: "latency_us count".
 *
 * Each period k wakes at t0 + (k + 1) Tc (absolute: no drift), reads period k's
 * measurement, steps (or, with none, hilmpc_miss: the drive held its setpoint) and
 * writes the setpoint. A step that ends after the next wake-up time is an overrun; the
 * periods whose wake-up time passed meanwhile are missed: the drive held the last
 * setpoint, the controller is told with hilmpc_miss (its clock and command history stay
 * aligned; beyond max_gap it enters safe mode) and the loop goes on at the next period
 * still ahead. Nothing is allocated inside the loop.
 *
 * What it could not get is said on stderr, one line each (running unprivileged:
 * SCHED_FIFO and a large mlockall are refused), and in the summary, one line on stdout:
 *   period_us periods steps missed lost overruns wake_p50_us wake_p99_us wake_p999_us wake_max_us
 *   step_cpu_p50_us step_cpu_p99_us step_cpu_max_us faults safe_mode sched_fifo
 *   mlockall cpu
 * (periods: run in all; steps: of them stepped with a measurement; missed: by the
 * loop's overruns; lost: no measurement from the I/O; wake: the time from the period's wake-up time to the loop running again, by the
 * monotonic clock; step_cpu: the thread CPU time of the step and its I/O; sched_fifo
 * and mlockall "yes" or the reason refused, cpu the CPU chosen or "any").
 * Exit code 0, or 2 with a one-line message on bad input. */
#if defined(__linux__)
#define _GNU_SOURCE /* sched_setaffinity */
#else
#define _POSIX_C_SOURCE 200809L
#endif
#include <errno.h>
#include <sched.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#if defined(__linux__)
#include <sys/prctl.h>
#endif
#include <time.h>
#include <unistd.h>

#include "hilmpc.h"
#include "hilmpc_rt_io.h"

#define BINS 100000 /* 1 us bins: 0 .. 99.999 ms; later ones in the last bin */

static hilmpc_controller ctl;
static int64_t wake_hist[BINS], cpu_hist[BINS];

static int64_t ns_of(const struct timespec *t) {
    return (int64_t)t->tv_sec * 1000000000 + t->tv_nsec;
}

static struct timespec timespec_of(int64_t ns) {
    struct timespec t;
    t.tv_sec = (time_t)(ns / 1000000000);
    t.tv_nsec = (long)(ns % 1000000000);
    return t;
}

static int64_t now_ns(clockid_t clock) {
    struct timespec t;
    clock_gettime(clock, &t);
    return ns_of(&t);
}

static void count(int64_t *hist, int64_t ns) {
    int64_t us = ns < 0 ? 0 : ns / 1000;
    hist[us < BINS ? us : BINS - 1]++;
}

/* The q-quantile [us] of a histogram of n entries (the upper edge of its bin). */
static long quantile(const int64_t *hist, int64_t n, double q) {
    int64_t need = (int64_t)(q * (double)n + 0.999999), seen = 0;
    if (need < 1) need = 1;
    for (long b = 0; b < BINS; ++b) {
        seen += hist[b];
        if (seen >= need) return b + 1;
    }
    return BINS;
}

static long largest(const int64_t *hist) {
    for (long b = BINS - 1; b >= 0; --b)
        if (hist[b]) return b + 1;
    return 0;
}

/* Touch a stack region so that its pages are resident (locked with mlockall). */
static void prefault_stack(void) {
    volatile unsigned char stack[64 * 1024];
    for (size_t i = 0; i < sizeof stack; i += 4096) stack[i] = 0;
}

static const char *usage =
    "usage: %s [-n STEPS] [-p PRIORITY] [-c CPU] [-o OUT] [-H HISTOGRAM] IN\n";

int main(int argc, char **argv) {
    long long steps = -1;
    int priority = 80, cpu = -1, opt;
    const char *out = NULL, *histogram = NULL;
    char *end;
    while ((opt = getopt(argc, argv, "n:p:c:o:H:")) != -1) {
        switch (opt) {
        case 'n':
            steps = strtoll(optarg, &end, 10);
            if (*end || steps <= 0) {
                fprintf(stderr, "-n %s: not a positive number of steps\n", optarg);
                return 2;
            }
            break;
        case 'p':
            priority = (int)strtol(optarg, &end, 10);
            if (*end || priority < 0 || priority > 99) {
                fprintf(stderr, "-p %s: not a SCHED_FIFO priority 0..99\n", optarg);
                return 2;
            }
            break;
        case 'c':
            cpu = (int)strtol(optarg, &end, 10);
            if (*end || cpu < 0) {
                fprintf(stderr, "-c %s: not a CPU number\n", optarg);
                return 2;
            }
            break;
        case 'o': out = optarg; break;
        case 'H': histogram = optarg; break;
        default: fprintf(stderr, usage, argv[0]); return 2;
        }
    }
    if (optind != argc - 1) {
        fprintf(stderr, usage, argv[0]);
        return 2;
    }
    int code = hilmpc_init(&ctl, NULL);
    if (code != 0) {
        fprintf(stderr, "hilmpc_init: %s\n", hilmpc_strerror(code));
        return 2;
    }
    const double Tc = ctl.p.Tc;
    const int64_t period = (int64_t)(Tc * 1e9 + 0.5);
    int64_t available = hilmpc_rt_io_open(argv[optind], Tc);
    if (available < 0) return 2;
    int64_t n = steps > 0 && steps < available ? steps : available;

    /* what the system permits (each refusal said once, the loop runs anyway) */
    char fifo[64] = "not asked", locked[64] = "yes", where[32] = "any";
    if (priority > 0) {
        struct sched_param sp;
        memset(&sp, 0, sizeof sp);
        sp.sched_priority = priority;
        if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0) {
            snprintf(fifo, sizeof fifo, "yes");
        } else {
            snprintf(fifo, sizeof fifo, "no(%s)", strerror(errno));
            fprintf(stderr, "hilmpc_rt: SCHED_FIFO priority %d refused: %s "
                    "(unprivileged: give CAP_SYS_NICE or an rtprio limit, README)\n",
                    priority, strerror(errno));
        }
    }
    if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
        snprintf(locked, sizeof locked, "no(%s)", strerror(errno));
        fprintf(stderr, "hilmpc_rt: mlockall refused: %s (raise the memlock limit, "
                "README): page faults may enter the loop\n", strerror(errno));
    }
    if (cpu >= 0) {
#if defined(__linux__)
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set) == 0) {
            snprintf(where, sizeof where, "%d", cpu);
        } else {
            snprintf(where, sizeof where, "any(refused)");
            fprintf(stderr, "hilmpc_rt: CPU %d refused: %s\n", cpu, strerror(errno));
        }
#else
        snprintf(where, sizeof where, "any(unsupported)");
        fprintf(stderr, "hilmpc_rt: choosing a CPU is not supported on this system\n");
#endif
    }
#if defined(__linux__)
    /* the timer slack a normal thread's sleeps get (50 us by default): none */
    prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL);
#endif
    prefault_stack();

    hilmpc_rt_sample s;
    double cmd[HILMPC_NC], sh[HILMPC_NC], des[HILMPC_NC];
    int64_t missed = 0, lost = 0, overruns = 0, woken = 0, stepped = 0;
    int64_t t0 = now_ns(CLOCK_MONOTONIC), wake = t0;
    for (int64_t k = 0; k < n; ++k) {
        wake += period;
        struct timespec at = timespec_of(wake);
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &at, NULL) == EINTR) {
        }
        count(wake_hist, now_ns(CLOCK_MONOTONIC) - wake);
        woken++;
        int64_t c0 = now_ns(CLOCK_THREAD_CPUTIME_ID);
        int got = hilmpc_rt_io_read(k, &s);
        if (got < 0) break;
        double t_k = (double)k * Tc;
        int status;
        if (got == 1) {
            if (HILMPC_NL > 0) hilmpc_set_loads(&ctl, s.loads);
            status = hilmpc_step(&ctl, t_k, s.t_sample, s.efforts, s.speeds, cmd, sh, des);
        } else {
            hilmpc_miss(&ctl, t_k);
            memcpy(cmd, ctl.T_prev, sizeof cmd);
            status = -1;
            lost++;
        }
        hilmpc_rt_io_write(k, cmd, status);
        count(cpu_hist, now_ns(CLOCK_THREAD_CPUTIME_ID) - c0);
        stepped++;
        int64_t done = now_ns(CLOCK_MONOTONIC);
        if (done > wake + period) { /* overran the next wake-up time */
            overruns++;
            while (done > wake + period && k + 1 < n) { /* periods gone meanwhile */
                wake += period;
                k++;
                missed++;
                hilmpc_miss(&ctl, (double)k * Tc);
                hilmpc_rt_io_write(k, ctl.T_prev, -1);
            }
        }
    }
    int closed = hilmpc_rt_io_close(out);
    if (histogram) {
        FILE *h = fopen(histogram, "w");
        if (!h) {
            fprintf(stderr, "%s: cannot open for writing\n", histogram);
            return 2;
        }
        for (long b = 0; b < BINS; ++b)
            if (wake_hist[b]) fprintf(h, "%ld %lld\n", b, (long long)wake_hist[b]);
        if (fclose(h) != 0) {
            fprintf(stderr, "%s: write failed\n", histogram);
            return 2;
        }
    }
    printf("period_us %.3f periods %lld steps %lld missed %lld lost %lld overruns %lld "
           "wake_p50_us %ld wake_p99_us %ld wake_p999_us %ld wake_max_us %ld step_cpu_p50_us %ld "
           "step_cpu_p99_us %ld step_cpu_max_us %ld faults %lld safe_mode %d sched_fifo %s "
           "mlockall %s cpu %s\n",
           period / 1e3, (long long)(stepped + missed), (long long)(stepped - lost),
           (long long)missed, (long long)lost, (long long)overruns,
           quantile(wake_hist, woken, 0.5), quantile(wake_hist, woken, 0.99),
           quantile(wake_hist, woken, 0.999), largest(wake_hist),
           quantile(cpu_hist, stepped, 0.5), quantile(cpu_hist, stepped, 0.99),
           largest(cpu_hist), (long long)hilmpc_faults(&ctl), hilmpc_in_safe_mode(&ctl),
           fifo, locked, where);
    return closed == 0 ? 0 : 2;
}
