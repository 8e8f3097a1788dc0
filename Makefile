# The README's two set-up commands: `make setup` (the venv) and `make test` (everything CI
# runs). `make quick` is the test suite without its slow, compiler and notebook tests.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed-stamp

.PHONY: setup demo test quick lint docs results bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,dask,fmu,docs]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/hilmpc run stick_slip --out results/stick_slip

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

# the docs (docs/, mkdocs.yml) built strictly, the notebooks executed, into site/
docs: $(STAMP)
	OPENBLAS_NUM_THREADS=1 NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet

test: lint docs
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q

quick: lint
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q -m "not slow and not compiler and not notebook"

# the README's figures run again into docs/results.md (about 5 min on 2 cores)
results: $(STAMP)
	$(BIN)/python benchmarks/results.py

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_simulation.py

clean:
	rm -rf $(VENV) results site .pytest_cache
