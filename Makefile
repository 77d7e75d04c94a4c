# recast-rl: `make demo` runs the main job, `make test` runs the tests. Both install into .venv first
# and are idempotent: a second run reinstalls nothing unless pyproject.toml changed.
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.recast-installed

.PHONY: install demo demo-full test test-slow lint format clean-venv

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# LeRobot (SO-101 hardware + datasets) pins torch<2.11: installed without its resolver, next to the
# `so101` extra that lists what its robot and dataset modules import (docs/so101.md).
LEROBOT_VERSION := 0.4.4
$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -e '.[dev,vlm,so101]'
	$(PY) -m pip install --no-deps lerobot==$(LEROBOT_VERSION)
	touch $@

# SAPIEN needs Vulkan even for state obs: lavapipe (Mesa 25) unpacked into third_party/vulkan/.
# No prerequisites: built once when missing (FORCE=1 bash scripts/install_vulkan.sh rebuilds).
VULKAN_DIR := $(CURDIR)/third_party/vulkan
VULKAN_ICD := $(VULKAN_DIR)/lvp_icd.json
$(VULKAN_ICD):
	bash scripts/install_vulkan.sh

install: $(STAMP) $(VULKAN_ICD)

# Exported to every recipe/test when present (recast_rl/envs/vulkan.py does the same in Python).
ifneq ($(wildcard $(VULKAN_ICD)),)
export VK_ICD_FILENAMES ?= $(VULKAN_ICD)
export LD_LIBRARY_PATH := $(VULKAN_DIR)/root/usr/lib/x86_64-linux-gnu$(if $(LD_LIBRARY_PATH),:$(LD_LIBRARY_PATH))
endif

# The main job (docs/demo.md): demos -> Matched Base, layer-local, RecastVLA (paper and memory recipes) on equal
# budgets -> one evaluation on the same seeds -> the results table and each stage's wall time. Resumes on a rerun.
demo: install
	$(PY) recipes/demo.py

demo-full: install
	$(PY) recipes/demo.py budget=full out_dir=runs/demo-full

# pytest-xdist workers, one torch thread each (tests/conftest.py). Tests go to whichever worker is free; a file
# marked xdist_group (the recall trainings' module fixture) stays in one worker (docs/results.md, "Test and CI
# time"). TEST_WORKERS=0: one process.
TEST_WORKERS ?= 2
PYTEST_PARALLEL := $(if $(filter 0,$(TEST_WORKERS)),-p no:xdist,-n $(TEST_WORKERS) --dist loadgroup)

test: install
	$(PY) -m ruff check .
	$(PY) -m pytest $(PYTEST_PARALLEL)

test-slow: install
	$(PY) -m pytest -m slow $(PYTEST_PARALLEL)

lint: install
	$(PY) -m ruff check .

format: install
	$(PY) -m ruff format recast_rl recipes tests benchmarks
	$(PY) -m ruff check --fix .
