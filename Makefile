# statemerge: `make all` sets up a venv and runs every bundled experiment; `make test` runs the tests.
PY ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
EXPERIMENTS ?= $(shell $(BIN)/python -c "import tomllib,glob;print(' '.join(n for f in sorted(glob.glob('experiments/*.toml')) for n in tomllib.load(open(f,'rb')).get('experiments',{}) if not n.startswith('smoke')))" 2>/dev/null)

.PHONY: all install test lint bench clean experiments reliability

all: install
	@for e in $(EXPERIMENTS); do echo "== pipeline run $$e"; $(BIN)/pipeline run $$e || exit $$?; done
	@echo "Results: $(BIN)/pipeline show EXP:NODE for benchmarks:tables, perimeter:report, chapter4:report, arm:report, nomad:table"
	@echo "(tables.md, table.md and PNG figures inside the artifact directories they print)"

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test,dev,bench,peers]"
	@touch $(STAMP)

install: $(STAMP)

test: install
	$(BIN)/python -m pytest -n 2 --dist loadfile tests

lint: install
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache
	$(BIN)/mypy

bench: install
	$(BIN)/python -m bench.run_all

# reliability suites (issue 9) -> bench/reliability/out/*.json; the report (last) renders RELIABILITY.md from all
.PHONY: reliability
reliability: install
	$(BIN)/python -m bench.reliability.fuzz_ingest
	$(BIN)/python -m bench.reliability.bad_config
	$(BIN)/python -m bench.reliability.crash
	$(BIN)/python -m bench.reliability.concurrency
	$(BIN)/python -m bench.reliability.resource
	$(BIN)/python -m bench.reliability.report

experiments: install
	@echo $(EXPERIMENTS)

clean:
	rm -rf artifacts .pytest_cache
