# hilmpc rig controller: static and shared library, replay and bench programs.
#   make            # libhilmpc.a, libhilmpc.so, hilmpc_replay, hilmpc_bench, hilmpc_rig
#   make CC=arm-linux-gnueabihf-gcc CFLAGS="-O2 -mcpu=cortex-a53"   # cross build
CC ?= cc
AR ?= ar
CFLAGS ?= -O2
WARN = -std=c99 -Wall -Wextra
SRC = src/hilmpc_controller.c src/hilmpc_model.c src/hilmpc_params.c
OBJ = $(SRC:.c=.o)
PIC = $(SRC:.c=.pic.o)

all: libhilmpc.a libhilmpc.so hilmpc_replay hilmpc_bench hilmpc_rig

src/%.o: src/%.c include/hilmpc.h include/hilmpc_config.h src/hilmpc_model.h
	$(CC) $(WARN) $(CFLAGS) -Iinclude -Isrc -c $< -o $@

src/%.pic.o: src/%.c include/hilmpc.h include/hilmpc_config.h src/hilmpc_model.h
	$(CC) $(WARN) $(CFLAGS) -fPIC -Iinclude -Isrc -c $< -o $@

libhilmpc.a: $(OBJ)
	$(AR) rcs $@ $(OBJ)

libhilmpc.so: $(PIC)
	$(CC) -shared $(CFLAGS) $(LDFLAGS) -o $@ $(PIC) -lm

hilmpc_replay: programs/hilmpc_replay.c libhilmpc.a
	$(CC) $(WARN) $(CFLAGS) -Iinclude -Isrc $< libhilmpc.a $(LDFLAGS) -lm -o $@

hilmpc_bench: programs/hilmpc_bench.c libhilmpc.a
	$(CC) $(WARN) $(CFLAGS) -Iinclude -Isrc $< libhilmpc.a $(LDFLAGS) -lm -o $@

hilmpc_rig: programs/hilmpc_rig.c libhilmpc.a
	$(CC) $(WARN) $(CFLAGS) -Iinclude -Isrc $< libhilmpc.a $(LDFLAGS) -lm -o $@

clean:
	rm -f $(OBJ) $(PIC) libhilmpc.a libhilmpc.so hilmpc_replay hilmpc_bench hilmpc_rig

.PHONY: all clean
