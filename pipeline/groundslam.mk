# The stage chain over one session, as file targets (DESIGN.md, "Data flow").
#
#   make -f pipeline/groundslam.mk map SESSION=DIR WORK=DIR [CONFIG=FILE] [BIN=DIR]
#        [SET="section.key=value ..."]
#
# Each stage's done-marker is WORK/<stage>/qa.json, written last and
# atomically by the stage (and removed when it starts), so a failed or killed
# stage leaves nothing make takes for done. A stage depends on
#   - its config section, WORK/.config/<stage>.yaml: the effective config the
#     stage's own binary prints (CONFIG, then the SET items of its section),
#     regenerated on every run and rewritten only when its content changes, so
#     editing one section, or SET, reruns exactly the stages that read it;
#   - its binary;
#   - the done-markers of the stages it reads;
#   - the session's index file.
# Stages not built yet are skipped and named; the chain goes on with what
# exists. Before any stage runs, every section is printed (and validated) and
# the pre-flight check (groundslam-info --check) reads every scan's header.
# A failing step writes its exit code, its name and the file with its message
# (a stage's WORK/<stage>/error.txt) to WORK/.failed for scripts/show-results.
#
# For scripts/slurm-maps (ENGINE=slurm), which runs each stage as its own
# Slurm job through these same rules:
#   make -f pipeline/groundslam.mk graph ...      one line per stage that runs: "<stage>: <the stages it reads>"
#   make -f pipeline/groundslam.mk map PLAN=1 ... "groundslam: todo <stage>" for each stage
#     whose own rule is out of date, instead of running it (the config
#     sections are refreshed and the pre-flight runs as in a real run; the
#     stages after a todo one are todo too, which the caller adds: nothing is
#     run, so make cannot);
#     assemble-floors PLAN=1 likewise: "groundslam: todo assemble-map --floor K".
#   make -f pipeline/groundslam.mk WORK/<stage>/qa.json ...   one job's stage; the
#     pre-flight is the map goal's (the PLAN=1 run before submitting), not each job's.

SHELL := /bin/bash
.DELETE_ON_ERROR:
.SUFFIXES:

ifndef SESSION
$(error SESSION=DIR is required)
endif
ifndef WORK
$(error WORK=DIR is required)
endif

GS_ROOT := $(abspath $(dir $(lastword $(MAKEFILE_LIST)))/..)
GS_MK := $(abspath $(lastword $(MAKEFILE_LIST)))
BIN ?= $(GS_ROOT)/build/bin
SESSION := $(abspath $(SESSION))
WORK := $(abspath $(WORK))
THREADS ?=
LOG_LEVEL ?= info
# OpenMP threads sleep when idle instead of spinning: on a shared 2-core
# machine spinning workers slow the stages down several times.
export OMP_WAIT_POLICY ?= passive

# A KITTI-layout folder runs with config/kitti.yaml unless CONFIG is given.
ifeq ($(CONFIG),)
  ifneq ($(and $(wildcard $(SESSION)/times.txt),$(wildcard $(SESSION)/velodyne)),)
    CONFIG := $(GS_ROOT)/config/kitti.yaml
  else
    CONFIG := $(GS_ROOT)/config/default.yaml
  endif
endif
CONFIG := $(abspath $(CONFIG))

# SET="section.key=value ...": each item goes as --set to its section's stage.
SET ?=
SET_SECTIONS := $(sort $(foreach x,$(SET),$(firstword $(subst ., ,$(x)))))
SET_UNKNOWN := $(filter-out deskew odometry keyframe-export ground-fit associate optimize loop-close \
  calibrate assemble-map evaluate report,$(SET_SECTIONS))
ifneq ($(SET_UNKNOWN),)
  $(error SET: no stage named '$(SET_UNKNOWN)' (SET="section.key=value ...", section a stage of the chain))
endif
sets = $(foreach x,$(filter $(1).%,$(SET)),--set '$(x)')
SESSION_INDEX := $(firstword $(wildcard $(SESSION)/session.yaml $(SESSION)/times.txt))
ifeq ($(SESSION_INDEX),)
  $(error $(SESSION): not a session (no session.yaml, no times.txt))
endif

# The chain, in order, and what each stage reads (besides the session).
# calibrate (the LiDAR's beam elevations and range bias from the floors) always runs before
# assemble-map, which reads its calibration.json through io::ScanReader: with calibrate.enabled
# false (the default) it writes the identity without reading a scan, so toggling it reruns
# exactly calibrate and assemble-map.
#
# PASSES=2: a second pass of the whole chain on calibrated scans, in WORK/pass2, once
# calibrate has run: the same CONFIG and SET plus odometry.calibration_file =
# WORK/calibrate/calibration.json (keyframe-export's replay takes it from the odometry's
# config; pass 2's calibrate takes pass 1's calibration as it is (calibrate.take_file: re-estimated
# from pass 2's floors it came out worse), and its assemble-map applies it). The LiDAR-only odometry's floor spacing error is the sensor's
# (issue 16: on demo32-noimu the ramps' heights 3 % off, fixed by the calibration), which no
# ground constraint sees. With the identity calibration (calibrate disabled or refused) pass 2
# is skipped and WORK/pass2/SKIPPED.txt says so. Pass 2's products are the run's
# (maps, trajectories, report, verdict); pass 1's stay beside them for comparison.
PASSES ?= 1
ifeq ($(filter 1 2,$(PASSES)),)
  $(error PASSES=$(PASSES): 1 or 2)
endif
CHAIN := deskew odometry keyframe-export ground-fit associate optimize loop-close calibrate assemble-map
reads.deskew :=
reads.odometry := deskew
reads.keyframe-export := deskew odometry
reads.ground-fit := keyframe-export
reads.associate := deskew keyframe-export ground-fit
reads.optimize := keyframe-export associate
reads.loop-close := keyframe-export associate optimize
reads.calibrate := deskew odometry optimize loop-close
reads.assemble-map := deskew odometry optimize loop-close associate calibrate
reads.evaluate := deskew odometry optimize loop-close
reads.report := $(CHAIN) evaluate

# What a stage cannot run without (a subset of what it reads).
needs.deskew :=
needs.odometry :=
needs.keyframe-export := odometry
needs.ground-fit := keyframe-export
needs.associate := keyframe-export ground-fit
needs.optimize := odometry keyframe-export
needs.loop-close := keyframe-export optimize
needs.calibrate := optimize
needs.assemble-map := odometry
needs.evaluate :=
needs.report :=

built = $(wildcard $(BIN)/groundslam-$(1))
# A stage runs when it is built and every stage it needs runs (in chain order).
RUNNABLE :=
$(foreach s,$(CHAIN),$(if $(and $(call built,$(s)),$(if $(filter-out $(RUNNABLE),$(needs.$(s))),,ok)),\
  $(eval RUNNABLE += $(s))))
MISSING := $(foreach s,$(CHAIN) evaluate report,$(if $(call built,$(s)),,$(s)))
BLOCKED := $(filter-out $(RUNNABLE) $(MISSING),$(CHAIN))
HAS_GT := $(wildcard $(SESSION)/ground_truth.tum $(SESSION)/../../poses/$(notdir $(SESSION)).txt)
FINAL := $(RUNNABLE) $(if $(and $(HAS_GT),$(call built,evaluate)),evaluate) $(if $(call built,report),report)

done = $(WORK)/$(1)/qa.json
# A stage's command, or under PLAN=1 the line that says it would run.
run = $(if $(PLAN),echo "groundslam: todo $(1)",$(2))
COMMON = --session $(SESSION) --work $(WORK) --log-level $(LOG_LEVEL) $(if $(THREADS),--threads $(THREADS))

# A failed step: "<exit code><TAB><step><TAB><file with its message>" for
# the summary, and make stops.
failed = { rc=$$?; printf '%s\t%s\t%s\n' $$rc "$(1)" "$(2)" > $(WORK)/.failed; exit $$rc; }
# The record of the last failure goes when a run starts (not in the
# assemble-floors sub-make, which is part of the run).
ifeq ($(MAKECMDGOALS),map)
  $(shell rm -f $(WORK)/.failed)
endif
# Every stage waits for the pre-flight, once a run: the map goal's (not again
# in the assemble-floors sub-make, nor in each Slurm job's make of one stage).
PREFLIGHT := $(if $(filter map,$(or $(MAKECMDGOALS),map)),preflight)

.PHONY: map config-check preflight FORCE
PASS2 := $(if $(and $(filter 2,$(PASSES)),$(filter calibrate,$(FINAL)),$(filter odometry,$(FINAL))),pass2)
map: config-check preflight $(foreach s,$(FINAL),$(call done,$(s))) $(PASS2)
	@echo "groundslam: $(SESSION) -> $(WORK)"
	@$(if $(strip $(MISSING)),echo "groundslam: not built yet (skipped): $(MISSING)")
	@$(if $(strip $(BLOCKED)),echo "groundslam: skipped (a stage they need is not built): $(BLOCKED)")

# Every section first, so a config error stops the run before any stage.
config-check: $(foreach s,$(FINAL),$(WORK)/.config/$(s).yaml)

# Printed on every run (a few ms a stage): CONFIG or SET may have changed.
$(WORK)/.config/%.yaml: FORCE | $(WORK)/.config
	@$(BIN)/groundslam-$* --session $(SESSION) --work $(WORK) --config $(CONFIG) $(call sets,$*) --print-config \
	    > $@.tmp.$$$$ 2> $@.err \
	  && { cmp -s $@.tmp.$$$$ $@ && rm -f $@.tmp.$$$$ || mv -f $@.tmp.$$$$ $@; rm -f $@.err; } \
	  || { rc=$$?; rm -f $@.tmp.$$$$; cat $@.err >&2; (exit $$rc) || $(call failed,config of $*,$@.err); }

# Every scan's header and size, the stamps, the sensor files: a bad file
# stops the run here, before the odometry reads its way to it.
preflight: config-check
	@$(if $(call built,info),$(BIN)/groundslam-info --session $(SESSION) --check --log-level $(LOG_LEVEL) \
	    2> $(WORK)/.preflight.err || { rc=$$?; cat $(WORK)/.preflight.err >&2; \
	    (exit $$rc) || $(call failed,pre-flight,$(WORK)/.preflight.err); },\
	  echo "groundslam: pre-flight skipped (groundslam-info is not built)")

$(WORK)/.config:
	@mkdir -p $@

# One rule per stage: the done-markers of the built stages it reads.
define stage_rule
$(call done,$(1)): $(WORK)/.config/$(1).yaml $(BIN)/groundslam-$(1) $(SESSION_INDEX) \
    $(foreach r,$(reads.$(1)),$(if $(filter $(r),$(FINAL)),$(call done,$(r)))) \
    $(if $(filter odometry,$(1)),$(CALIBRATED_BY)) | $(PREFLIGHT)
	@$(call run,$(1),echo "groundslam: running $(1)" \
	  && $(BIN)/groundslam-$(1) $(COMMON) --config $(WORK)/.config/$(1).yaml || $$(call failed,$(1),$(WORK)/$(1)/error.txt))
endef
$(foreach s,$(filter-out assemble-map,$(FINAL)),$(eval $(call stage_rule,$(s))))

# assemble-map: one run for the site and every floor whose floor_K.qa.json is
# out of date, in one pass over the scans (--floors K,...: floor_K.* and
# floor_K.qa.json, then map.* and qa.json merging the floors'). The floor ids
# are in WORK/associate/floors.json, known only once associate has run, so a
# sub-make (PLAN=1) lists the floors to assemble. Each floor has its own rule
# too (--floor K, one run each: Slurm's floor array, or one floor's map):
# the site run then finds them up to date and assembles the site alone.
comma := ,
ifneq ($(filter assemble-map,$(FINAL)),)
floor_ids = $(shell grep -o '"id": *[0-9]*' $(WORK)/associate/floors.json 2>/dev/null | grep -o '[0-9]*$$')
assemble_prereqs = $(WORK)/.config/assemble-map.yaml $(BIN)/groundslam-assemble-map $(SESSION_INDEX) \
    $(foreach r,$(reads.assemble-map),$(if $(filter $(r),$(FINAL)),$(call done,$(r))))
$(call done,assemble-map): $(assemble_prereqs) | $(PREFLIGHT)
	@$(call run,assemble-map,set -o pipefail; \
	  floors=$$($(MAKE) --no-print-directory -s -f $(GS_MK) assemble-floors PLAN=1 \
	    | sed -n 's/^groundslam: todo assemble-map --floor \([0-9]*\)$$/\1/p' | paste -sd$(comma) -) \
	  && echo "groundslam: running assemble-map (site$${floors:+$(comma) floors $$floors})" \
	  && $(BIN)/groundslam-assemble-map $(COMMON) --config $(WORK)/.config/assemble-map.yaml $${floors:+--floors $$floors} \
	  || $(call failed,assemble-map,$(WORK)/assemble-map/error.txt))

.PHONY: assemble-floors
assemble-floors: $(foreach k,$(floor_ids),$(WORK)/assemble-map/floor_$(k).qa.json)
$(WORK)/assemble-map/floor_%.qa.json: $(assemble_prereqs)
	@$(call run,assemble-map --floor $*,echo "groundslam: running assemble-map --floor $*" \
	  && $(BIN)/groundslam-assemble-map $(COMMON) --config $(WORK)/.config/assemble-map.yaml --floor $* \
	  || $(call failed,assemble-map --floor $*,$(WORK)/assemble-map/floor_$*.error.txt))
endif

# Pass 2 (PASSES=2): a sub-make over WORK/pass2 (itself incremental), whose odometry
# also depends on pass 1's calibrate (CALIBRATED_BY). Its failure is the run's, in WORK/.failed.
P2 := $(WORK)/pass2
P2_SET := $(SET) odometry.calibration_file=$(WORK)/calibrate/calibration.json calibrate.take_file=$(WORK)/calibrate/calibration.json
.PHONY: pass2
pass2: $(call done,calibrate)
	@mkdir -p $(P2); \
	if grep -q '"identity": *true' $(WORK)/calibrate/calibration.json; then \
	  echo "pass 2 skipped: $(WORK)/calibrate/calibration.json is the identity (calibrate disabled or refused, see its qa.json)" \
	    | tee $(P2)/SKIPPED.txt; \
	else rm -f $(P2)/SKIPPED.txt; echo "groundslam: pass 2 on calibrated scans -> $(P2)"; \
	  $(if $(PLAN),echo "groundslam: todo pass2",$(MAKE) --no-print-directory -f $(GS_MK) map SESSION=$(SESSION) WORK=$(P2) \
	    CONFIG=$(CONFIG) SET="$(P2_SET)" BIN=$(BIN) LOG_LEVEL=$(LOG_LEVEL) $(if $(THREADS),THREADS=$(THREADS)) \
	    PASSES=1 CALIBRATED_BY=$(call done,calibrate) \
	  || { rc=$$?; if [ -s $(P2)/.failed ]; then IFS=$$'\t' read -r rc step file < $(P2)/.failed; \
	       printf '%s\t%s\t%s\n' $$rc "pass 2: $$step" "$$file" > $(WORK)/.failed; \
	       else printf '%s\t%s\t%s\n' $$rc "pass 2" "" > $(WORK)/.failed; fi; exit $$rc; }); fi

.PHONY: graph
graph:
	@$(foreach s,$(FINAL),echo "$(s): $(filter $(reads.$(s)),$(FINAL))";)
