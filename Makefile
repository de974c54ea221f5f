# trms-sim. On a fresh machine with Python 3.11 and make, `make test` and `make run` are the
# whole set-up: each builds .venv on first use and reinstalls only when pyproject.toml changes.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= runs
export MUJOCO_GL ?= egl

.PHONY: test lint format run reproduce bench bench-quick docs clean .venv

.venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# The bench extra (cvxpy, do-mpc) too: the tests check the peers against the IMPC.
	$(BIN)/python -m pip install --quiet -e ".[dev,bench]"
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint
	$(BIN)/python -m pytest -q

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# The project's main job: reproduce the paper (both scenarios, both controllers).
run: $(STAMP)
	$(BIN)/trms run experiments/paper_step.toml experiments/paper_circle.toml --out $(OUT)
	@echo "Open the recordings with:  $(BIN)/rerun $(OUT)/paper_step/*.rrd $(OUT)/paper_circle/*.rrd"

# Regenerate docs/reproduction.md and its figures from fresh runs (runs/reproduction/).
reproduce: $(STAMP)
	$(BIN)/python -m trms_sim.reproduction

# Regenerate every generated block of the docs except the benchmarks (see `make bench`).
docs: $(STAMP)
	$(BIN)/python docs/generate_model.py
	$(BIN)/python -m trms_sim.config
	$(BIN)/python -m controllers.impc
	$(BIN)/python -m trms_sim.reproduction
	$(BIN)/python docs/generate_robustness.py
	$(BIN)/python docs/generate_viewer.py

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run --out benchmarks/results.json --docs docs/performance.md

bench-quick: $(STAMP)
	$(BIN)/python -m benchmarks.run --quick --out $(OUT)/bench-quick.json

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache
