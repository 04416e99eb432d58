# toolgrasp: make install | test | lint | bench | reproduce | scale | params
PY ?= python
WORKERS ?= 0
SEED ?= 0
R ?= reports
# evaluate errors and evaluate accuracy share their fitted predictions through this folder
CACHE ?= .cache/predictions

.PHONY: install test lint bench reproduce scale params clean

install:
	$(PY) -m pip install -e '.[dev]' -c constraints.txt

test:
	$(PY) -m pytest -n 2 --dist loadfile

lint:
	$(PY) -m ruff check toolgrasp_cli tests benchmarks
	$(PY) -m ruff format --check toolgrasp_cli tests benchmarks
	$(PY) -m mypy toolgrasp_cli

bench:
	$(PY) benchmarks/run.py --out benchmarks/results.json

# The paper's analyses from real simulated physics, end to end; writes $(R)/REPORT.md. The plans
# are made with the paper's GP and, beside it, with the recommended et_box on the same D1.
# An interrupted run resumes: collection skips the trials already stored.
reproduce:
	toolgrasp collect d1 --out datasets/d1.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp collect d2 --out datasets/d2.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp train datasets/d1.mcap --kind gp --out models/gp-d1.skops --seed $(SEED)
	toolgrasp train datasets/d1.mcap --kind linear --out models/lr-d1.skops --seed $(SEED)
	toolgrasp train datasets/d1.mcap --kind et_box --out models/et_box-d1.skops --seed $(SEED)
	toolgrasp evaluate dataset datasets/d1.mcap --out-dir $(R)/dataset
	toolgrasp evaluate errors --train datasets/d1.mcap --test datasets/d2.mcap --out-dir $(R)/errors --seed $(SEED) --cache-dir $(CACHE)
	toolgrasp evaluate accuracy --train datasets/d1.mcap --test datasets/d2.mcap --observed-state --out-dir $(R)/accuracy --seed $(SEED) --cache-dir $(CACHE)
	toolgrasp evaluate plans --model models/gp-d1.skops --d1 datasets/d1.mcap --out-dir $(R)/planning --seed $(SEED)
	toolgrasp evaluate plans --model models/et_box-d1.skops --d1 datasets/d1.mcap --out-dir $(R)/planning-et_box --seed $(SEED)
	toolgrasp evaluate world --out-dir $(R)/world
	toolgrasp evaluate rescue --model models/gp-d1.skops --n 50 --out-dir $(R)/rescue --seed $(SEED) --workers $(WORKERS)
	toolgrasp report $(R)

# Beyond the paper: 10,000 trials at random configurations (resumes what is there), the
# recommended model trained on them, all kinds compared on 2,000 held-out random trials, the
# rescue benchmark with it (the paper's u and p_grasp), the paper's D2 plans with it (and D1's
# two-step recovery where make reproduce collected D1), the learning curve, and the spread of
# repeated trials (how much of an outcome its configuration decides: the accuracy ceiling it
# sets for grasp prediction); adds to REPORT.md.
scale:
	toolgrasp collect r10k --out datasets/r10k.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp collect r2k --out datasets/r2k.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp train datasets/r10k.mcap --kind et_box --out models/et_box-r10k.skops --seed $(SEED)
	toolgrasp evaluate accuracy --train datasets/r10k.mcap --test datasets/r2k.mcap --observed-state --out-dir $(R)/scale/accuracy --seed $(SEED) --workers $(WORKERS)
	toolgrasp evaluate rescue --model models/et_box-r10k.skops --n 50 --out-dir $(R)/scale/rescue --seed $(SEED) --workers $(WORKERS)
	toolgrasp evaluate rescue --model models/et_box-r10k.skops --n 50 --metric p_grasp --out-dir $(R)/scale/rescue-p_grasp --seed $(SEED) --workers $(WORKERS)
	toolgrasp evaluate plans --model models/et_box-r10k.skops $(if $(wildcard datasets/d1.mcap),--d1 datasets/d1.mcap,) --out-dir $(R)/scale/planning --seed $(SEED)
	toolgrasp evaluate learning-curve --train datasets/r10k.mcap --test datasets/r2k.mcap --out-dir $(R)/scale/learning-curve --seed $(SEED) --workers $(WORKERS)
	toolgrasp collect spread --out datasets/spread.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp collect spread-no-placement --out datasets/spread-no-placement.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp collect spread-physics --out datasets/spread-physics.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp evaluate spread datasets/spread.mcap datasets/spread-no-placement.mcap datasets/spread-physics.mcap --train datasets/r10k.mcap --grasp-samples 16 --out-dir $(R)/scale/spread --seed $(SEED) --workers $(WORKERS)
	toolgrasp report $(R)

# Beyond the paper: parameterized actions. 10,000 trials with each action's parameters drawn
# over their ranges (resumes what is there), a model on (s, theta_a), what the parameters do,
# the rescue benchmark with the parameterized planner beside the fixed one, and the paper's D2
# plans (and D1's two-step recovery where make reproduce collected D1) with the parameterized
# planner; adds to REPORT.md.
params:
	toolgrasp collect r10k-params --out datasets/r10k-params.mcap --workers $(WORKERS) --seed $(SEED)
	toolgrasp train datasets/r10k-params.mcap --kind et_box --out models/et_box-r10k-params.skops --seed $(SEED)
	toolgrasp evaluate parameters datasets/r10k-params.mcap --out-dir $(R)/params
	toolgrasp evaluate accuracy --train datasets/r10k-params.mcap --kinds et_box --out-dir $(R)/params/accuracy --seed $(SEED)
	toolgrasp evaluate rescue --model models/et_box-r10k-params.skops --n 50 --parameterized --out-dir $(R)/params/rescue --seed $(SEED) --workers $(WORKERS)
	toolgrasp evaluate rescue --model models/et_box-r10k-params.skops --n 50 --parameterized --metric p_grasp --out-dir $(R)/params/rescue-p_grasp --seed $(SEED) --workers $(WORKERS)
	toolgrasp evaluate plans --model models/et_box-r10k-params.skops --parameterized $(if $(wildcard datasets/d1.mcap),--d1 datasets/d1.mcap,) --out-dir $(R)/params/planning --seed $(SEED)
	toolgrasp report $(R)

clean:
	rm -rf datasets/*.mcap datasets/*.parts models/*.skops models/*.json $(R)/* $(CACHE)
