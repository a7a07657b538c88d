# Two entry points for a fresh machine: `make run` and `make test`.
# Everything they need is installed here; nothing is assumed to be on the machine
# beyond python3 (>= 3.11) with venv.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test lint install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The console comes with the console issue; until then `make run` runs the shipped
# demo manoeuvre through the SC controller on the simulated plant and writes the log.
run: $(STAMP)
	$(VENV)/bin/trep replay server/data/demo-input.csv --preset sc --out recordings/demo-sc.csv
	@echo "Wrote recordings/demo-sc.csv (one row per 1 ms control tick, SPEC §8.2 columns)."

test: $(STAMP)
	$(VENV)/bin/ruff check server tests
	$(VENV)/bin/ruff format --check server tests
	$(PY) -m pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check server tests
	$(VENV)/bin/ruff format --check server tests

clean:
	rm -rf $(VENV) build *.egg-info
