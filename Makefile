# rbot: `make demo` runs the suite live, `make test` runs every test. Both set themselves up on first use.
SHELL := /bin/bash
VENV  ?= .venv
PY    := $(VENV)/bin/python
# Where a real Jazzy is installed, source it; tools/setup.sh then skips the ros-* wheels.
ROS_SETUP := $(wildcard /opt/ros/jazzy/setup.bash)
RUN := $(if $(ROS_SETUP),set +u; source $(ROS_SETUP); set -u;) PATH="$(CURDIR)/$(VENV)/bin:$$PATH"
PYTEST_ARGS ?=

.PHONY: setup test test-fast demo bench build clean

setup:
	@bash tools/setup.sh

build: setup

test: setup
	@$(RUN) $(PY) -m pytest tests $(PYTEST_ARGS)

# The unit tests only (no DDS processes, no peers that take long to import).
test-fast: setup
	@$(RUN) $(PY) -m pytest tests -m "not live" $(PYTEST_ARGS)

demo: setup
	@$(RUN) $(PY) tools/demo.py $(DEMO_ARGS)

bench: setup
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(RUN) $(PY) $$b || exit 1; done

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log ros2_ws.build.log
