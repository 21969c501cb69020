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

test: setup
	$(VENV)/bin/pytest -q -m "not slow"

test-slow: setup
	$(VENV)/bin/pytest -q -m "slow and not unstable"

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
