/* The I/O of hilmpc_rt, the real-time loop: where its measurements come from and where
 * its setpoints go. The project ships one implementation, hilmpc_rt_replay.c (the
 * recorded measurements of a replay file, played one per period; the setpoints kept in
 * memory and written when the loop ends); on a rig, write these four functions for its
 * data acquisition and drive (a fieldbus, shared memory, a DAQ card) and link that file
 * in its place (README.md, "Real-time loop"). hilmpc_rt_io_read and hilmpc_rt_io_write
 * run inside the loop: they must not block beyond the period, allocate or print. */
#ifndef HILMPC_RT_IO_H
#define HILMPC_RT_IO_H

#include <stdint.h>

#include "hilmpc.h"

/* One period's measurements: the sample time [s], the coupling efforts and top speeds per
 * channel (SI, hilmpc_step's order) and the rock load cell's readings (hilmpc_set_loads). */
typedef struct {
    double t_sample;
    double efforts[HILMPC_NC], speeds[HILMPC_NC];
    double loads[HILMPC_NL > 0 ? HILMPC_NL : 1];
} hilmpc_rt_sample;

/* Before the loop: open the source (the command line's IN) for periods of Tc [s].
 * Returns the number of periods it can serve (INT64_MAX: no end, a rig), or -1 after one
 * line on stderr. */
int64_t hilmpc_rt_io_open(const char *source, double Tc);

/* Period k's measurement: 1 read into *s, 0 none arrived this period (the controller is
 * told with hilmpc_miss), -1 the source has ended (the loop stops). */
int hilmpc_rt_io_read(int64_t k, hilmpc_rt_sample *s);

/* Period k's setpoint for the drive (HILMPC_NC efforts) and hilmpc_step's status, or -1
 * for a period the loop missed (the drive held the last setpoint). */
void hilmpc_rt_io_write(int64_t k, const double *command, int status);

/* After the loop: write what is kept to the sink (the command line's -o OUT, or NULL)
 * and release the source. Returns 0, or -1 after one line on stderr. */
int hilmpc_rt_io_close(const char *sink);

#endif /* HILMPC_RT_IO_H */
