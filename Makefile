# One entry point for people and CI. Every target sets up .venv first (idempotent).
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test bench eval lint fmt schemas parameters clean setup

setup: $(STAMP)

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH"; exit 1; }
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

## Bring up the whole system on the simulator (Ctrl-C stops everything).
run: $(STAMP)
	$(VENV)/bin/intercept up deploy/sim.yaml

## The whole test suite.
test: $(STAMP)
	$(PY) -m pytest

## Benchmarks, one JSON object per part.
bench: $(STAMP)
	$(VENV)/bin/intercept bench all --json

## Shipped evaluation scenarios; reports go to reports/.
eval: $(STAMP)
	$(VENV)/bin/intercept eval all --json

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

fmt: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

## Re-export the JSON Schemas committed under schemas/json/.
schemas: $(STAMP)
	$(VENV)/bin/intercept schemas export schemas/json

## Re-generate the services' settings reference committed as deploy/PARAMETERS.md.
parameters: $(STAMP)
	$(VENV)/bin/intercept config reference deploy/PARAMETERS.md

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
