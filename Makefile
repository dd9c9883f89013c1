# The two commands a newcomer needs (see README):
#   make demo   set up .venv and run the main job on configs/smoke.yaml
#   make test   set up .venv and run the test suite and the linter
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: setup demo test lint bench

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh $(PYTHON)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/tagrl demo --config configs/smoke.yaml

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q
	$(VENV)/bin/ruff check .

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(VENV)/bin/python -m benchmarks.env_throughput
