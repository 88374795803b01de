# Two entry points that work on a fresh machine (see README):
#   make demo  — set up, start the embedded service (SQLite, no Redis), run a demo campaign
#   make test  — set up and run the whole test suite (needs the machine's PostgreSQL and Redis;
#                installs the OS's chromium, chromium-driver and nodejs for the dashboard's tests)
# Both install exactly requirements/lock.txt (versions and hashes), then the project itself
# without resolving again. `make lock` rewrites the locks; `make test-latest` runs the suite
# on the newest versions pyproject.toml allows (docs/dependencies.md).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LOCK := requirements/lock.txt
SERVICE_LOCK := requirements/service.txt
LATEST := .venv-latest
# uv pip compile: a universal lock for Python 3.11 (the Dockerfile's and this machine's)
COMPILE = $(BIN)/uv pip compile --quiet --universal --python-version 3.11 --generate-hashes \
	--custom-compile-command "make lock"

.PHONY: setup demo test bench services tools lock test-latest docs clean

$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m services.demo

services:
	bash scripts/ensure-services.sh

tools:
	bash scripts/ensure-test-tools.sh

test: $(STAMP) services tools
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest -q -n auto --dist loadfile $(PYTEST_ARGS)

# Rewrite both locks from pyproject.toml (+ requirements/*.in): the newest versions it allows
# today. The service lock is the test lock's subset (same versions). See docs/dependencies.md.
lock: $(STAMP)
	$(COMPILE) pyproject.toml requirements/build.in requirements/dev.in --extra service --extra test -o $(LOCK)
	$(COMPILE) pyproject.toml requirements/build.in --extra service --constraint $(LOCK) -o $(SERVICE_LOCK)

# Not in CI: the suite on the newest releases pyproject.toml allows, in a venv of its own,
# so that a dependency release that changes behaviour is found on purpose.
test-latest: services tools
	rm -rf $(LATEST) && $(PY) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip setuptools wheel  # [build-system] requires, newest
	$(LATEST)/bin/python -m pip install --quiet --upgrade -e '.[service,test]'
	$(LATEST)/bin/python -m pip freeze --exclude-editable > $(LATEST)/versions.txt
	$(LATEST)/bin/lint-imports --no-cache
	$(LATEST)/bin/python -m pytest -q -n auto --dist loadfile $(PYTEST_ARGS)

# The API reference from the docstrings of cefsim and services (pdoc, from the test extra),
# HTML in docs/api/ (git-ignored). A pdoc warning fails it, as it fails tests/cefsim/test_docs.py.
docs: $(STAMP)
	rm -rf docs/api
	$(BIN)/python -W error::UserWarning -m pdoc --output-directory docs/api cefsim services

bench: $(STAMP)
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) $(LATEST) .cef build *.egg-info
