# Build the RK4 example against one generated model:
#   make                          # MODEL=piston_dissipative
#   make MODEL=wagon_isolated     # any folder of $(GENERATED)
#   make run MODEL=wagon_isolated ARGS="0.01 500 50 m=2"
#   make GENERATED=/path/to/out   # models written by `socs compile SPEC -o /path/to/out`
MODEL ?= piston_dissipative
GENERATED ?= ../../generated
BUILD ?= build
CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2
LDLIBS ?= -lm
ARGS ?=

MODEL_DIR = $(GENERATED)/$(MODEL)
EXE = $(BUILD)/rk4_$(MODEL)

.PHONY: all run clean

all: $(EXE)

$(EXE): rk4.c $(MODEL_DIR)/$(MODEL).c $(MODEL_DIR)/$(MODEL).h
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -DMODEL=$(MODEL) -I$(MODEL_DIR) -o $@ rk4.c $(MODEL_DIR)/$(MODEL).c $(LDLIBS)

run: $(EXE)
	$(EXE) $(ARGS)

clean:
	rm -rf $(BUILD)
