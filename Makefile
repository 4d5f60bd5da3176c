# Two commands: `make demo` and `make test`. Each creates .venv if missing and installs the project.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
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

lint: $(STAMP)
	$(BIN)/ruff check crlb replay tests benchmarks
	$(BIN)/mypy

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do echo "== $$f"; $(BIN)/python $$f || exit 1; done

clean:
	rm -rf out .pytest_cache
