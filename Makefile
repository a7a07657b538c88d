# Two entry points for a fresh machine: `make run` and `make test`.
# Everything they need is installed here; nothing is assumed to be on the machine
# beyond python3 (>= 3.11) with venv.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test check screenshots lint install clean chromium postgresql gl compiler libraries soak bench

# Browser tests drive Debian's Chromium (Playwright's own browser download does not
# work offline).  Root in CI; sudo elsewhere when available.
SUDO := $(shell [ "$$(id -u)" = 0 ] || command -v sudo >/dev/null && [ "$$(id -u)" != 0 ] && echo sudo)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	# pip compiles site-packages to bytecode, not an editable install's own sources:
	# without this every `trep` process compiles ours afresh (~60 ms of a replay).
	$(PY) -m compileall -q server
	touch $(STAMP)

install: $(STAMP) compiler

# The control tick is built once per machine into a small C extension (server/jit.py):
# it needs a C compiler and Python's headers (a stock Debian Python: python3-dev).
compiler: $(STAMP)
	@command -v cc >/dev/null || { $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq gcc; }
	@test -f "$$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["include"])')/Python.h" || \
	  { $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq python3-dev; }

# The compiled tick and the plants' libraries, built once per machine and source version
# before anything runs: the suite's workers would otherwise build them in its first
# minutes, beside its real-time tests (a calibration run fed through the loop then).
libraries: $(STAMP) compiler
	@$(PY) -c "import logging; logging.basicConfig(level=logging.INFO, format='%(message)s'); \
	  from server.control.tick import warm_up; warm_up()"

# The console on the simulated plant: open http://127.0.0.1:8000/ (Ctrl-C stops it).
run: $(STAMP) compiler
	$(VENV)/bin/trep serve

chromium:
	@test -x /usr/bin/chromium || { $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq chromium; }

# The training database's tests run a real PostgreSQL server (a throwaway cluster on
# loopback, tests/training/conftest.py): Debian's package gives its binaries.
postgresql:
	@ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq postgresql; }

# `trep render` draws with MuJoCo's offscreen renderer on Debian's Mesa: EGL, or OSMesa.
gl:
	@{ ldconfig -p | grep -q 'libEGL.so.1' && ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1 \
	   && ldconfig -p | grep -q 'libOSMesa'; } || { $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq libegl1 libgl1-mesa-dri libosmesa6; }

test: $(STAMP) chromium postgresql gl libraries
	$(VENV)/bin/ruff check server tests
	$(VENV)/bin/ruff format --check server tests
	$(PY) -m pytest -n 2 --dist loadgroup

# The inner loop: lint and every test that needs no browser and no wall clock.
check: $(STAMP) postgresql gl libraries
	$(VENV)/bin/ruff check server tests
	$(VENV)/bin/ruff format --check server tests
	$(PY) -m pytest -n 2 --dist loadgroup -q -m "not wallclock" --ignore=tests/browser

# The docs' screenshots (docs/screenshots/), taken by the browser tests that draw them.
screenshots: $(STAMP) chromium compiler
	TREP_SCREENSHOTS=docs/screenshots $(PY) -m pytest -q tests/browser/test_operator_view.py \
	  tests/browser/test_training.py tests/browser/test_topview.py tests/browser/test_plan.py \
	  tests/browser/test_link.py tests/browser/test_link_estop.py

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
