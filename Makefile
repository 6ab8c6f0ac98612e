# Two set-up commands: `make demo` and `make test`; each creates .venv when it is missing.
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint format bench clean

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[test,plot,interop,fast]'
	$(VPY) -m pip install --quiet --no-deps 'mavproxy>=1.8.70'
	touch $(STAMP)

demo: $(STAMP)
	$(VPY) -m companion.demo --out out/demo

test: $(STAMP)
	$(VPY) -m pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: $(STAMP)
	mkdir -p out/bench
	$(VPY) benchmarks/entropy.py --json out/bench/entropy.json

clean:
	rm -rf out .pytest_cache
