# The two commands a new user needs: `make demo` and `make test`. Each sets itself up.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYTHONUNBUFFERED := 1

.PHONY: setup system-deps test test-slow test-unstable up demo bench lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.lock deploy/system-packages.txt
	@bash deploy/install-system-packages.sh deploy/system-packages.txt
	@test -x $(PY) || python3 -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q -r requirements.lock
	$(VENV)/bin/pip install -q --no-deps -e .
	@touch $(STAMP)

# pytest's flags for $(1) workers, a file each at a time (a file's module fixtures run once); 0: one by one
workers = $(if $(filter 0,$(1)),,-n $(1) --dist loadfile)

# Two workers, as test-slow (TEST_WORKERS=0: one by one): 27 min serial, 8 min on two, Dec. 22
TEST_WORKERS ?= 2
test: setup
	$(VENV)/bin/pytest -q -m "not slow" $(call workers,$(TEST_WORKERS))

# Two workers: the suites over the bus wait on its lockstep more than they compute, so two share the two
# cores (SLOW_WORKERS=0 runs them one by one)
SLOW_WORKERS ?= 2
test-slow: setup
	$(VENV)/bin/pytest -q -m "slow and not unstable and not long" $(call workers,$(SLOW_WORKERS))

# End-to-end runs over the bus whose parts other tests cover, too long for CI (their runs in CI summed
# 28 min, Dec. 22: about 14 min on two workers)
test-long: setup
	$(VENV)/bin/pytest -q -m "long and not unstable" $(call workers,$(SLOW_WORKERS))

# Known-unstable tests (each says why): run them by hand while their cause is found.
test-unstable: setup
	$(VENV)/bin/pytest -q -m unstable

up: setup
	$(VENV)/bin/mp up -f deploy/compose.yaml

# The empty-the-box job on the whole cell (10 to 15 min); e.g. make demo DEMO_ARGS="--seed 3 --clock realtime"
demo: setup
	$(VENV)/bin/python -m services.tools.demo $(DEMO_ARGS)

bench: setup
	$(VENV)/bin/python -m tests.bench.run_all; rc=$$?; $(VENV)/bin/python -m tests.bench.bench_perception && exit $$rc

lint: setup
	$(VENV)/bin/ruff check common services tests

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache runs
