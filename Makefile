# trms-sim. On a fresh machine with Python 3.11 and make, `make test` and `make run` are the
# whole set-up: each builds .venv on first use from the lock (requirements.lock), and reinstalls
# only when the lock or pyproject.toml changes.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
comma := ,
OUT ?= runs
export MUJOCO_GL ?= egl

# The type checker's scope: every package of the project (the library, the controllers, the
# doc generators and the benchmarks), at zero errors under pyproject.toml's [tool.mypy].
MYPY_PATHS := trms_sim controllers tools benchmarks

.PHONY: test lint format run reproduce bench bench-quick docs pins notebook lock clean .venv

# Every extra `make` installs: the bench extra (cvxpy, do-mpc: the tests check the peers against
# the IMPC), tune (optuna: the tests run `trms tune`), the integrations the tests exercise (gym,
# control, web, export) and notebook (the tests run examples/quickstart.py).
EXTRAS := dev,bench,tune,gym,control,web,export,notebook
# The lock: every package `make` installs, at one version each, with hashes, for Python 3.11 on
# Linux x86_64 (pip-tools' format, written by uv). pyproject.toml keeps the ranges a library's
# users get; `make` installs exactly the lock, so a new release changes nothing until `make lock`.
LOCK := requirements.lock
# The resolver that writes the lock, pinned, in a venv of its own (.uv) so that .venv holds
# exactly the lock; it is not needed to install from the lock.
UV := uv==0.13.15

.venv: $(STAMP)

# The build backend (setuptools, wheel) and pip come from the lock too (--no-build-isolation),
# so the editable install downloads nothing the lock does not name.
$(STAMP): $(LOCK) pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	# An egg-info left in the tree by an older install would shadow the entry points (the
	# registered controllers) for anything run from the checkout's root.
	rm -rf trms_sim.egg-info
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
	touch $(STAMP)

# Re-resolve the lock from pyproject.toml (the core dependencies, the extras above and the build
# requirements), newest versions that fit the ranges; then run `make test`.
lock:
	test -x .uv/bin/python || $(PYTHON) -m venv .uv
	.uv/bin/python -m pip install --quiet "$(UV)"
	.uv/bin/uv pip compile pyproject.toml build-requirements.in \
	  $(foreach e,$(subst $(comma), ,$(EXTRAS)),--extra $(e)) \
	  --python-version 3.11 --python-platform x86_64-unknown-linux-gnu \
	  --generate-hashes --custom-compile-command "make lock" -o $(LOCK)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy $(MYPY_PATHS)

# -n auto: two pytest workers per CPU (tests/conftest.py; docs/testing.md says why); --dist
# loadfile keeps each test file on one worker, so a module's fixtures (a quick benchmark run,
# a real `trms run`, a viewer) are made once.
# Bytecode is written even where the caller's environment sets PYTHONDONTWRITEBYTECODE: the
# project's modules and pytest's rewritten test modules are then compiled once, not again in
# every worker and in every one of the suite's `trms` subprocesses (collecting the suite:
# 15.5 s of CPU per worker without the .pyc files, 8.9 s with them).
test: lint
	env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest -q -n auto --dist loadfile

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# The project's main job: reproduce the paper (both scenarios, both controllers).
run: $(STAMP)
	$(BIN)/trms run experiments/paper_step.toml experiments/paper_circle.toml --out $(OUT)
	@echo "Open the recordings with:  $(BIN)/rerun $(OUT)/paper_step/*.rrd $(OUT)/paper_circle/*.rrd"

# Regenerate docs/reproduction.md and its figures from fresh runs (runs/reproduction/); the
# fair study's tunes (runs/reproduction/tune/) resume, or are skipped once their budget is spent.
# The real-rig column reads the rig tunes from docs/data/tuned_rig.json (python -m
# tools.rig_tuning writes it); without it the page runs the shipped weights and says so.
reproduce: $(STAMP)
	$(BIN)/python -m tools.reproduction

# Re-pin the closed-loop numbers of tests/test_regression.py after an intended change.
pins: $(STAMP)
	$(BIN)/python -m tests.pins --update

# Regenerate every generated block of the docs except the benchmarks (see `make bench`).
docs: $(STAMP)
	$(BIN)/python -m tools.model_tables
	$(BIN)/python -m tools.rig_tables
	$(BIN)/python -m tools.schema_table
	$(BIN)/python -m tools.controller_tables
	$(BIN)/python -m tools.reproduction
	$(BIN)/python -m tools.robustness
	$(BIN)/python -m tools.rotor_lag_study
	$(BIN)/python -m tools.generate_viewer

# Rebuild examples/quickstart.ipynb from its source, examples/quickstart.py, and run it.
notebook: $(STAMP)
	$(BIN)/python -m examples.build_notebook

# The sweep benchmark first, so that its sweep overhead joins this run's targets (one run,
# one commit); the lockstep batches against the mujoco.rollout floor
# (benchmarks/results/bench_batch.json); the native vector env and the env reset against
# their peers (benchmarks/results/bench_env_vector.json); then everything else.
bench: $(STAMP)
	$(BIN)/python -m benchmarks.bench_sweep
	$(BIN)/python -m benchmarks.bench_batch
	$(BIN)/python -m benchmarks.bench_env --vector-out benchmarks/results/bench_env_vector.json
	$(BIN)/python -m benchmarks.run --out benchmarks/results.json --docs docs/performance.md

bench-quick: $(STAMP)
	$(BIN)/python -m benchmarks.run --quick --out $(OUT)/bench-quick.json

clean:
	rm -rf $(VENV) .uv $(OUT) .pytest_cache .ruff_cache
