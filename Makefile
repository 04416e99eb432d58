# toolgrasp: make install | test | lint | bench | reproduce
PY ?= python
WORKERS ?= 0
SEED ?= 0
R ?= reports

.PHONY: install test lint bench reproduce clean

install:
	$(PY) -m pip install -e '.[dev]'

test:
	$(PY) -m pytest -n 2 --dist loadfile

lint:
	$(PY) -m ruff check toolgrasp_cli tests benchmarks
	$(PY) -m ruff format --check toolgrasp_cli tests benchmarks
	$(PY) -m mypy toolgrasp_cli

bench:
	$(PY) benchmarks/run.py --out benchmarks/results.json

# The paper's analyses from real simulated physics, end to end; writes $(R)/REPORT.md.
# An interrupted run resumes: collection skips the trials already stored.
reproduce:
	toolgrasp collect d1 --out datasets/d1.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp collect d2 --out datasets/d2.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp train datasets/d1.mcap --kind gp --out models/gp-d1.skops --seed $(SEED)
	toolgrasp train datasets/d1.mcap --kind linear --out models/lr-d1.skops --seed $(SEED)
	toolgrasp evaluate dataset datasets/d1.mcap --out-dir $(R)/dataset
	toolgrasp evaluate errors --train datasets/d1.mcap --test datasets/d2.mcap --out-dir $(R)/errors --seed $(SEED)
	toolgrasp evaluate accuracy --train datasets/d1.mcap --test datasets/d2.mcap --out-dir $(R)/accuracy --seed $(SEED)
	toolgrasp evaluate plans --model models/gp-d1.skops --d1 datasets/d1.mcap --out-dir $(R)/planning --seed $(SEED)
	toolgrasp evaluate world --out-dir $(R)/world
	toolgrasp evaluate rescue --model models/gp-d1.skops --n 50 --out-dir $(R)/rescue --seed $(SEED) --workers $(WORKERS)
	toolgrasp report $(R)

clean:
	rm -rf datasets/*.mcap datasets/*.parts models/*.skops models/*.json $(R)/*
