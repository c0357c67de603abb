# groundslam: the two set-up commands (make demo, make test) and the runs.
# See README.md.

SHELL := /bin/bash
BUILD ?= build
BUILD_TYPE ?= Release
JOBS ?= $(shell nproc)
BIN := $(abspath $(BUILD))/bin
ROOT := $(abspath .)
DEMO ?= $(ROOT)/demo

.PHONY: all deps build test demo map maps maps-only bench ablation clean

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
	@$(MAKE) --no-print-directory maps-only SESSIONS="$(SESSIONS)" OUT="$(OUT)" $(if $(CONFIG),CONFIG="$(CONFIG)")

# maps without the build step (the tests run it while the build is in use).
maps-only:
	@test -n "$(SESSIONS)" -a -n "$(OUT)" || { echo "usage: make maps SESSIONS=DIR OUT=DIR [CONFIG=FILE]"; exit 2; }
	@rc=0; $(MAKE) --no-print-directory -f pipeline/maps.mk SESSIONS="$(SESSIONS)" OUT="$(OUT)" \
	  $(if $(CONFIG),CONFIG="$(CONFIG)") BIN="$(BIN)" || rc=$$?; \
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

clean:
	rm -rf $(BUILD)

# The readers under libFuzzer with ASan + UBSan (clang; scripts/install-deps
# --fuzz): every target FUZZ_SECONDS, the corpus and crashes in
# $(SAN_BUILD)/fuzz-corpus and fuzz-crashes. FUZZ_TARGETS: a subset.
# `make sanitize`: the readers', writers' and solver's tests under ASan + UBSan.
SAN_BUILD ?= build-san
FUZZ_SECONDS ?= 120
FUZZ_TARGETS ?=
.PHONY: fuzz sanitize
fuzz:
	@scripts/install-deps --fuzz
	@JOBS=$(JOBS) scripts/sanitizers fuzz $(SAN_BUILD) $(FUZZ_SECONDS) $(FUZZ_TARGETS)
sanitize:
	@scripts/install-deps --fuzz
	@JOBS=$(JOBS) scripts/sanitizers test $(SAN_BUILD)
