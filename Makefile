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

# Quick benchmark pass (each script has options for the full-size runs; see its docstring).
bench: setup
	$(BIN)/python benchmarks/prep.py
	$(BIN)/python benchmarks/curation.py --cars 8
	$(BIN)/python benchmarks/vqudf.py
	$(BIN)/python benchmarks/gpt.py --shapes 1 --points 20000
	$(BIN)/python benchmarks/metrics.py --fast-subset 48

# Generation quality with reference lines (about 1.5 h on 2 cores; QUALITY_ARGS=--minutes 180, --device cuda, ...).
quality: setup
	$(BIN)/python benchmarks/quality.py --out runs/quality $(QUALITY_ARGS)

clean:
	rm -rf $(VENV) runs .pytest_cache
