# The batch form: every session under SESSIONS mapped into OUT/<session>/.
#
#   make -f pipeline/maps.mk SESSIONS=DIR OUT=DIR [CONFIG=FILE] [BIN=DIR] [PASSES=2]
#
# PASSES=2: each session's chain with its second pass on calibrated scans
# (groundslam.mk; CONFIG must turn calibrate on, or every pass 2 is skipped).
#
# A session is a folder holding session.yaml (native) or times.txt (KITTI
# sequence), at any depth. Each is an independent target, so `make -j` maps
# sessions in parallel and `make -k` carries on past one that fails. Each
# session's log goes to OUT/<session>/make.log and its exit code to
# OUT/<session>/.exit; the top-level Makefile prints the summary.

SHELL := /bin/bash
GS_ROOT := $(abspath $(dir $(lastword $(MAKEFILE_LIST)))/..)
SESSIONS := $(abspath $(SESSIONS))
OUT := $(abspath $(OUT))

FOUND := $(sort $(patsubst %/,%,$(dir $(shell find -L $(SESSIONS) \( -name session.yaml -o -name times.txt \) -not -path '*/.*' 2>/dev/null))))
# OUT/<name>: the session's path below SESSIONS, '/' turned into '_'.
name = $(subst /,_,$(patsubst $(SESSIONS)/%,%,$(1)))

.PHONY: all $(foreach s,$(FOUND),session-$(call name,$(s)))
all: $(foreach s,$(FOUND),session-$(call name,$(s)))

define session_rule
session-$(call name,$(1)):
	@mkdir -p $(OUT)/$(call name,$(1))
	@rm -f $(OUT)/$(call name,$(1))/.exit
	@echo "groundslam: mapping $(1)"
	+@start=$$$$(date +%s); \
	  $(MAKE) --no-print-directory -f $(GS_ROOT)/pipeline/groundslam.mk map SESSION=$(1) \
	    WORK=$(OUT)/$(call name,$(1)) $(if $(CONFIG),CONFIG=$(CONFIG)) $(if $(BIN),BIN=$(BIN)) \
	    $(if $(PASSES),PASSES=$(PASSES)) \
	    > $(OUT)/$(call name,$(1))/make.log 2>&1; rc=$$$$?; \
	  echo "$$$$rc $$$$(( $$$$(date +%s) - start ))" > $(OUT)/$(call name,$(1))/.exit; exit $$$$rc
endef
$(foreach s,$(FOUND),$(eval $(call session_rule,$(s))))

.PHONY: list
list:
	@for s in $(FOUND); do echo "$$s"; done
