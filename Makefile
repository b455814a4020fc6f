# eNavi developer commands. `make setup` once, then `make test`. See README.md.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3 2>/dev/null || echo python3.11)
VENV ?= .venv
EXTRAS ?= ros,dev,export
PY := $(VENV)/bin/python
# Tests run with a clean ROS environment: nothing inherited from another ROS-wheels venv.
TEST_ENV := env -u _ROS_WHEELS_BOOTSTRAP_COMPLETE -u AMENT_PREFIX_PATH

.PHONY: help setup test test-fast lint clean demo demo-quick

help:
	@echo "make setup      create $(VENV) and install eNavi with its ROS interfaces (EXTRAS=$(EXTRAS))"
	@echo "make test       run the whole test suite"
	@echo "make test-fast  run the tests not marked slow"
	@echo "make lint       ruff, mypy and the architecture contracts (import-linter)"
	@echo "make demo       the whole pipeline on the synthetic world into ./enavi-demo (DEMO_ARGS=...)"
	@echo "make demo-quick the same, small (enavi-demo --quick --out enavi-demo-quick)"
	@echo "make clean      remove build outputs (keeps $(VENV))"

setup:
	@bash tools/setup.sh "$(PYTHON)" "$(VENV)" "$(EXTRAS)"

$(VENV)/.enavi-setup-complete:
	@echo "make: $(VENV) is not set up; run 'make setup' first" >&2; exit 1

test: $(VENV)/.enavi-setup-complete
	@$(TEST_ENV) $(PY) -m pytest $(PYTEST_ARGS)

test-fast: $(VENV)/.enavi-setup-complete
	@$(TEST_ENV) $(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

lint: $(VENV)/.enavi-setup-complete
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy
	$(VENV)/bin/lint-imports --no-cache

# make setup returns at once when nothing changed, so the demo always runs on a complete install.
demo: setup
	@$(TEST_ENV) $(VENV)/bin/enavi-demo $(DEMO_ARGS)

demo-quick: setup
	@$(TEST_ENV) $(VENV)/bin/enavi-demo --quick --out enavi-demo-quick $(DEMO_ARGS)

clean:
	rm -rf build dist .pytest_cache .mypy_cache .ruff_cache
