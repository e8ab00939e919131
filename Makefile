# Two commands on a fresh machine: `make demo` (the main job) and `make test`. Both bootstrap .venv.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.bootstrap-stamp
# A per-run DDS domain (1..101) so parallel runs on one machine never talk to each other; loopback only.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( ($$$$ % 90) + 5 )))
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: all bootstrap test demo bench soak clean help

help:
	@echo "make demo   - simulate a field, train, run the five nodes over DDS, write demo_out/report.md"
	@echo "make test   - run the test suite (bootstraps .venv on first use)"
	@echo "make bench  - run the benchmarks (ratios against baselines measured in the same run)"
	@echo "make soak   - a long day over DDS: clock jumps, shutdown, fuzz, overload, 10-min soak (~25 min)"

bootstrap: $(STAMP)

# Re-install only when the requirements or the package metadata changed.
$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps -e .
	@$(PY) -c "import open3d" 2>/dev/null || { \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "open3d needs Debian's libusb-1.0-0: installing it"; \
	    (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null; \
	  else \
	    echo "open3d cannot import: libusb-1.0-0 is missing. Run: sudo apt-get install -y libusb-1.0-0" >&2; exit 1; \
	  fi; \
	  $(PY) -c "import open3d"; }
	@touch $(STAMP)

test: bootstrap
	@echo "ROS_DOMAIN_ID=$$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=$$ROS_AUTOMATIC_DISCOVERY_RANGE"
	$(PY) -m pytest -q -p no:cacheprovider test

demo: bootstrap
	$(VENV)/bin/weedseg_ros demo --out demo_out

bench: bootstrap
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# The long-day checks at full size (tools/longday/; the tests run them smaller): figures printed, exit 1 on a miss.
soak: bootstrap
	$(PY) -m weedseg_ros.tools.longday all --out longday_out

clean:
	rm -rf build install log demo_out longday_out .pytest_cache *.egg-info
