/* hilmpc rig link: the controller as a UDP service for the stand (or its emulator).
 *   hilmpc_rig PORT [WATCHDOG_MS]
 * Listens on 127.0.0.1:PORT (HILMPC_RIG_BIND overrides the address). For each valid
 * measurement datagram it runs hilmpc_step and answers with a setpoint datagram to the
 * sender. Protocol (README.md, "Rig link"): fixed layout, little-endian, CRC-32.
 * Every bad datagram is counted, never fatal: malformed (size, magic, version, type,
 * CRC), duplicate or reordered (sequence not above the last one), gaps (lost
 * measurements: the missing periods are stepped with no measurement, so that the
 * controller's clock and command history stay aligned). Silences longer than
 * WATCHDOG_MS (default 20) are counted (the stand's own watchdog stops the actuator). A
 * "bye" datagram (type 3) ends the program, which prints its counters on one line. */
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
#include <unistd.h>

#include "hilmpc.h"

#define MAGIC 0x43504d48u /* "HMPC" */
#define VERSION 1u
#define T_MEAS 1u
#define T_SETPOINT 2u
#define T_BYE 3u
#define SLOTS (HILMPC_NC > 2 ? HILMPC_NC : 2) /* channel slots: nc, at least two */
/* header 16 + t_k, t_sample, efforts[SLOTS], speeds[SLOTS], loads[NL] + crc 4 */
#define MEAS_SIZE (36 + 16 * SLOTS + 8 * HILMPC_NL)
/* header 16 + t_k, command[SLOTS], speed_hat[SLOTS], effort_des[SLOTS] + crc 4 */
#define SETP_SIZE (28 + 24 * SLOTS)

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

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s PORT [WATCHDOG_MS]\n", argv[0]);
        return 2;
    }
    int port = atoi(argv[1]);
    double watchdog_s = (argc > 2 ? atof(argv[2]) : 20.0) * 1e-3;
    if (port <= 0 || port > 65535 || !(watchdog_s > 0.0)) {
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
    if (hilmpc_init(&ctl, NULL) != 0) {
        fprintf(stderr, "%s: invalid default parameters\n", argv[0]);
        return 2;
    }
    printf("ready %d\n", port);
    fflush(stdout);
    long received = 0, malformed = 0, duplicates = 0, gaps = 0, silences = 0;
    long last_seq = -1;
    int stale = 0;
    unsigned char buf[512], out[SETP_SIZE];
    double nan_in[HILMPC_NC], cmd[HILMPC_NC], sh[HILMPC_NC], des[HILMPC_NC];
    for (int i = 0; i < HILMPC_NC; ++i) nan_in[i] = NAN;
    for (;;) {
        fd_set set;
        FD_ZERO(&set);
        FD_SET(fd, &set);
        struct timeval tv = {(long)watchdog_s, (long)(fmod(watchdog_s, 1.0) * 1e6)};
        int ready = select(fd + 1, &set, NULL, NULL, &tv);
        if (ready == 0) { /* watchdog: nothing from the stand */
            silences += !stale && last_seq >= 0;
            stale = 1;
            continue;
        }
        if (ready < 0) continue;
        struct sockaddr_in from;
        socklen_t flen = sizeof from;
        ssize_t n = recvfrom(fd, buf, sizeof buf, 0, (struct sockaddr *)&from, &flen);
        if (n < 16) {
            malformed += n >= 0;
            continue;
        }
        uint16_t type = get_u16(buf + 6);
        size_t want = type == T_MEAS ? MEAS_SIZE : (type == T_BYE ? 20 : 0);
        if (get_u32(buf) != MAGIC || get_u16(buf + 4) != VERSION || want == 0 ||
            (size_t)n != want || crc32(buf, want - 4) != get_u32(buf + want - 4)) {
            malformed++;
            continue;
        }
        if (type == T_BYE) break;
        long seq = (long)get_u32(buf + 8);
        if (seq <= last_seq) {
            duplicates++;
            continue;
        }
        received++;
        stale = 0;
        double t_k = get_f64(buf + 16), t_s = get_f64(buf + 24);
        double eff[HILMPC_NC], spd[HILMPC_NC], loads[HILMPC_NL > 0 ? HILMPC_NL : 1];
        for (int i = 0; i < HILMPC_NC; ++i) {
            eff[i] = get_f64(buf + 32 + 8 * i);
            spd[i] = get_f64(buf + 32 + 8 * SLOTS + 8 * i);
        }
        for (int i = 0; i < HILMPC_NL; ++i) loads[i] = get_f64(buf + 32 + 16 * SLOTS + 8 * i);
        /* lost measurements: keep time by stepping them, up to max_gap of them; a longer
         * gap (or a forged seq) is not stepped: the controller's door judges the clock
         * t_k itself (an outage that long leaves it blind: safe mode) */
        long missing = seq - last_seq - 1;
        gaps += missing;
        for (long s = last_seq + 1; s < seq && missing <= ctl.p.max_gap; ++s)
            hilmpc_step(&ctl, t_k - (double)(seq - s) * ctl.p.Tc, NAN, nan_in, nan_in, cmd,
                        NULL, NULL);
        last_seq = seq;
        if (HILMPC_NL > 0) hilmpc_set_loads(&ctl, loads);
        int status = hilmpc_step(&ctl, t_k, t_s, eff, spd, cmd, sh, des);
        memset(out, 0, sizeof out);
        put_u32(out, MAGIC);
        put_u16(out + 4, VERSION);
        put_u16(out + 6, T_SETPOINT);
        put_u32(out + 8, (uint32_t)seq);
        put_u16(out + 12, HILMPC_NC);
        put_u16(out + 14, (uint16_t)status);
        put_f64(out + 16, t_k);
        for (int i = 0; i < HILMPC_NC; ++i) {
            put_f64(out + 24 + 8 * i, cmd[i]);
            put_f64(out + 24 + 8 * SLOTS + 8 * i, sh[i]);
            put_f64(out + 24 + 16 * SLOTS + 8 * i, des[i]);
        }
        put_u32(out + SETP_SIZE - 4, crc32(out, SETP_SIZE - 4));
        sendto(fd, out, sizeof out, 0, (struct sockaddr *)&from, flen);
    }
    close(fd);
    printf("received %ld malformed %ld duplicates %ld gaps %ld silences %ld faults %ld\n",
           received, malformed, duplicates, gaps, silences, hilmpc_faults(&ctl));
    return 0;
}
