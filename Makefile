# dc-control: two commands, `make demo` and `make test`. Both set themselves up on first use:
# a virtual environment in .venv (pinned, hashed requirements) and the colcon workspace built
# into ros_ws/install. A second run reuses both.
SHELL := /bin/bash
.SHELLFLAGS := -e -o pipefail -c
PYTHON ?= python3
VENV := .venv
VENV_STAMP := $(VENV)/.requirements-installed
BUILD_STAMP := ros_ws/install/.built
SOURCES := $(shell find ros_ws/src -type f -not -path '*/__pycache__/*' -not -path '*/.pytest_cache/*' \
    -not -path '*.egg-info/*' -not -name '*.pyc')
# DDS discovery never leaves this machine unless the caller explicitly asks for a wider range.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
# Each run gets a ROS domain of its own (the tests and the demo pick theirs per process).
ACTIVATE := source $(VENV)/bin/activate && source ros_ws/install/setup.bash

.PHONY: demo test check soak build venv lock clean

demo: $(BUILD_STAMP)
	$(ACTIVATE) && python tools/run_demo.py $(DEMO_ARGS)

# Both suites on every core: pytest-xdist workers, a file's tests in one worker (its loops and
# fixtures are shared by its tests). One worker more than cores measured no faster (11 min 22 s
# against 11 min 14 s for a fresh-clone .ci/run). TEST_WORKERS=0 runs them in this process.
TEST_WORKERS ?= $(shell nproc)
XDIST := $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadfile)
# colcon tests a package after its dependencies. Starting dc_designer's at once beside the
# others (COLCON_FEATURE_FLAGS=drop_test_deps) took 4 min 10 s against 3 min 36 s (one run
# each, which also differed in pip's --no-compile), so it is not used.
PACKAGE_TESTS := cd ros_ws && colcon test --return-code-on-test-failure \
    --event-handlers console_cohesion+ --pytest-args -q -p no:cacheprovider $(XDIST)

test: $(BUILD_STAMP)
	$(ACTIVATE) && $(PACKAGE_TESTS) || { colcon test-result --verbose; exit 1; }
	$(ACTIVATE) && cd ros_ws && colcon test-result --verbose
	$(ACTIVATE) && python -m pytest -q -p no:cacheprovider $(XDIST) \
	    --junitxml=ros_ws/build/system_tests.xml tests $(PYTEST_ARGS)

# The fast part: the four packages' own tests (pure modules, nodes in one process), no system
# tests.
check: $(BUILD_STAMP)
	$(ACTIVATE) && $(PACKAGE_TESTS) || { colcon test-result --verbose; exit 1; }
	$(ACTIVATE) && cd ros_ws && colcon test-result --verbose

# On demand, not part of make test: lockstep at full speed for 2 minutes, a redesign every
# 10 s; prints resident memory over time, pairs lost and exceptions (out/soak.json).
soak: $(BUILD_STAMP)
	$(ACTIVATE) && ros_ws/install/dc_designer/lib/dc_designer/soak $(SOAK_ARGS)

# Byte-compiled at install (pip's default, and compileall for the workspace): with
# PYTHONDONTWRITEBYTECODE set, as on this project's machines, Python never caches what it
# compiles, and every node and test process would compile cvxpy, SciPy and rclpy from source
# (1.6 s against 0.65 s of CPU for `import cvxpy, scipy, rclpy` here).
venv: $(VENV_STAMP)

$(VENV_STAMP): requirements.txt
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --require-hashes --no-deps -r requirements.txt
	touch $@

build: $(BUILD_STAMP)

$(BUILD_STAMP): $(VENV_STAMP) $(SOURCES)
	source $(VENV)/bin/activate && cd ros_ws && colcon build --event-handlers console_cohesion- \
	    summary+
	$(VENV)/bin/python -m compileall -q ros_ws/install
	touch $@

# Re-pin requirements.txt from requirements.in (needs pip-tools; not part of the normal flow).
lock:
	$(VENV)/bin/python -m pip install --quiet pip-tools
	$(VENV)/bin/pip-compile --allow-unsafe --generate-hashes --output-file=requirements.txt \
	    requirements.in
	sed -i '/^--extra-index-url/d;/^--find-links/d' requirements.txt

clean:
	rm -rf ros_ws/build ros_ws/install ros_ws/log
