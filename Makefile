# Two entry points for a fresh machine: `make demo` and `make test`. Both set up first.
VENV ?= .venv
BIN := $(VENV)/bin
DEMO_OUT ?= runs/demo
PYTEST_ARGS ?=

.PHONY: setup demo test bench quality clean
setup: $(VENV)/.installed
$(VENV)/.installed: pyproject.toml scripts/setup.sh
	VENV=$(VENV) bash scripts/setup.sh

demo: setup
	$(BIN)/fullformer demo --out $(DEMO_OUT)

test: setup
	$(BIN)/python -m pytest -q $(PYTEST_ARGS) tests

# Quick benchmark pass: every script in its --quick mode, run the way the README shows (from the repository
# root); each script's docstring gives the options for full-size runs.
bench: setup
	@set -e; for script in benchmarks/*.py; do echo "== $(BIN)/python $$script --quick"; \
		$(BIN)/python $$script --quick; done

# Generation quality with reference lines (about 2 h on 2 cores, measured 2026-12-24: 7 min data, 73 min training, 27 min evaluation; QUALITY_ARGS="--minutes 180", "--device cuda").
quality: setup
	$(BIN)/python benchmarks/quality.py --out runs/quality $(QUALITY_ARGS)

clean:
	rm -rf $(VENV) runs .pytest_cache
