# Two set-up commands: `make demo` and `make test`; each creates .venv when it is missing.
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test browser lint format bench clean

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[test,plot,interop,fast,web,video]'
	$(VPY) -m pip install --quiet --no-deps 'mavproxy>=1.8.70'
	touch $(STAMP)

demo: $(STAMP)
	$(VPY) -m companion.demo --out out/demo

# two pytest-xdist workers: the end-to-end flights wait on the wall clock, so two at a time
# share the 2 cores; the slow ones go first (tests/conftest.py), handed out one at a time
# (--maxschedchunk 1: xdist's default first batch would give one worker all of them)
test: $(STAMP) browser
	$(VPY) -m pytest -n 2 --maxschedchunk 1

# tests/web drive a real browser: Debian's chromium and its chromedriver, installed here when
# missing and we may (root); otherwise the browser test skips and says why
browser:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	    chromium chromium-driver) >/dev/null 2>&1 \
	  || echo "make: could not install chromium: the browser test will skip"; \
	else echo "make: no chromium and not root: the browser test will skip"; fi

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
