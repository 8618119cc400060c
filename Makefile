# Everything installs into .venv with pip (uv/poetry do not see the CPU torch wheel on disk).
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
PYTEST  := $(BIN)/python -m pytest

.PHONY: venv demo test test-fast test-slow lint bench paper-report clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev,ray,sb3]"
	touch $(STAMP)

## The main job: every solver on the shipped paper instances, with a report.
demo: venv
	$(BIN)/aoibench run instances/paper/*.yaml --out results/paper
	@echo "report: results/paper/report/report.md"

## What CI runs: the fast suite, then a small budget of the slow tests.
# Slow tests marked `ci` as well are the budget CI runs; exit code 5 means none selected.
test: venv
	$(PYTEST) -q
	$(PYTEST) -q -m "slow and ci" || [ $$? -eq 5 ]

test-fast: venv
	$(PYTEST) -q

test-slow: venv
	$(PYTEST) -q -m slow

lint: venv
	$(BIN)/ruff check aoibench tests benchmarks

bench: venv
	$(BIN)/python benchmarks/simulator.py

## Regenerates the committed report of reports/paper/ from instances/paper/.
paper-report: venv
	$(BIN)/aoibench run instances/paper/*.yaml --out results/paper
	rm -rf reports/paper && cp -r results/paper/report reports/paper

clean:
	rm -rf $(VENV) results .pytest_cache
