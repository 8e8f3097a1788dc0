/* Fuzz harness of the rig program's datagram path (rig_handle of hilmpc_rig.c, with
 * hilmpc_step behind it). Built against a generated project:
 *
 *   cc -DHILMPC_RIG_NO_MAIN -Iinclude -Isrc -include programs/hilmpc_rig.c
 *      fuzz_rig.c libhilmpc.a -lm                      (the driver below: main)
 *   clang -DHILMPC_FUZZ_LIBFUZZER -fsanitize=fuzzer,address,undefined ...  (libFuzzer)
 *
 * An input is a sequence of records; the first byte of each says what it is:
 *   0: a raw datagram (u8 length, bytes), as any process might send;
 *   1: a measurement of the session with a valid CRC: seq u32, t_k f64, t_sample f64,
 *      efforts and speeds f64[NC], loads f64[NL] (any bit pattern: NaN, inf, 1e300);
 *   2: a hello with a token u32;  3: a bye of the session;  4: a watchdog silence;
 *   5: the clock advances by u16 microseconds x 2^(u8 % 24).
 * Every answer is checked: a setpoint's commands are finite, within the drive's limit,
 * and move no faster than its rate limit from the last setpoint answered (the stand holds
 * it until the next; a new session starts from the initial efforts); and every datagram's
 * thread CPU time is measured against HILMPC_FUZZ_MAX_S (default 10 ms; an input over it
 * is timed three times, the fastest counts). Any violation aborts (a crash for the
 * fuzzer) and writes the input to fuzz_rig_failure.bin.
 *
 * Without libFuzzer, main() is a seeded mutation fuzzer: it runs the corpus files given
 * (reproducers), then N mutations of them (bit flips, special doubles and sequence
 * numbers, inserted, dropped and repeated records), and prints the executions, the
 * datagrams, the slowest datagram's CPU time and the inputs timed again:
 *   ./fuzz_rig N SEED CORPUS_FILE...
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifndef HILMPC_FUZZ_MAX_S
#define HILMPC_FUZZ_MAX_S 0.010
#endif
#define TOKEN 0x5eedu
#define PEER_ADDR 0x0100007fu
#define PEER_PORT 4242u

static double cpu_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static long datagrams, reruns;
static double slowest_s;  /* the slowest datagram of the run (of an input: input_s) */
static double input_s;
static double trace_s; /* HILMPC_FUZZ_TRACE_US: print datagrams slower than this */

static const uint8_t *current;  /* the input under test, written out on a failure */
static size_t current_size;

static void fail(const char *what, double value) {
    fprintf(stderr, "fuzz_rig: %s (%g)\n", what, value);
    FILE *f = fopen("fuzz_rig_failure.bin", "wb");
    if (f) {
        fwrite(current, 1, current_size, f);
        fclose(f);
        fprintf(stderr, "fuzz_rig: the input is in fuzz_rig_failure.bin\n");
    }
    abort();
}

/* Reads n bytes of the input (zeros past its end). */
static void take(const uint8_t **p, const uint8_t *end, void *dst, size_t n) {
    size_t have = (size_t)(end - *p) < n ? (size_t)(end - *p) : n;
    memset(dst, 0, n);
    memcpy(dst, *p, have);
    *p += have;
}

static void handle(rig_state *r, const unsigned char *dgram, size_t n, uint32_t addr,
                   double now, double *last_cmd) {
    unsigned char out[SETP_SIZE > SHORT_SIZE ? SETP_SIZE : SHORT_SIZE];
    int64_t sessions = r->sessions;
    double t0 = cpu_s();
    int answer = rig_handle(r, &ctl, dgram, n, addr, PEER_PORT, now, out);
    double spent = cpu_s() - t0;
    datagrams++;
    if (spent > input_s) input_s = spent;
    if (trace_s > 0 && spent > trace_s)
        fprintf(stderr, "datagram %ld: %.0f us, answer %d, status %d, qp %lld, faults %lld\n",
                datagrams, 1e6 * spent, answer, answer == SETP_SIZE ? get_u16(out + 14) : -1,
                (long long)hilmpc_qp_calls(&ctl), (long long)hilmpc_faults(&ctl));
    if (answer == -2) fail("the controller could not restart", 0);
    if (r->sessions != sessions) /* a new session: the controller started afresh */
        memcpy(last_cmd, ctl.p.effort0, sizeof(double) * HILMPC_NC);
    if (answer != SETP_SIZE) return;
    for (int i = 0; i < HILMPC_NC; ++i) {
        double cmd = get_f64(out + HEAD + 8 + 8 * i);
        if (!(cmd == cmd) || cmd > ctl.p.limit[i] || cmd < -ctl.p.limit[i])
            fail("a command beyond the limit [N*m or N]", cmd);
        double move = cmd - last_cmd[i];
        if (move < 0) move = -move;
        if (move > ctl.p.rate[i] * (1.0 + 1e-9) + 1e-9)
            fail("a command faster than the rate limit [per setpoint]", move);
        last_cmd[i] = cmd;
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

static void run_input(const uint8_t *data, size_t size);

/* An input's slowest datagram beyond the bound is timed twice more (the machine is shared:
 * a preempted or throttled thread shows CPU time it did not need); it fails only if it is
 * slow every time, which a slow path in the code is. */
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    input_s = 0.0;
    run_input(data, size);
    double fastest = input_s;
    for (int again = 0; again < 2 && fastest > HILMPC_FUZZ_MAX_S; ++again) {
        reruns++;
        input_s = 0.0;
        run_input(data, size);
        if (input_s < fastest) fastest = input_s;
    }
    if (fastest > HILMPC_FUZZ_MAX_S)
        fail("a datagram took longer than the bound, three times [s]", fastest);
    if (fastest > slowest_s) slowest_s = fastest;
    return 0;
}

static void run_input(const uint8_t *data, size_t size) {
    static int ready;
    if (!ready) {
        if (hilmpc_init(&ctl, NULL) != 0) fail("invalid default parameters", 0);
        const char *tr = getenv("HILMPC_FUZZ_TRACE_US");
        trace_s = tr ? 1e-6 * atof(tr) : 0.0;
        ready = 1;
    }
    current = data;
    current_size = size;
    hilmpc_reset(&ctl);
    rig_state r;
    rig_start(&r, 0.02);
    double now = 1.0, last_cmd[HILMPC_NC];
    memcpy(last_cmd, ctl.p.effort0, sizeof last_cmd);
    const uint8_t *p = data, *end = data + size;
    unsigned char d[512];
    int records = 0;
    while (p < end && records++ < 256) {
        uint8_t kind = *p++ % 6;
        size_t n = 0;
        if (kind == 0) {
            uint8_t len;
            take(&p, end, &len, 1);
            n = len;
            take(&p, end, d, n);
        } else if (kind == 1) {
            uint32_t seq;
            take(&p, end, &seq, 4);
            put_header(d, MEAS_SIZE, T_MEAS, seq, HILMPC_NC, 0, TOKEN);
            double v;
            take(&p, end, &v, 8);
            put_f64(d + HEAD, v); /* t_k */
            take(&p, end, &v, 8);
            put_f64(d + HEAD + 8, v); /* t_sample */
            for (int i = 0; i < HILMPC_NC; ++i) {
                take(&p, end, &v, 8);
                put_f64(d + HEAD + 16 + 8 * i, v);
                take(&p, end, &v, 8);
                put_f64(d + HEAD + 16 + 8 * SLOTS + 8 * i, v);
            }
            for (int i = 0; i < HILMPC_NL; ++i) {
                take(&p, end, &v, 8);
                put_f64(d + HEAD + 16 + 16 * SLOTS + 8 * i, v);
            }
            put_u32(d + MEAS_SIZE - 4, crc32(d, MEAS_SIZE - 4));
            n = MEAS_SIZE;
        } else if (kind == 2 || kind == 3) {
            uint32_t token = TOKEN;
            if (kind == 2) take(&p, end, &token, 4);
            n = short_datagram(d, kind == 2 ? T_HELLO : T_BYE, 0, token);
        } else if (kind == 4) {
            rig_silence(&r);
            continue;
        } else {
            uint16_t us;
            uint8_t shift;
            take(&p, end, &us, 2);
            take(&p, end, &shift, 1);
            now += 1e-6 * (double)us * (double)(1L << (shift % 24));
            continue;
        }
        /* odd records come from another address: a third process */
        uint32_t addr = (records % 7 == 0) ? PEER_ADDR + 1 : PEER_ADDR;
        handle(&r, d, n, addr, now, last_cmd);
        if (r.in_session == 0 && kind == 3) break;
    }
}

#ifndef HILMPC_FUZZ_LIBFUZZER
static uint64_t rng_state;

static uint64_t rnd(void) { /* xorshift64*: seeded, reproducible */
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return rng_state * 2685821657736338717ull;
}

static const double SPECIAL[] = {0.0, -0.0, 1e300, -1e300, 1e-310, 30.0, -30.0, 1e7,
                                 0.001, -1.0, 1e18, 4.9e-324};

static size_t mutate(uint8_t *buf, size_t n, size_t cap) {
    int edits = 1 + (int)(rnd() % 8);
    for (int e = 0; e < edits; ++e) {
        size_t at = n ? (size_t)(rnd() % n) : 0;
        switch (rnd() % 7) {
        case 0: /* a bit flip */
            if (n) buf[at] ^= (uint8_t)(1u << (rnd() % 8));
            break;
        case 1: /* a special double (NaN and inf among them) */
            if (n >= 8 && at + 8 <= n) {
                double v = SPECIAL[rnd() % (sizeof SPECIAL / sizeof SPECIAL[0])];
                uint64_t bits;
                memcpy(&bits, &v, 8);
                if (rnd() % 4 == 0) bits = 0x7ff8000000000000ull | (rnd() & 0xffff);
                if (rnd() % 5 == 0) bits = (rnd() % 2 ? 0x7ff0000000000000ull
                                                      : 0xfff0000000000000ull);
                memcpy(buf + at, &bits, 8);
            }
            break;
        case 2: /* a special sequence number */
            if (n >= 4 && at + 4 <= n) {
                uint32_t s[] = {0u, 1u, 0xffffffffu, 0x7fffffffu, 1000000u, 3000u};
                memcpy(buf + at, &s[rnd() % 6], 4);
            }
            break;
        case 3: /* drop a span */
            if (n > 8) {
                size_t len = 1 + (size_t)(rnd() % 32);
                if (at + len > n) len = n - at;
                memmove(buf + at, buf + at + len, n - at - len);
                n -= len;
            }
            break;
        case 4: /* repeat a span (more records of the same kind) */
            if (n > 8) {
                size_t len = 1 + (size_t)(rnd() % 64);
                if (at + len > n) len = n - at;
                if (n + len <= cap) {
                    memmove(buf + at + len, buf + at, n - at);
                    n += len;
                }
            }
            break;
        case 5: /* a random byte */
            if (n) buf[at] = (uint8_t)rnd();
            break;
        default: /* a clock jump record */
            if (n + 4 <= cap) {
                memmove(buf + at + 4, buf + at, n - at);
                buf[at] = 5;
                buf[at + 1] = (uint8_t)rnd();
                buf[at + 2] = (uint8_t)rnd();
                buf[at + 3] = (uint8_t)rnd();
                n += 4;
            }
        }
    }
    return n;
}

#define CAP 8192
#define MAX_CORPUS 64

int main(int argc, char **argv) {
    if (argc < 4) {
        fprintf(stderr, "usage: %s EXECUTIONS SEED CORPUS_FILE...\n", argv[0]);
        return 2;
    }
    long runs = atol(argv[1]);
    rng_state = (uint64_t)atoll(argv[2]) * 0x9e3779b97f4a7c15ull + 1u;
    static uint8_t corpus[MAX_CORPUS][CAP], buf[CAP];
    size_t sizes[MAX_CORPUS];
    int nc = 0;
    for (int a = 3; a < argc && nc < MAX_CORPUS; ++a) {
        FILE *f = fopen(argv[a], "rb");
        if (!f) {
            fprintf(stderr, "%s: cannot read %s\n", argv[0], argv[a]);
            return 2;
        }
        sizes[nc] = fread(corpus[nc], 1, CAP, f);
        fclose(f);
        LLVMFuzzerTestOneInput(corpus[nc], sizes[nc]); /* each reproducer as it is */
        nc++;
    }
    for (long i = 0; i < runs; ++i) {
        int k = (int)(rnd() % (uint64_t)nc);
        memcpy(buf, corpus[k], sizes[k]);
        size_t n = mutate(buf, sizes[k], CAP);
        LLVMFuzzerTestOneInput(buf, n);
    }
    printf("executions %ld datagrams %ld slowest_cpu_us %.1f reruns %ld\n", runs + nc,
           datagrams, 1e6 * slowest_s, reruns);
    return 0;
}
#endif
