# Two entry points for a fresh machine: `make run` and `make test`.
# Everything they need is installed here; nothing is assumed to be on the machine
# beyond python3 (>= 3.11) with venv.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test lint install clean chromium soak bench

# Browser tests drive Debian's Chromium (Playwright's own browser download does not
# work offline).  Root in CI; sudo elsewhere when available.
SUDO := $(shell [ "$$(id -u)" = 0 ] || command -v sudo >/dev/null && [ "$$(id -u)" != 0 ] && echo sudo)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The console on the simulated plant: open http://127.0.0.1:8000/ (Ctrl-C stops it).
run: $(STAMP)
	$(VENV)/bin/trep serve

chromium:
	@test -x /usr/bin/chromium || { $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq chromium; }

test: $(STAMP) chromium
	$(VENV)/bin/ruff check server tests
	$(VENV)/bin/ruff format --check server tests
	$(PY) -m pytest

# Not part of `make test`: ten minutes of a loaded console, then its checks.
soak: $(STAMP)
	$(VENV)/bin/trep soak --minutes 10

bench: $(STAMP)
	$(VENV)/bin/trep bench

lint: $(STAMP)
	$(VENV)/bin/ruff check server tests
	$(VENV)/bin/ruff format --check server tests

clean:
	rm -rf $(VENV) build *.egg-info
