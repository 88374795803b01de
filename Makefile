# Two entry points that work on a fresh machine (see README):
#   make demo  — set up, start the embedded service (SQLite, no Redis), run a demo campaign
#   make test  — set up and run the whole test suite (needs the machine's PostgreSQL and Redis;
#                installs the OS's chromium + chromium-driver for the dashboard's browser test)
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test bench services browser clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[service,test]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m services.demo

services:
	bash scripts/ensure-services.sh

browser:
	bash scripts/ensure-browser.sh

test: $(STAMP) services browser
	$(BIN)/python -m pytest -q -n auto --dist loadfile $(PYTEST_ARGS)

bench: $(STAMP)
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) .cef build *.egg-info
