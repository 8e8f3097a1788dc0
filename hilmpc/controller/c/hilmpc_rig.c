/* hilmpc rig link: the controller as a UDP service for the stand (or its emulator).
 *   hilmpc_rig PORT [WATCHDOG_MS]
 * Listens on 127.0.0.1:PORT (HILMPC_RIG_BIND overrides the address). Protocol
 * (README.md, "Rig link"): fixed layout, little-endian, CRC-32, version 2 with sessions.
 * A stand opens a session with a hello carrying its token; the session is taken if there
 * is none or the current one has been silent longer than WATCHDOG_MS (default 20: its
 * stand is gone), and a new session starts the controller afresh; otherwise the answer
 * is busy. Only datagrams from the session's address with its token are served (others
 * are counted as foreign): for each valid measurement it runs hilmpc_step and answers
 * with a setpoint. Every bad datagram is counted, never fatal: malformed (size, magic,
 * version, type, CRC), duplicate or reordered (sequence not above the last one), gaps
 * (lost measurements: for up to max_gap missing periods the controller records the
 * setpoint the stand held, hilmpc_miss, so that its clock and command history stay
 * aligned), a jump beyond max_gap
 * (taken only when the next measurement follows it: a single stray datagram is dropped,
 * never adopted). Silences longer than WATCHDOG_MS are counted (the stand's own watchdog
 * stops the actuator). A bye of the session ends the program, which prints its counters
 * on one line. */
#define _POSIX_C_SOURCE 200112L
#include <arpa/inet.h>
#include <math.h>
#include <netinet/in.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "hilmpc.h"

#define MAGIC 0x43504d48u /* "HMPC" */
#define VERSION 2u
#define T_MEAS 1u
#define T_SETPOINT 2u
#define T_BYE 3u
#define T_HELLO 4u
#define T_WELCOME 5u
#define HEAD 20 /* magic, version, type, seq, nc, flags/status, session */
#define SLOTS (HILMPC_NC > 2 ? HILMPC_NC : 2) /* channel slots: nc, at least two */
/* header + t_k, t_sample, efforts[SLOTS], speeds[SLOTS], loads[NL] + crc 4 */
#define MEAS_SIZE (HEAD + 20 + 16 * SLOTS + 8 * HILMPC_NL)
/* header + t_k, command[SLOTS], speed_hat[SLOTS], effort_des[SLOTS] + crc 4 */
#define SETP_SIZE (HEAD + 12 + 24 * SLOTS)
#define SHORT_SIZE (HEAD + 4) /* bye, hello, welcome */

static hilmpc_controller ctl;

static uint32_t crc32(const unsigned char *p, size_t n) {
    uint32_t c = 0xffffffffu;
    for (size_t i = 0; i < n; ++i) {
        c ^= p[i];
        for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0xedb88320u & (0u - (c & 1u)));
    }
    return ~c;
}

static void put_u16(unsigned char *p, uint16_t v) {
    p[0] = (unsigned char)v;
    p[1] = (unsigned char)(v >> 8);
}
static void put_u32(unsigned char *p, uint32_t v) {
    for (int i = 0; i < 4; ++i) p[i] = (unsigned char)(v >> (8 * i));
}
static void put_f64(unsigned char *p, double d) {
    uint64_t v;
    memcpy(&v, &d, 8);
    for (int i = 0; i < 8; ++i) p[i] = (unsigned char)(v >> (8 * i));
}
static uint16_t get_u16(const unsigned char *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static uint32_t get_u32(const unsigned char *p) {
    uint32_t v = 0;
    for (int i = 0; i < 4; ++i) v |= (uint32_t)p[i] << (8 * i);
    return v;
}
static double get_f64(const unsigned char *p) {
    uint64_t v = 0;
    double d;
    for (int i = 0; i < 8; ++i) v |= (uint64_t)p[i] << (8 * i);
    memcpy(&d, &v, 8);
    return d;
}

/* The rig's side of the link, apart from its socket (so that a fuzzer drives it). */
typedef struct {
    int64_t received, malformed, duplicates, gaps, silences, foreign, refused, future, sessions;
    int64_t last_seq, pending; /* pending: a jump beyond max_gap, not yet taken */
    int stale, in_session;
    uint32_t session, peer_addr;
    uint16_t peer_port;
    double last_heard; /* monotonic time of the session's last valid datagram [s] */
    double watchdog_s;
} rig_state;

static void rig_start(rig_state *r, double watchdog_s) {
    memset(r, 0, sizeof *r);
    r->last_seq = r->pending = -1;
    r->watchdog_s = watchdog_s;
}

/* Nothing arrived for the watchdog time. */
static void rig_silence(rig_state *r) {
    r->silences += !r->stale && r->last_seq >= 0;
    r->stale = 1;
}

/* A datagram of size bytes, zeroed, with its header written (the CRC comes last). */
static void put_header(unsigned char *out, size_t size, uint16_t type, uint32_t seq,
                       uint16_t nc, uint16_t flags, uint32_t token) {
    memset(out, 0, size);
    put_u32(out, MAGIC);
    put_u16(out + 4, VERSION);
    put_u16(out + 6, type);
    put_u32(out + 8, seq);
    put_u16(out + 12, nc);
    put_u16(out + 14, flags);
    put_u32(out + 16, token);
}

static size_t short_datagram(unsigned char *out, uint16_t type, uint16_t flags,
                             uint32_t token) {
    put_header(out, SHORT_SIZE, type, 0, 0, flags, token);
    put_u32(out + SHORT_SIZE - 4, crc32(out, SHORT_SIZE - 4));
    return SHORT_SIZE;
}

/* One datagram (n bytes from address:port at monotonic time now [s]). Returns the size
 * of the answer written to out (at least SETP_SIZE bytes), 0 for none, -1 for the
 * session's bye, -2 if the controller cannot be started afresh. Its work is bounded:
 * one controller step and at most max_gap records of a held setpoint. */
static int rig_handle(rig_state *r, hilmpc_controller *c, const unsigned char *buf,
                      size_t n, uint32_t address, uint16_t port, double now,
                      unsigned char *out) {
    if (n < HEAD) {
        r->malformed++;
        return 0;
    }
    uint16_t type = get_u16(buf + 6);
    size_t want = type == T_MEAS ? MEAS_SIZE
                  : (type == T_BYE || type == T_HELLO ? SHORT_SIZE : 0);
    if (get_u32(buf) != MAGIC || get_u16(buf + 4) != VERSION || want == 0 || n != want ||
        crc32(buf, want - 4) != get_u32(buf + want - 4)) {
        r->malformed++;
        return 0;
    }
    uint32_t token = get_u32(buf + 16);
    int from_peer = r->in_session && token == r->session && address == r->peer_addr &&
                    port == r->peer_port;
    if (type == T_HELLO) {
        /* a session is taken if there is none, if its stand says hello again, or if it
         * has been silent beyond the watchdog (its stand is gone) */
        int take = token != 0 && (!r->in_session || from_peer ||
                                  now - r->last_heard > r->watchdog_s);
        if (take && !from_peer) {
            if (r->in_session && hilmpc_init(c, NULL) != 0) return -2;
            r->in_session = 1;
            r->session = token;
            r->peer_addr = address;
            r->peer_port = port;
            r->last_seq = r->pending = -1;
            r->stale = 0;
            r->sessions++;
        }
        r->refused += !take;
        if (take) r->last_heard = now;
        return (int)short_datagram(out, T_WELCOME, (uint16_t)(take ? 0 : 1), token);
    }
    if (!from_peer) { /* another process, or a stand without a session */
        r->foreign++;
        return 0;
    }
    if (type == T_BYE) return -1;
    int64_t seq = (int64_t)get_u32(buf + 8);
    if (seq <= r->last_seq) {
        r->duplicates++;
        return 0;
    }
    r->last_heard = now;
    /* a jump beyond max_gap is taken only when the next measurement follows it */
    int jump = r->last_seq >= 0 && seq - r->last_seq - 1 > c->p.max_gap;
    if (jump && seq != r->pending + 1) {
        r->future++;
        r->pending = seq;
        return 0;
    }
    if (jump) r->last_seq = r->pending; /* resynchronised: the door judges t_k */
    r->pending = -1;
    r->received++;
    r->stale = 0;
    double t_k = get_f64(buf + HEAD), t_s = get_f64(buf + HEAD + 8);
    double eff[HILMPC_NC], spd[HILMPC_NC], loads[HILMPC_NL > 0 ? HILMPC_NL : 1];
    double cmd[HILMPC_NC], sh[HILMPC_NC], des[HILMPC_NC];
    for (int i = 0; i < HILMPC_NC; ++i) {
        eff[i] = get_f64(buf + HEAD + 16 + 8 * i);
        spd[i] = get_f64(buf + HEAD + 16 + 8 * SLOTS + 8 * i);
    }
    for (int i = 0; i < HILMPC_NL; ++i)
        loads[i] = get_f64(buf + HEAD + 16 + 16 * SLOTS + 8 * i);
    /* lost measurements (at most max_gap here): the stand held the last setpoint in
     * those periods; the controller records that and keeps time (hilmpc_miss) */
    int64_t missing = r->last_seq >= 0 ? seq - r->last_seq - 1 : 0;
    r->gaps += missing;
    for (int64_t s = seq - missing; s < seq; ++s)
        hilmpc_miss(c, t_k - (double)(seq - s) * c->p.Tc);
    r->last_seq = seq;
    if (HILMPC_NL > 0) hilmpc_set_loads(c, loads);
    int status = hilmpc_step(c, t_k, t_s, eff, spd, cmd, sh, des);
    put_header(out, SETP_SIZE, T_SETPOINT, (uint32_t)seq, HILMPC_NC, (uint16_t)status,
               r->session);
    put_f64(out + HEAD, t_k);
    for (int i = 0; i < HILMPC_NC; ++i) {
        put_f64(out + HEAD + 8 + 8 * i, cmd[i]);
        put_f64(out + HEAD + 8 + 8 * SLOTS + 8 * i, sh[i]);
        put_f64(out + HEAD + 8 + 16 * SLOTS + 8 * i, des[i]);
    }
    put_u32(out + SETP_SIZE - 4, crc32(out, SETP_SIZE - 4));
    return SETP_SIZE;
}

#ifndef HILMPC_RIG_NO_MAIN
static double monotonic_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s PORT [WATCHDOG_MS]\n", argv[0]);
        return 2;
    }
    int port = atoi(argv[1]);
    double watchdog_s = (argc > 2 ? atof(argv[2]) : 20.0) * 1e-3;
    if (port <= 0 || port > 65535 || !(watchdog_s > 0.0) || watchdog_s > 3600.0) {
        fprintf(stderr, "%s: bad PORT or WATCHDOG_MS\n", argv[0]);
        return 2;
    }
    int fd = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in addr;
    memset(&addr, 0, sizeof addr);
    addr.sin_family = AF_INET;
    addr.sin_port = htons((uint16_t)port);
    const char *bind_to = getenv("HILMPC_RIG_BIND");
    if (inet_pton(AF_INET, bind_to ? bind_to : "127.0.0.1", &addr.sin_addr) != 1 || fd < 0 ||
        bind(fd, (struct sockaddr *)&addr, sizeof addr) != 0) {
        fprintf(stderr, "%s: cannot bind UDP port %d\n", argv[0], port);
        return 2;
    }
    int code = hilmpc_init(&ctl, NULL);
    if (code != 0) {
        fprintf(stderr, "%s: hilmpc_init: %s\n", argv[0], hilmpc_strerror(code));
        return 2;
    }
    printf("ready %d\n", port);
    fflush(stdout);
    rig_state r;
    rig_start(&r, watchdog_s);
    unsigned char buf[512], out[SETP_SIZE > SHORT_SIZE ? SETP_SIZE : SHORT_SIZE];
    for (;;) {
        fd_set set;
        FD_ZERO(&set);
        FD_SET(fd, &set);
        struct timeval tv = {(long)watchdog_s, (long)(fmod(watchdog_s, 1.0) * 1e6)};
        int ready = select(fd + 1, &set, NULL, NULL, &tv);
        if (ready == 0) { /* watchdog: nothing from the stand */
            rig_silence(&r);
            continue;
        }
        if (ready < 0) continue;
        struct sockaddr_in from;
        socklen_t flen = sizeof from;
        ssize_t n = recvfrom(fd, buf, sizeof buf, 0, (struct sockaddr *)&from, &flen);
        if (n < 0) continue;
        int answer = rig_handle(&r, &ctl, buf, (size_t)n, from.sin_addr.s_addr,
                                from.sin_port, monotonic_s(), out);
        if (answer == -1) break;
        if (answer == -2) {
            fprintf(stderr, "%s: cannot restart the controller\n", argv[0]);
            return 3;
        }
        if (answer > 0)
            sendto(fd, out, (size_t)answer, 0, (struct sockaddr *)&from, flen);
    }
    close(fd);
    printf("received %lld malformed %lld duplicates %lld gaps %lld silences %lld foreign %lld "
           "refused %lld future %lld sessions %lld faults %lld\n",
           (long long)r.received, (long long)r.malformed, (long long)r.duplicates,
           (long long)r.gaps, (long long)r.silences, (long long)r.foreign,
           (long long)r.refused, (long long)r.future, (long long)r.sessions,
           (long long)hilmpc_faults(&ctl));
    return 0;
}
#endif
