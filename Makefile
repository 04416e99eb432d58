# toolgrasp: make install | test | lint | bench | reproduce
PY ?= python
WORKERS ?= 0
SEED ?= 0
OUT ?= reports

.PHONY: install test lint bench reproduce clean

install:
	$(PY) -m pip install -e '.[dev]'

test:
	$(PY) -m pytest -n 2 --dist loadfile -q

lint:
	$(PY) -m ruff check toolgrasp_cli tests benchmarks
	$(PY) -m ruff format --check toolgrasp_cli tests benchmarks
	$(PY) -m mypy toolgrasp_cli

bench:
	$(PY) benchmarks/run.py --out benchmarks/results.json

# The paper's analyses from real simulated physics, end to end (docs/reproduce.md).
reproduce:
	toolgrasp collect d1 --out datasets/d1.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp collect d2 --out datasets/d2.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp evaluate dataset datasets/d1.mcap --out $(OUT)

clean:
	rm -rf datasets/*.mcap datasets/*.parts models/*.skops models/*.json $(OUT)/*
