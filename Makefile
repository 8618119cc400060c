# Everything installs into .venv with pip (uv/poetry do not see the CPU torch wheel on disk).
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
# Bytecode on: with PYTHONDONTWRITEBYTECODE set, every pytest worker rewrites every test file's
# asserts and every `aoibench` process compiles the package again (7 s more per `make test` on
# the 2-core machine); the caches go to __pycache__/ (git-ignored), the venv's are there already.
PYTEST  := PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest
# pytest exits 5 when it collects no test: for a tier that is a broken selection, said so.
NONE_COLLECTED = { rc=$$?; [ $$rc -ne 5 ] || echo "$@: no test collected (pytest exit 5)" >&2; exit $$rc; }

.PHONY: venv demo paper test test-fast test-slow lint bench paper-report tiny-report clean \
        train-general general-report scaling-report library-report

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev,ray,sb3]"
	touch $(STAMP)

## The main job: `aoibench run instances/*.yaml` with no flag — the curated set in instances/,
## every applicable solver family (DRL included) at the run defaults (30 s per cell, 1 seed,
## 2 cells at once), results and report in results/. Within 10 minutes on 2 cores from an
## empty DQN cache (7.9 min measured with all 15 solvers, alns included; see docs/harness.md).
demo: venv
	$(BIN)/aoibench run instances/*.yaml
	@echo "report: results/report/report.md"

## The full paper reproduction: every planner on the 31 paper instances, 2 seeds, 45 s per cell
## (the DQN's training budget: 45 s per instance and seed, the default dqn), 26 min on 2 cores.
PAPER_SOLVERS := random-walk,random-walk-uniform,greedy-max-age,max-weight,whittle,tour,dp,dqn
PAPER_ARGS    := --solvers $(PAPER_SOLVERS) --seeds 2 --time-limit 45 --jobs 2
paper: venv
	$(BIN)/aoibench run instances/paper/*.yaml $(PAPER_ARGS) --out results/paper
	@echo "report: results/paper/report/report.md"

## The fast tier: one test per capability (every test file, every feature), on two workers, one
## test file each at a time. CI (.ci/run) runs it, then `make test-slow`.
test: venv
	$(PYTEST) -q -n 2 --dist loadfile -m "not slow" || $(NONE_COLLECTED)

## The same tests in one process (for a debugger, or -x / --lf).
test-fast: venv
	$(PYTEST) -q

## The slow tier: every other case (the heavy exact-agreement instances, the two-node Ray
## cluster losing a node, the DQN learning a paper instance, the statistics report through
## `aoibench run`, ...). CI runs it after `make test`.
test-slow: venv
	$(PYTEST) -q -n 2 --dist loadfile -m slow || $(NONE_COLLECTED)

lint: venv
	$(BIN)/ruff check aoibench tests benchmarks

bench: venv
	$(BIN)/python benchmarks/simulator.py

## Cost and quality against instance size, 5x5 to 101x101 / 16 UAVs / 500 devices / T 600 and a
## 201x201 / 32 UAVs / 2,000 devices rung for the planners (one cell at a time; resumable).
scaling-report: venv
	$(BIN)/python benchmarks/scaling.py

## Regenerate the committed reports of reports/ (paper: `make paper`; tiny: the exact solvers).
paper-report: paper
	rm -rf reports/paper && cp -r results/paper/report reports/paper
	cp results/paper/results.csv reports/paper/results.csv

## The exact solvers and the planners they certify (DRL on these is in `make paper`).
TINY_SOLVERS := random-walk,random-walk-uniform,greedy-max-age,max-weight,whittle,tour,dp,milp,cpsat,lns
tiny-report: venv
	$(BIN)/aoibench run instances/tiny/*.yaml --solvers $(TINY_SOLVERS) --seeds 2 --time-limit 30 --out results/tiny
	rm -rf reports/tiny && cp -r results/tiny/report reports/tiny
	cp results/tiny/results.csv reports/tiny/results.csv

## The shipped generalising policy: PPO over the uav-mixed train split, 2 h of training on the
## 2-core machine (one core). Resumes from the checkpoint when it is there, so a killed run goes
## on where it stopped and a finished one returns at once.
GENERAL_CKPT := aoibench/models/ppo-general.pt
train-general: venv
	$(BIN)/aoibench train --distribution uav-mixed --time-limit 7200 --seed 0 --out $(GENERAL_CKPT)

## reports/general/: the shipped policy on the uav-mixed test split, instances/hard, instances/paper
## and the out-of-distribution split, against the classical planners: one `aoibench run` per set
## and row label (runs in reports/general/runs/, git-ignored; resumable), 10 s rows on the first 20
## test instances and the per-instance DRL on the first 10: 15 min at --jobs 2.
general-report: venv
	$(BIN)/python benchmarks/general.py --out reports/general

## The reference library's leaderboard and set summary (reports/library/), from the runs that
## `benchmarks/library.py improve --phase budget1|search|budget60|alns1|alns10|alns60` leave
## under runs/library/.
LIB_RUNS := runs/library
library-report: venv
	mkdir -p reports/library
	$(BIN)/aoibench library --json > reports/library/sets.json
	$(BIN)/aoibench library > reports/library/sets.txt
	$(BIN)/aoibench leaderboard $(LIB_RUNS)/budget1-uav-mixed-test \
	  $(LIB_RUNS)/search-uav-mixed-test-subset $(LIB_RUNS)/budget60-uav-mixed-test-subset \
	  $(LIB_RUNS)/alns1-uav-mixed-test $(LIB_RUNS)/alns10-uav-mixed-test-subset \
	  $(LIB_RUNS)/alns60-uav-mixed-test-subset $(LIB_RUNS)/long-uav-mixed-test-subset \
	  --library uav-mixed-test --out reports/library/leaderboard-uav-mixed-test.md

clean:
	rm -rf $(VENV) results .pytest_cache
