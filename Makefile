# One entry point. Every target runs the idempotent set-up first.
PY      := .venv/bin/python
SCENE   ?=
PYTEST  ?= $(PY) -m pytest -q -p no:cacheprovider

.PHONY: setup test test-quick test-full lint mutants demo demos bench bench-quick clean

setup:
	@bash tools/setup.sh

## make test: the test suite CI runs (reduced forms of the slow tests included), on the
## machine's cores (PYTEST_JOBS workers, see tools/run_pytest.sh); the 30 slowest listed
test: setup
	@bash tools/run_pytest.sh $(PYTEST) --durations=30 tests

## make test-quick: the tests not marked slow (the edit loop: under a minute)
test-quick: setup
	@PYTEST_MARK="not slow" bash tools/run_pytest.sh $(PYTEST) tests

## make test-full: the slow tests in their full form
test-full: setup
	@NEEDLE_FULL=1 bash tools/run_pytest.sh $(PYTEST) tests

## make lint: ruff and mypy (configured in pyproject.toml; installed by make setup)
lint: setup
	@$(PY) -m ruff check needle_dolfinx tests benchmarks demos
	@$(PY) -m mypy

## make mutants: the mutation check (not part of make test): each listed change of the core
## must fail its tests; prints the survivors and, last, "mutants: K of N killed (E equivalent)";
## ONLY="name ..." runs the mutants whose names contain one of the words
mutants: setup
	@$(PY) tools/mutants.py $(ONLY)

## make demo: the paper's insert-hold-retract case (§V.A) into results/paper/
demo: setup
	@$(PY) -m needle_dolfinx.cli run $(SCENE)

## make demos: every script in demos/ (as CI does in the tests)
demos: setup
	@for d in demos/*.py; do echo "== $$d"; $(PY) $$d || exit 1; done

bench: setup
	@$(PY) -m needle_dolfinx.cli bench

bench-quick: setup
	@$(PY) -m needle_dolfinx.cli bench --quick

clean:
	rm -rf results bench .pytest_cache build *.egg-info
