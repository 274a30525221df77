# The whole set-up for a newcomer is `make demo` and `make test`; each installs itself first.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_LOG ?= logs/demo.mcap
DEMO_OUT ?= out/demo

.PHONY: install kernels test lint format demo bench clean

KERNELS := $(wildcard proprioslam/kernels/*.pyx proprioslam/kernels/*.pxd)

# The compiled kernels are built by the editable install; a changed .pyx reinstalls.
$(STAMP): pyproject.toml setup.py $(KERNELS)
	@command -v $(PY) >/dev/null 2>&1 || { echo "error: $(PY) not found; install Python 3.11 (e.g. pyenv install 3.11) and retry" >&2; exit 1; }
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

install: $(STAMP)

# Rebuild the compiled kernels in place (a second worktree, or after editing a .pyx).
kernels: $(STAMP)
	$(BIN)/python setup.py -q build_ext --inplace

lint: $(STAMP)
	$(BIN)/ruff check proprioslam sim tests bench
	$(BIN)/ruff format --check proprioslam sim tests bench

format: $(STAMP)
	$(BIN)/ruff format proprioslam sim tests bench
	$(BIN)/ruff check --fix proprioslam sim tests bench

test: $(STAMP)
	$(BIN)/ruff check proprioslam sim tests bench
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/proprioslam map $(DEMO_LOG) --out $(DEMO_OUT) --force

bench: $(STAMP)
	$(BIN)/python bench/sim_speed.py
	$(BIN)/python bench/match.py
	$(BIN)/python bench/map_speed.py

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache build proprioslam/kernels/*.c proprioslam/kernels/*.so
