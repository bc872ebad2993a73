# Two commands for a fresh machine (see README.md):
#   make studio   set up the virtual environment and open the studio in the browser (http://127.0.0.1:8080)
#   make test     set up the virtual environment and run lint, type checks and the whole test suite
#   make check    lint, type checks and the quick tests (not marked slow or browser): the loop while coding
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
RAY    := $(VENV)/.installed-ray

.PHONY: studio test check lint typecheck chromium bench maps clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# torch==2.13.0 first: that pin is the CPU build on this machine's disk; any other spec may pull CUDA.
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet "torch==2.13.0"
	$(BIN)/pip install --quiet -e ".[test]"
	touch $(STAMP)

# The whole suite runs the Ray backend's tests, which skip without the optional ray extra.
$(RAY): $(STAMP)
	$(BIN)/pip install --quiet -e ".[test,ray]"
	touch $(RAY)

studio: $(STAMP)
	$(BIN)/tng-studio serve

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

# The navigator's tests too: their stand-ins for the models are checked against the protocols the
# navigator reads them through (tng_studio/navigation/needs.py), as the real models are.
typecheck: $(STAMP)
	$(BIN)/mypy
	$(BIN)/mypy tests/test_navigation.py

# The studio's browser tests drive Debian's Chromium (never `playwright install`, which downloads).
chromium:
	@command -v chromium >/dev/null || { [ "$$(id -u)" = 0 ] && apt-get update -qq && apt-get install -y -qq chromium; } \
		|| { echo "install Chromium for the browser tests: sudo apt-get install -y chromium"; exit 1; }

test: $(RAY) lint typecheck chromium
	$(BIN)/pytest

# The quick loop while changing code (under 3 minutes on 2 cores): no `slow` or `browser` tests.
check: lint typecheck
	$(BIN)/pytest -q -m "not slow and not browser"

bench: $(STAMP)
	$(BIN)/tng-studio bench sim

maps: $(STAMP)
	$(BIN)/tng-studio world map --all --out docs/maps

clean:
	rm -rf $(VENV) .mypy_cache .pytest_cache .ruff_cache
