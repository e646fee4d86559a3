# catplan: `make run` starts the service on a SQLite file; `make test` runs every check;
# `make test-fast` is the inner loop: lint, types and the tests that start no process.
PYTHON ?= python3
# pytest processes (pytest-xdist): both cores of the 2-core machine the suite is timed on; 0 runs it in one.
# The tests marked timing (wall-clock bounds of a few seconds) run afterwards, alone on the machine.
PYTEST_WORKERS ?= 2
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test test-fast lint typecheck pytest pytest-fast smoke soak bench openapi clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[dev,bench,postgres]'
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	mkdir -p data
	CATPLAN_DATA_DIR=./data $(BIN)/catplan serve --host 127.0.0.1 --port 8000 --workers 1

lint: $(STAMP)
	$(BIN)/ruff check planner service catplan_client tests bench
	$(BIN)/ruff format --check planner service catplan_client tests bench

typecheck: $(STAMP)
	$(BIN)/mypy planner service catplan_client tests bench

pytest: $(STAMP)
	@bash tests/browser/install.sh || echo "make: could not install Chromium; the browser tests will skip (they fail under CI=true)"
	$(BIN)/pytest -n $(PYTEST_WORKERS) -m "not timing"
	$(BIN)/pytest -m timing

smoke: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" bash tests/smoke.sh
	PATH="$(CURDIR)/$(BIN):$$PATH" bash tests/smoke_cli.sh

pytest-fast: $(STAMP)
	$(BIN)/pytest -n $(PYTEST_WORKERS) -m "not processes and not timing"
	$(BIN)/pytest -m "timing and not processes"

test: lint typecheck pytest smoke

test-fast: lint typecheck pytest-fast

# The checks of the solvers against brute force on other seeds than the suite's (tests/planner/seeds.py):
# SOAK_ROUNDS rounds, round r with every seed range moved up by SOAK_FROM + 1000 r. It stops at the first round
# that fails; pytest names the failing seeds, and the line before them the offset to reproduce them with.
SOAK_FROM   ?= 1000
SOAK_ROUNDS ?= 10

soak: $(STAMP)
	@case "$(SOAK_FROM)" in ''|*[!0-9]*) \
		echo "make soak: SOAK_FROM must be a whole number, not '$(SOAK_FROM)'"; exit 2;; esac
	@case "$(SOAK_ROUNDS)" in ''|0|*[!0-9]*) \
		echo "make soak: SOAK_ROUNDS must be a whole number of at least 1, not '$(SOAK_ROUNDS)'"; exit 2;; esac
	@for round in $$(seq 0 $$(( $(SOAK_ROUNDS) - 1 ))); do \
		offset=$$(( $(SOAK_FROM) + 1000 * round )); \
		echo "soak: round $$(( round + 1 )) of $(SOAK_ROUNDS), CATPLAN_SOAK_OFFSET=$$offset"; \
		CATPLAN_SOAK_OFFSET=$$offset $(BIN)/pytest -n $(PYTEST_WORKERS) -q -m soak -p no:cacheprovider tests/planner \
			|| exit 1; \
	done

bench: $(STAMP)
	$(BIN)/python -m bench.paper_case_study
	$(BIN)/python -m bench.random_envs
	$(BIN)/python -m bench.team_scale

openapi: $(STAMP)
	$(BIN)/catplan openapi > openapi.json
	$(BIN)/python -m planner.problem_docs openapi.json docs/problem-format.md

clean:
	rm -rf $(VENV) .mypy_cache .pytest_cache .ruff_cache
