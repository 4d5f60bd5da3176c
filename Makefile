# Two commands: `make demo` and `make test`. Each creates .venv if missing and installs the
# locked versions (requirements-lock.txt) with the project; `make lock` refreshes the lock.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
LOCK   := requirements-lock.txt
# The lock also constrains the build tools pip installs in its isolated build environment.
PIP    := PIP_CONSTRAINT=$(CURDIR)/$(LOCK) PIP_DISABLE_PIP_VERSION_CHECK=1 $(BIN)/python -m pip

.PHONY: demo test test-fast test-latest lint lock bench clean

$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q pip
	$(PIP) install -q -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/survey-replay sample_data/mission.mcap --out out
	$(BIN)/survey-replay design --scene-depth 1.5 --fov 40 --nodes 1060 --line-length 30 \
	    --d 0.1:1.3:0.05 --h 0.1:1.5:0.05 --max-std 0.05 --jobs 2 \
	    --mark G=0.2,0.5 --mark H=0.45,0.3 --mark I=0.5,0.6 \
	    --png out/design.png --json out/design.json
	$(BIN)/survey-replay design --scene-depth 1.5 --fov 40 --duration-s 1059 --line-length 30 \
	    --d 0.1:1.3:0.05 --h 0.1:1.5:0.05 --max-std 0.06 --jobs 2 \
	    --mark G=0.2,0.5 --mark H=0.45,0.3 --mark I=0.5,0.6 \
	    --png out/design-duration.png --json out/design-duration.json

test: $(STAMP) lint
	$(BIN)/python -m pytest -q

# Everything but the end-to-end tests (marked e2e): the inner loop while developing.
test-fast: $(STAMP) lint
	$(BIN)/python -m pytest -q -m 'not e2e'

# The suite against the newest releases in a throwaway venv, and what broke (not part of CI).
test-latest:
	$(PYTHON) devtools/test_latest.py

lint: $(STAMP)
	$(BIN)/ruff check crlb replay tests benchmarks devtools
	$(BIN)/mypy

# Refresh the lock on purpose: the newest releases the ranges of pyproject.toml allow.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install -q --upgrade pip setuptools wheel
	.venv-lock/bin/python -m pip install -q '.[test]'
	.venv-lock/bin/python devtools/write_lock.py > $(LOCK).new
	mv $(LOCK).new $(LOCK)
	rm -rf .venv-lock build
	@echo "$(LOCK) refreshed: run 'make test' before committing it."

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do echo "== $$f"; $(BIN)/python $$f || exit 1; done

clean:
	rm -rf out .pytest_cache
