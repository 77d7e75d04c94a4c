# recast-rl: `make demo` runs the main job, `make test` runs the tests. Both install into .venv first
# and are idempotent: a second run reinstalls nothing unless pyproject.toml changed.
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.recast-installed

.PHONY: install demo test test-slow lint format clean-venv

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -e '.[dev]'
	touch $@

install: $(STAMP)

demo: install
	$(PY) recipes/policy_smoke.py

test: install
	$(PY) -m ruff check .
	$(PY) -m pytest

test-slow: install
	$(PY) -m pytest -m slow

lint: install
	$(PY) -m ruff check .

format: install
	$(PY) -m ruff format recast_rl recipes tests benchmarks
	$(PY) -m ruff check --fix .
