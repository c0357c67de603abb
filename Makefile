# groundslam: the two set-up commands (make demo, make test) and the runs.
# See README.md.

SHELL := /bin/bash
BUILD ?= build
BUILD_TYPE ?= Release
JOBS ?= $(shell nproc)
BIN := $(abspath $(BUILD))/bin
ROOT := $(abspath .)
DEMO ?= $(ROOT)/demo

# Sub-makes do not announce their directories (make map prints the stages'
# own lines and its summary only).
MAKEFLAGS += --no-print-directory

# $(groundslam-exit CODE): make exits with CODE (pipeline/make_exit.cpp);
# absent until the first build, when a failed `make map` exits 2.
MAKE_EXIT_PLUGIN := $(wildcard $(abspath $(BUILD))/lib/groundslam_make_exit.so)
ifneq ($(MAKE_EXIT_PLUGIN),)
  load $(MAKE_EXIT_PLUGIN)
endif

.PHONY: all help deps build test demo demo-chain map map-only map-chain maps maps-only maps-chain bench ablation matrix matrix-layers clean

all: build

help:
	@echo "groundslam (README.md). Targets:"
	@echo "  make deps        install the Debian 12 packages (scripts/install-deps)"
	@echo "  make build       configure and build into BUILD (default build/)"
	@echo "  make test        build, then every test (ctest); the last lines name the skipped tests"
	@echo "  make demo        simulate a garage session into DEMO (default demo/) and map it"
	@echo "  make map         map one session: SESSION=DIR WORK=DIR [CONFIG=FILE] [SET=...]; exit: the failing stage's code, 4 when the verdict fails"
	@echo "  make map-only    make map without the build step"
	@echo "  make maps        map every session under SESSIONS=DIR into OUT=DIR (ENGINE=local: -j parallel, -k past failures)"
	@echo "  make maps-only   make maps without the build step"
	@echo "  make bench       speed and memory: the odometry's variants, the whole chain per stage, threads under load (bench/)"
	@echo "  make ablation    the paper's four variants on SESSION into WORK (WORK/ablation.md)"
	@echo "  make matrix      the scenario matrix: simulated cases through the chain and evaluate (bench/matrix.md, .json)"
	@echo "  make matrix-layers   after make matrix: each ground-stage layer off alone on every case (bench/matrix-layers.md; LAYERS_LOOP=1: Ground-SLAM)"
	@echo "  make map ... SET=calibrate.enabled=true   with the LiDAR calibrated from the floors (groundslam-calibrate, before assemble-map)"
	@echo "  make map ... SET=calibrate.enabled=true PASSES=2   and the whole chain run again on the calibrated scans, in WORK/pass2"
	@echo "  make fuzz        the readers under libFuzzer + ASan + UBSan (clang, build-san/): FUZZ_SECONDS=N each, FUZZ_TARGETS=\"pcd ros2\""
	@echo "  make sanitize    tests under ASan + UBSan (build-san/): a CI-sized subset; SANITIZE_TESTS=all every test binary"
	@echo "  make clean       remove BUILD"
	@echo "  make help        this list"
	@echo "Variables:"
	@echo "  SESSION=DIR      a native session folder (session.yaml) or a KITTI sequence (times.txt)"
	@echo "  WORK=DIR         the work dir: one folder per stage, WORK/report/index.html"
	@echo "  CONFIG=FILE      YAML config, one section per stage (default: config/default.yaml, config/kitti.yaml for KITTI)"
	@echo "  SET=\"s.k=v ...\"  override config keys (section = stage); reruns exactly the stages concerned"
	@echo "  SESSIONS=DIR     make maps: the folder searched for sessions (session.yaml or times.txt, any depth)"
	@echo "  OUT=DIR          make maps: one work dir per session, OUT/<session>/"
	@echo "  ENGINE=E         make maps: local (default) | slurm, one Slurm job per stage (scripts/slurm-maps, GS_SLURM_* in README.md)"
	@echo "  BUILD=DIR        build folder (default build)"
	@echo "  BUILD_TYPE=T     CMAKE_BUILD_TYPE of a new build folder (default Release)"
	@echo "  JOBS=N           build and test jobs (default: the cores, nproc)"
	@echo "  THREADS=N        threads per stage (default: all cores)"
	@echo "  PASSES=N         make map, make maps (ENGINE=local): 1 (default), or 2: a second pass of the chain on calibrated scans (WORK/pass2: the run's products)"
	@echo "  LOG_LEVEL=L      the stages' log level: debug | info | warn | error | quiet (default info)"
	@echo "  DEMO=DIR         make demo's folder (default demo/)"
	@echo "  BENCH_PRESET=P   make bench's simulated preset (default garage); BENCH_SESSION=DIR a recorded one instead"
	@echo "  BENCH=\"odometry chain threads\"  make bench's parts (default all three); BENCH_JOBS=N make -jN for the chain's floors"
	@echo "  MATRIX_CASES=L   make matrix: the cases to run (default every case); MATRIX_OUT=DIR (default bench/); MATRIX_SET=\"s.k=v ...\" on every case; MATRIX_PASSES=2 make map PASSES=2"

deps:
	@scripts/install-deps

$(BUILD)/CMakeCache.txt: | deps
	cmake -S . -B $(BUILD) -DCMAKE_BUILD_TYPE=$(BUILD_TYPE)

build: deps $(BUILD)/CMakeCache.txt
	cmake --build $(BUILD) -j$(JOBS)

# The last lines name the tests that skipped (each says why under
# ctest -V): the real-data ones need ../shared/data beside the project.
test: build
	@cd $(BUILD) && { ctest --output-on-failure -j$(JOBS) --timeout 1200 2>&1 | tee make-test.log; \
	  rc=$${PIPESTATUS[0]}; skipped=$$(grep -c '(Skipped)' make-test.log); \
	  if [ "$$skipped" -gt 0 ]; then echo; echo "make test: $$skipped test(s) skipped, not passed:"; \
	    grep '(Skipped)' make-test.log | sed 's/^[[:space:]]*/  /'; \
	    [ -d $(ROOT)/../shared/data ] || echo "  (../shared/data is absent: the real-data tests skip; README.md, Status, says which claims rest on them)"; fi; \
	  exit $$rc; }

# The main job on the embedded default: a simulated multi-floor garage
# through every stage that exists.
demo: demo-chain
	@$(if $(DEMO_EXIT:0=),$(groundslam-exit $(DEMO_EXIT))exit $(DEMO_EXIT))
DEMO_EXIT = $(firstword $(file <$(abspath $(DEMO))/work/.exit))
demo-chain: build
	@mkdir -p $(DEMO)/work; if [ ! -f $(DEMO)/session/session.yaml ]; then \
	  $(BIN)/groundslam-simulate --preset garage-demo --seed 1 --out $(DEMO)/session || \
	  { echo $$? > $(DEMO)/work/.exit; exit 0; }; fi; \
	  $(MAKE) --no-print-directory map-chain SESSION=$(DEMO)/session WORK=$(DEMO)/work

# make map: the chain (pipeline/groundslam.mk), the summary
# (scripts/show-results), then make exits with the failing step's code,
# recorded by the chain in WORK/.failed (make's own exit would be 2), or 4
# when every stage ran but the report's verdict says not to trust the map.
map: map-only
map-only: map-chain
	@$(if $(MAP_EXIT:0=),$(groundslam-exit $(MAP_EXIT))exit $(MAP_EXIT))
MAP_EXIT = $(firstword $(file <$(abspath $(WORK))/.exit))
ifneq ($(filter map map-only map-chain,$(MAKECMDGOALS)),)
  ifeq ($(and $(SESSION),$(WORK)),)
    $(error usage: make map SESSION=DIR WORK=DIR [CONFIG=FILE] [SET="section.key=value ..."])
  endif
endif
map-chain: $(if $(filter map,$(MAKECMDGOALS)),build)
	@mkdir -p "$(WORK)"; rm -f "$(WORK)/.exit"; rc=0; \
	  $(MAKE) --no-print-directory -f pipeline/groundslam.mk map SESSION="$(SESSION)" WORK="$(WORK)" \
	    $(if $(CONFIG),CONFIG="$(CONFIG)") $(if $(SET),SET="$(SET)") $(if $(PASSES),PASSES="$(PASSES)") BIN="$(BIN)" || rc=$$?; \
	  [ $$rc -ne 0 -a -s "$(WORK)/.failed" ] && read -r rc _ < "$(WORK)/.failed"; \
	  final="$(WORK)"; [ "$(PASSES)" = 2 -a -f "$(WORK)/pass2/report/verdict.txt" ] && final="$(WORK)/pass2"; \
	  [ $$rc -eq 0 ] && grep -q "^verdict: not trusted" "$$final/report/verdict.txt" 2>/dev/null && rc=4; \
	  scripts/show-results "$(WORK)" "$(SESSION)" "$(BIN)"; echo $$rc > "$(WORK)/.exit"

maps: maps-only

# ENGINE=local: the sessions as make targets on this machine (-j, -k);
# ENGINE=slurm: every stage of every session a Slurm job (scripts/slurm-maps).
# make exits with the code of the first session (in name order) that failed,
# its failing step's own (OUT/<session>/.failed), recorded in OUT/.exit.
ENGINE ?= local
# maps-only: without the build step (the tests run it while the build is in use).
maps-only: maps-chain
	@$(if $(MAPS_EXIT:0=),$(groundslam-exit $(MAPS_EXIT))exit $(MAPS_EXIT))
MAPS_EXIT = $(firstword $(file <$(abspath $(OUT))/.exit))
maps-chain: $(if $(filter maps,$(MAKECMDGOALS)),build)
	@test -n "$(SESSIONS)" -a -n "$(OUT)" -a \( "$(ENGINE)" = local -o "$(ENGINE)" = slurm \) || \
	  { echo "usage: make maps SESSIONS=DIR OUT=DIR [CONFIG=FILE] [ENGINE=local|slurm] [PASSES=2]"; exit 2; }
	@test "$(ENGINE)" = local -o "$(or $(PASSES),1)" = 1 || \
	  { echo "make maps: PASSES=2 runs with ENGINE=local only (the Slurm jobs run one pass)"; exit 2; }
	@mkdir -p "$(OUT)"; rm -f "$(OUT)/.exit"; rc=0; \
	  $(if $(filter slurm,$(ENGINE)),scripts/slurm-maps "$(SESSIONS)" "$(OUT)" "$(CONFIG)" "$(BIN)",\
	  $(MAKE) --no-print-directory -f pipeline/maps.mk SESSIONS="$(SESSIONS)" OUT="$(OUT)" \
	  $(if $(CONFIG),CONFIG="$(CONFIG)") $(if $(PASSES),PASSES="$(PASSES)") BIN="$(BIN)") || rc=$$?; \
	  scripts/maps-summary "$(SESSIONS)" "$(OUT)"; \
	  if [ $$rc -ne 0 ]; then for f in "$(OUT)"/*/.failed; do \
	    if [ -s "$$f" ]; then read -r rc _ < "$$f"; break; fi; done; fi; echo $$rc > "$(OUT)/.exit"

# Benchmarks (speed and memory are measured here, never in timed tests).
# BENCH_PRESET=garage-small for a quick run.
BENCH_PRESET ?= garage
# Three parts, each alone with BENCH=odometry|chain|threads: the odometry's
# variants (bench/odometry.json), the whole chain stage by stage
# (bench/chain.json, .md; BENCH_JOBS=2 for make -j2 over floors) and the
# odometry under a competing load at every thread count (bench/threads.json, .md).
BENCH ?= odometry chain threads
BENCH_JOBS ?= 1
bench: build
	$(if $(filter odometry,$(BENCH)),scripts/bench-odometry $(BIN) $(abspath $(BUILD))/bench-cache $(ROOT)/bench/odometry.json $(BENCH_PRESET))
	$(if $(filter chain,$(BENCH)),BENCH_JOBS=$(BENCH_JOBS) scripts/bench-chain $(BIN) $(abspath $(BUILD))/bench-cache $(ROOT)/bench $(BENCH_PRESET))
	$(if $(filter threads,$(BENCH)),scripts/bench-threads $(BIN) $(abspath $(BUILD))/bench-cache $(ROOT)/bench/threads.json $(BENCH_PRESET))

# Each ground-stage layer beyond the paper off alone on the matrix's cases
# (after make matrix; bench/matrix-layers.md; LAYERS_LOOP=1: Ground-SLAM).
matrix-layers: build
	@scripts/matrix-layers $(BIN) $(abspath $(BUILD))/matrix-cache $(ROOT)/bench $(MATRIX_CASES)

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

# The readers under libFuzzer with ASan + UBSan (clang; scripts/install-deps
# --fuzz): every target FUZZ_SECONDS, the corpus and crashes in
# $(SAN_BUILD)/fuzz-corpus and fuzz-crashes. FUZZ_TARGETS: a subset.
# `make sanitize`: the readers', writers' and solver's tests under ASan + UBSan;
# SANITIZE_TESTS=all every test binary (tests/fuzz/README.md).
SAN_BUILD ?= build-san
SANITIZE_TESTS ?=
FUZZ_SECONDS ?= 120
FUZZ_TARGETS ?=
.PHONY: fuzz sanitize
fuzz:
	@scripts/install-deps --fuzz
	@JOBS=$(JOBS) scripts/sanitizers fuzz $(SAN_BUILD) $(FUZZ_SECONDS) $(FUZZ_TARGETS)
sanitize:
	@scripts/install-deps --fuzz
	@JOBS=$(JOBS) SANITIZE_TESTS="$(SANITIZE_TESTS)" scripts/sanitizers test $(SAN_BUILD)
