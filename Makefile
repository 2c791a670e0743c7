# Two set-up commands: `make train` and `make test`. Both create .venv on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
TORCH_VERSION := 2.13.0

.PHONY: install dev train test test-fast lint format bench docs clean

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

# torch first, pinned, so the project's open range never pulls a multi-GB CUDA build.
$(VENV)/.torch: $(VENV)/bin/python
	$(PY) -m pip install -q torch==$(TORCH_VERSION)
	touch $@

$(VENV)/.installed: $(VENV)/.torch pyproject.toml
	$(PY) -m pip install -q -e ".[render]"
	touch $@

$(VENV)/.installed-dev: $(VENV)/.torch pyproject.toml
	$(PY) -m pip install -q -e ".[dev,render]"
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed
dev: $(VENV)/.installed-dev

train: install
	$(PY) -m casn_marl.cli train-default

lint: dev
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: dev
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

test: dev lint
	$(PY) -m pytest

# Everything but the tests marked slow: a check in under two minutes while working.
test-fast: dev
	$(PY) -m pytest -m "not slow"

docs: dev
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

# The benchmarks' tables, with the flags the docs quote; dev brings pyrvo (RVO2, CrowdNav's
# ORCA) for the reference columns, which are skipped without it.
bench: dev
	$(PY) benchmarks/env_step.py --warmup 8 --rounds 8 --slice 2
	$(PY) benchmarks/crowd_step.py --compile --threads 1 --clock cpu
	$(PY) benchmarks/train_step.py

clean:
	rm -rf $(VENV) build dist *.egg-info
