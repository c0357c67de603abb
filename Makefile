# groundslam: the two set-up commands (make demo, make test) and the runs.
# See README.md.

SHELL := /bin/bash
BUILD ?= build
BUILD_TYPE ?= Release
JOBS ?= $(shell nproc)
BIN := $(abspath $(BUILD))/bin
ROOT := $(abspath .)
DEMO ?= $(ROOT)/demo

.PHONY: all deps build test demo map maps maps-only bench ablation matrix clean

all: build

deps:
	@scripts/install-deps

$(BUILD)/CMakeCache.txt: | deps
	cmake -S . -B $(BUILD) -DCMAKE_BUILD_TYPE=$(BUILD_TYPE)

build: deps $(BUILD)/CMakeCache.txt
	cmake --build $(BUILD) -j$(JOBS)

test: build
	cd $(BUILD) && ctest --output-on-failure -j$(JOBS) --timeout 1200

# The main job on the embedded default: a simulated multi-floor garage
# through every stage that exists.
demo: build
	@if [ ! -f $(DEMO)/session/session.yaml ]; then \
	  $(BIN)/groundslam-simulate --preset garage-demo --seed 1 --out $(DEMO)/session || exit $$?; fi
	@$(MAKE) --no-print-directory map SESSION=$(DEMO)/session WORK=$(DEMO)/work
	@scripts/show-results $(DEMO)/work

map: build
	@$(MAKE) --no-print-directory -f pipeline/groundslam.mk map SESSION="$(SESSION)" WORK="$(WORK)" \
	  $(if $(CONFIG),CONFIG="$(CONFIG)") BIN="$(BIN)"

maps: build
	@$(MAKE) --no-print-directory maps-only SESSIONS="$(SESSIONS)" OUT="$(OUT)" $(if $(CONFIG),CONFIG="$(CONFIG)") ENGINE="$(ENGINE)"

# ENGINE=local: the sessions as make targets on this machine (-j, -k);
# ENGINE=slurm: every stage of every session a Slurm job (scripts/slurm-maps).
ENGINE ?= local
# maps without the build step (the tests run it while the build is in use).
maps-only:
	@test -n "$(SESSIONS)" -a -n "$(OUT)" -a \( "$(ENGINE)" = local -o "$(ENGINE)" = slurm \) || \
	  { echo "usage: make maps SESSIONS=DIR OUT=DIR [CONFIG=FILE] [ENGINE=local|slurm]"; exit 2; }
	@rc=0; $(if $(filter slurm,$(ENGINE)),scripts/slurm-maps "$(SESSIONS)" "$(OUT)" "$(CONFIG)" "$(BIN)",\
	  $(MAKE) --no-print-directory -f pipeline/maps.mk SESSIONS="$(SESSIONS)" OUT="$(OUT)" \
	  $(if $(CONFIG),CONFIG="$(CONFIG)") BIN="$(BIN)") || rc=$$?; \
	  scripts/maps-summary "$(SESSIONS)" "$(OUT)"; exit $$rc

# Benchmarks (speed and memory are measured here, never in timed tests).
# BENCH_PRESET=garage-small for a quick run.
BENCH_PRESET ?= garage
bench: build
	scripts/bench-odometry $(BIN) $(abspath $(BUILD))/bench-cache $(ROOT)/bench/odometry.json $(BENCH_PRESET)

# The paper's four variants on one session (WORK/ablation.md, Tables I–IV).
ablation: build
	@test -n "$(SESSION)" -a -n "$(WORK)" || { echo "usage: make ablation SESSION=DIR WORK=DIR [CONFIG=FILE]"; exit 2; }
	@scripts/ablation "$(SESSION)" "$(WORK)" "$(CONFIG)" "$(BIN)"

# The scenario matrix (scripts/matrix): MATRIX_CASES="a b" for a subset,
# MATRIX_OUT=DIR for matrix.md/json (default bench/), MATRIX_SET="k=v …" for
# a variant over every case. Sessions are cached under $(BUILD)/matrix-cache.
matrix: build
	@scripts/matrix $(BIN) $(abspath $(BUILD))/matrix-cache

clean:
	rm -rf $(BUILD)
