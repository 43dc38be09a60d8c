# The two commands of README: `make demo` and `make test`. Both build .venv from a fresh clone.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml setup.py $(wildcard src/*/setup.py) deps/install_ros.sh deps/ros-jazzy.txt $(wildcard deps/tf2_msgs/*)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	deps/install_ros.sh $(VENV)
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/vs demo

# Tests run on TEST_WORKERS processes (pytest-xdist), one per core: a graph test is a chain of nodes in
# lockstep, which keeps about one core busy, so two share this 2-core machine without starving. A module
# whose tests share a module-scoped fixture stays on one worker (tests/conftest.py); TEST_WORKERS=0 runs
# the suite in this process alone.
TEST_WORKERS ?= $(shell nproc 2>/dev/null || echo 1)

test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --durations=40

bench: $(STAMP)
	$(BIN)/vs bench

clean:
	rm -rf $(VENV) out
