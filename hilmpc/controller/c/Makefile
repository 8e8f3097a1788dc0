# hilmpc rig controller: static and shared library, replay and bench programs.
#   make            # libhilmpc.a, libhilmpc.so, hilmpc_replay, hilmpc_bench, hilmpc_rig,
#                 hilmpc_rt (the real-time loop, POSIX)
#   make CC=arm-linux-gnueabihf-gcc CFLAGS="-O2 -mcpu=cortex-a53" \
#        DAQP=path/to/libdaqpstat.a   # cross build: DAQP v0.5.0 built for the target
# libhilmpc.a holds DAQP's objects too (one archive to link).
CC ?= cc
AR ?= ar
CFLAGS ?= -O2
WARN = -std=c99 -Wall -Wextra
DAQP ?= external/daqp/libdaqpstat.a
SRC = src/hilmpc_controller.c src/hilmpc_qp.c src/hilmpc_model.c src/hilmpc_params.c
OBJ = $(SRC:.c=.o)
PIC = $(SRC:.c=.pic.o)

all: libhilmpc.a libhilmpc.so hilmpc_replay hilmpc_bench hilmpc_rig hilmpc_rt

HDR = include/hilmpc.h include/hilmpc_config.h src/hilmpc_model.h src/hilmpc_qp.h

src/%.o: src/%.c $(HDR)
	$(CC) $(WARN) $(CFLAGS) -Iinclude -Isrc -c $< -o $@

src/%.pic.o: src/%.c $(HDR)
	$(CC) $(WARN) $(CFLAGS) -fPIC -Iinclude -Isrc -c $< -o $@

libhilmpc.a: $(OBJ) $(DAQP)
	rm -f $@ && cp $(DAQP) $@ && $(AR) rs $@ $(OBJ)

libhilmpc.so: $(PIC) $(DAQP)
	$(CC) -shared $(CFLAGS) $(LDFLAGS) -o $@ $(PIC) $(DAQP) -lm

hilmpc_replay: programs/hilmpc_replay.c libhilmpc.a
	$(CC) $(WARN) $(CFLAGS) -Iinclude -Isrc $< libhilmpc.a $(LDFLAGS) -lm -o $@

hilmpc_bench: programs/hilmpc_bench.c libhilmpc.a
	$(CC) $(WARN) $(CFLAGS) -Iinclude -Isrc $< libhilmpc.a $(LDFLAGS) -lm -o $@

hilmpc_rig: programs/hilmpc_rig.c libhilmpc.a
	$(CC) $(WARN) $(CFLAGS) -Iinclude -Isrc $< libhilmpc.a $(LDFLAGS) -lm -o $@

hilmpc_rt: programs/hilmpc_rt.c programs/hilmpc_rt_replay.c programs/hilmpc_rt_io.h libhilmpc.a
	$(CC) $(WARN) $(CFLAGS) -Iinclude -Isrc -Iprograms programs/hilmpc_rt.c programs/hilmpc_rt_replay.c libhilmpc.a $(LDFLAGS) -lm -o $@

clean:
	rm -f $(OBJ) $(PIC) libhilmpc.a libhilmpc.so hilmpc_replay hilmpc_bench hilmpc_rig hilmpc_rt

.PHONY: all clean
