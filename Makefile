# Two commands on a fresh machine: `make test` and `make demo`. Both create .venv, install the
# pinned dependencies and the package, then run. Re-running is fast: the venv is rebuilt only
# when a requirements file or setup.py changes.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CONFIG ?= config/itandroids_ss.yaml

# rclpy needs a writable log folder (HOME may be unset in CI); DDS stays on this machine.
export ROS_LOG_DIR ?= $(CURDIR)/.ros_log
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export RMW_IMPLEMENTATION ?= rmw_fastrtps_cpp

.PHONY: all venv test test-all demo lint bench soak clean

all: test

$(STAMP): requirements.txt requirements-dev.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip==25.1.1
	$(BIN)/python -m pip install --quiet -r requirements-dev.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation --use-pep517 -e .
	touch $@

venv: $(STAMP)

test: $(STAMP)
	mkdir -p $(ROS_LOG_DIR)
	$(BIN)/python -m pytest test -m "not slow"

# Everything, the slow suites too (DDS fuzzing, two hosts in network namespaces);
# PYTEST_MARK=slow runs only those (CI, after make test).
test-all: $(STAMP)
	mkdir -p $(ROS_LOG_DIR)
	$(BIN)/python -m pytest test $(if $(PYTEST_MARK),-m "$(PYTEST_MARK)")

demo: $(STAMP)
	mkdir -p $(ROS_LOG_DIR)
	$(BIN)/ssl_omni run --config $(CONFIG) --scenario step --plot demo_run.png

bench: $(STAMP)
	mkdir -p $(ROS_LOG_DIR)
	$(BIN)/python -m bench.run

# Both nodes in closed loop on a random scenario; memory, rate and latency per minute.
SOAK_MINUTES ?= 10
soak: $(STAMP)
	mkdir -p $(ROS_LOG_DIR)
	$(BIN)/python -m bench.soak --minutes $(SOAK_MINUTES)

lint: $(STAMP)
	$(BIN)/python -m pytest test/test_lint.py

clean:
	rm -rf $(VENV) build install log .ros_log .pytest_cache
