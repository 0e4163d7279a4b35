# The two commands of the README: `make serve` and `make test`. Both build .venv from nothing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: setup serve test bench
setup: $(VENV)/.installed

# torch==2.13.0 first: it is the CPU build pip finds locally; the project itself only asks for torch>=2.3.
$(VENV)/.installed: pyproject.toml clients/python/pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ./clients/python -e '.[dev]'
	touch $@

serve: setup
	$(PY) -m service

# Lint and format checks first: a finding fails `make test` before the (slower) tests run.
test: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(PY) -m pytest -q

bench: setup
	$(PY) -m bench
