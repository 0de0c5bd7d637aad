# Two commands do all the set-up: `make demo` flies the case study, `make test` runs every test.
# Each creates .venv if it is missing and installs the project into it first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SPEEDUP ?= 20
OUT ?= out/case_study

.PHONY: demo plan test check lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/companion run missions/case_study.toml --speedup $(SPEEDUP) --out $(OUT)

plan: $(STAMP)
	$(BIN)/companion plan missions/case_study.toml --json out/case_study_plan.json

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q

lint: $(STAMP)
	$(BIN)/ruff check companion sim tools tests
	$(BIN)/mypy

check: lint test

# every benchmark's quick mode, but those that need what no fresh machine has: an ArduPlane
# binary (bench_arduplane) or flown runs to replay (bench_epochs)
NEEDS_INPUTS := tools/bench_arduplane.py tools/bench_epochs.py
bench: $(STAMP)
	for b in $(filter-out $(NEEDS_INPUTS),$(wildcard tools/bench_*.py)); do \
	  echo "== $$b"; $(BIN)/python $$b --quick || exit 1; done

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache
