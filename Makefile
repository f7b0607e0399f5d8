# Quickstart: `make run` and `make test` work on a fresh machine (they set up first).
SHELL := /bin/bash
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.setup-stamp
APT_PACKAGES := libusb-1.0-0 libgl1 libegl1 libgomp1 mesa-vulkan-drivers libvulkan1

.PHONY: setup apt run test test-fast bench checkpoints clean-cache lint

setup: $(STAMP)

# Idempotent: apt packages only when one is missing; the venv only when pyproject changed.
apt:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing apt packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" -ne 0 ] && SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory apt
	@command -v $(PY) >/dev/null || { echo "error: $(PY) not found (Python 3.11 is required)"; exit 1; }
	@[ -x $(BIN)/python ] || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev,ray]'
	@touch $(STAMP)

# The comparison on the default setting: path following and the full-system grid, every
# method whose checkpoint is in checkpoints/ (the others are named). --resume continues.
run: setup
	$(BIN)/compare run --setting 40-from-env --out runs/40-from-env --resume

# Retrain (resuming any interrupted run in $(TRAIN_DIR), or an unfinished shipped one) and ship
# every checkpoint; curves to docs/. `make checkpoints ARGS=--unfinished`: only what is not finished.
PRESET ?= cpu
CHECKPOINTS_DIR ?= checkpoints
TRAIN_DIR ?= runs/train
CURVES ?= docs/training-curves.png
JOBS ?= $(shell nproc)
checkpoints: setup
	$(BIN)/compare checkpoints --preset $(PRESET) --out $(CHECKPOINTS_DIR) --workdir $(TRAIN_DIR) \
		--curves $(CURVES) --jobs $(JOBS) $(ARGS)

# The whole suite: what CI runs (at most 10 minutes on a 2-core machine), one pytest-xdist
# worker per core (TEST_WORKERS=0: in one process); the slow tests are dealt out first
# (tests/conftest.py) and the tests of one xdist_group share a worker.
TEST_WORKERS ?= auto
test: setup
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

# Every test not marked slow (at most 3 minutes): for iterating.
test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow"

bench: setup
	$(BIN)/compare bench sim --out bench/sim.json

lint: setup
	$(BIN)/ruff check sim learned classical compare tests experiments

clean-cache:
	rm -rf "$${NAVCOMPARE_CACHE:-$$HOME/.cache/navcompare}"

# docs/results.md and the README's headline table, generated from the JSON in bench/.
.PHONY: results
results: setup
	$(BIN)/python -m compare.results_doc
