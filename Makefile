# Two commands do all the set-up: `make sim` (the main job) and `make test` (the suite).
# Each creates .venv and installs carctl into it when needed, and is quick otherwise.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
SIM_ARGS ?=

.PHONY: sim test lint typecheck unit bench clean venv

# Needs only python3 >= 3.11 and make: without ensurepip (Debian's python3-venv) the venv is
# made --without-pip and pip comes from its wheel on PyPI; evdev is prebuilt on x86_64. What
# cannot be avoided (a C compiler off x86_64, a newer Python) stops here with the apt line.
$(STAMP): pyproject.toml tools/bootstrap_venv.py
	@command -v $(PYTHON) >/dev/null || { echo "error: no $(PYTHON): sudo apt-get install python3" >&2; exit 1; }
	@$(PYTHON) tools/bootstrap_venv.py $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

sim: $(STAMP)
	$(BIN)/carctl sim $(SIM_ARGS)

test: lint typecheck unit

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports --no-cache

typecheck: $(STAMP)
	$(BIN)/mypy

unit: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/carctl bench

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
