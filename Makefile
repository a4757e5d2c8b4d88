# octosweep: the two commands a new user needs are `make sweep` and `make test`.
# Every target sets up .venv first if it is missing or older than pyproject.toml.

VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.setup-stamp
# The CPU build of PyTorch that lies on this machine's disk; installed before the project
# so that the project's own torch range is already satisfied.
TORCH  ?= torch==2.13.0

.DEFAULT_GOAL := help
.PHONY: help setup test lint test-slow smoke bench bench-learn bench-peer sweep repro tune tune-dir report compare clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $(TORCH)
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)  ## create .venv and install the project with its test tools

test: $(STAMP)  ## run the test suite (slow learning checks excluded)
	$(PY) -m pytest -q -n auto --dist loadfile -m "not slow"

lint: $(STAMP)  ## style and bug checks (ruff), formatting (ruff format --check), types of envs/ and octosweep/ (mypy)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy

test-slow: $(STAMP)  ## run only the slow learning checks
	$(PY) -m pytest -q -m slow

smoke: $(STAMP)  ## run every command README.md and docs/*.md show, on a tiny budget, in a scratch copy
	$(PY) tests/doc_commands.py

# Extra app overrides for sweep, repro and tune (`make sweep ARGS="seed=0 epochs=2"`), and
# extra flags for the benchmarks (`make bench BENCH_ARGS=--smoke`).
ARGS       ?=
BENCH_ARGS ?=

# The default sweep: `make sweep EXPERIMENT=thesis` runs another preset.
EXPERIMENT ?= quick
SWEEP      ?= multirun/$(EXPERIMENT)

sweep: $(STAMP)  ## run the default sweep (conf/experiment/quick.yaml) and write its report
	$(PY) -m octosweep -m +experiment=$(EXPERIMENT) $(ARGS)
	$(MAKE) --no-print-directory report SWEEP=$(SWEEP)

report: $(STAMP)  ## write reports/<sweep>/index.html for SWEEP (default multirun/quick)
	$(PY) -m analysis.report $(SWEEP) --out reports/$(notdir $(SWEEP))
	@echo "report: reports/$(notdir $(SWEEP))/index.html"

# Two sweeps in one report, each a configuration: aggregates over tasks, performance
# profiles and the probability of improvement between them (`make compare A=multirun/quick B=...`).
A ?=
B ?=

compare: $(STAMP)  ## compare sweeps A and B in one report -> reports/compare/index.html
	@test -n "$(A)" -a -n "$(B)" || { echo "usage: make compare A=SWEEP_A B=SWEEP_B"; exit 2; }
	$(PY) -m analysis.report $(A) $(B) --out reports/compare
	@echo "report: reports/compare/index.html"

# The thesis's grid in three goal frames (about 2 hours on 2 cores), then its committed
# summary in docs/results/ and the full report in reports/thesis_repro/.
repro: $(STAMP)  ## reproduce the thesis and its fix (conf/experiment/thesis_repro.yaml) -> docs/results/
	$(PY) -m octosweep -m +experiment=thesis_repro $(ARGS)
	$(PY) -m analysis.results multirun/thesis_repro --out docs/results --command "make repro"
	$(MAKE) --no-print-directory report SWEEP=multirun/thesis_repro

# conf/search/solve_cheap.yaml: WallNear and EmptyRandomized, at most 20 minutes on 2 cores
# with its validation; `make tune SEARCH=office` runs conf/search/office.yaml instead.
SEARCH ?= solve_cheap
# The search's sweep directory as Hydra composes it (hydra.sweep.dir: multirun/<the search's
# `name`>, which is not always tune_<file>: solve_fast, thesis_random_search), with ARGS, so
# that name=... or hydra.sweep.dir=... there move it as they move the sweep.
TUNE_DIR = $(PY) -m octosweep +search=$(SEARCH) $(ARGS) --cfg all --resolve -p hydra.sweep.dir
TEST_SEEDS = $(PY) -m octosweep +search=$(SEARCH) $(ARGS) --cfg hydra -p hydra.sweeper.validation.test_seeds

tune: $(STAMP)  ## an Optuna search (conf/search/$(SEARCH).yaml); prints the best trial and validates it on the search's test seeds
	$(PY) -m octosweep -m +search=$(SEARCH) $(ARGS)
	@dir="$$($(TUNE_DIR))" && echo "$$dir/optimization_results.yaml:" && cat "$$dir/optimization_results.yaml" && \
	if $(TEST_SEEDS) | grep -q '^- '; then $(PY) -m octosweep.validate "$$dir"; \
	else echo "conf/search/$(SEARCH).yaml declares no hydra.sweeper.validation.test_seeds: not validated"; fi

tune-dir: $(STAMP)  ## print the sweep directory `make tune` runs SEARCH into
	@$(TUNE_DIR)

bench: $(STAMP)  ## speed benchmarks: envs, training pipeline, MPI scaling -> reports/bench/
	$(PY) -m benchmarks.envs $(BENCH_ARGS)
	$(PY) -m benchmarks.train $(BENCH_ARGS)
	$(PY) -m benchmarks.mpi $(BENCH_ARGS)

bench-learn: $(STAMP)  ## learning on a small budget: absolute vs thesis goal frame, DDPG vs TD3
	$(PY) -m benchmarks.learn $(BENCH_ARGS)

bench-peer: $(STAMP)  ## time to solve against rl-zoo's TD3 and TQC + HerReplayBuffer -> reports/bench/peer.json
	$(PY) -m benchmarks.peer $(BENCH_ARGS)

clean:  ## remove outputs (not .venv)
	rm -rf outputs multirun reports
