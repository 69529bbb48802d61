# c2e-jax: every target installs what it needs first (idempotent): training needs only the
# package (jax, flax, optax, ...); the tests add the dev, tensorboard and jaxmarl extras; the benchmark
# adds the bench extra (jaxmarl, mpe2: the reference environments it times against).
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
CORE    := $(VENV)/.installed-core
STAMP   := $(VENV)/.installed-dev
BENCHSTAMP := $(VENV)/.installed-bench
ENV     ?= co_comm
EPISODES ?= 3000
SEEDS   ?= 5

.PHONY: install test test-fast test-portable lint bench train sweep clean table2 table3 fig5 fig6 fig7 report

$(CORE): pyproject.toml
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e .
	touch $(CORE)

$(STAMP): $(CORE)
	$(VPY) -m pip install -q -e ".[dev,tensorboard,jaxmarl]"
	touch $(STAMP)

$(BENCHSTAMP): $(STAMP)
	$(VPY) -m pip install -q -e ".[dev,bench,tensorboard,jaxmarl]"
	touch $(BENCHSTAMP)

install: $(STAMP)

# two pytest workers (pytest-xdist), whole modules per worker so that a module's compiled
# programs are shared by its tests; --durations lists the slowest tests at the end
test: $(STAMP)
	$(VPY) -m pytest tests -n 2 --dist loadfile --durations=15

# the edit-test loop: the suite without the learning (slow) and end-to-end (e2e) tests
# (docs/testing.md); make test runs everything
test-fast: $(STAMP)
	$(VPY) -m pytest tests -n 2 --dist loadfile -m "not slow and not e2e"

# the whole suite twice more: at XLA's default optimisation level with its CPU code generation
# capped at AVX2, then at level 0 (as make test, tests/conftest.py) capped at SSE4.2. Results
# must depend neither on the instruction set nor on the optimisation level (tolerances that
# hold on any x86-64 CPU, docs/testing.md)
test-portable: $(STAMP)
	C2E_TEST_XLA_OPT=default XLA_FLAGS="$(XLA_FLAGS) --xla_cpu_max_isa=AVX2" $(VPY) -m pytest tests
	XLA_FLAGS="$(XLA_FLAGS) --xla_cpu_max_isa=SSE4_2" $(VPY) -m pytest tests

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(BENCHSTAMP)
	$(VPY) -m experiments.bench

train: $(CORE)
	$(VPY) -m c2e_jax.train env=co_comm episodes=600 seeds=1 out=runs/make_train

sweep: $(STAMP)
	$(VPY) -m experiments.sweep env=$(ENV) episodes=$(EPISODES) seeds=$(SEEDS) out=runs/sweep_$(ENV)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

# ---- the paper's experiments as resumable campaigns (docs/experiments.md) ------------------
# make table2 BUDGET=cpu; make report; re-running a target resumes / skips finished cells.
BUDGET   ?= cpu
CAMPAIGN ?= runs/campaign_$(BUDGET)
EXP_ARGS ?=

table2: $(STAMP)
	$(VPY) -m experiments.run table2 budget=$(BUDGET) out=$(CAMPAIGN) $(EXP_ARGS)

table3: $(STAMP)
	$(VPY) -m experiments.run table3 budget=$(BUDGET) out=$(CAMPAIGN) $(EXP_ARGS)

fig5: $(STAMP)
	$(VPY) -m experiments.run fig5 budget=$(BUDGET) out=$(CAMPAIGN) $(EXP_ARGS)

fig6: $(STAMP)
	$(VPY) -m experiments.run fig6 budget=$(BUDGET) out=$(CAMPAIGN) $(EXP_ARGS)

fig7: $(STAMP)
	$(VPY) -m experiments.run fig7 budget=$(BUDGET) out=$(CAMPAIGN) $(EXP_ARGS)

report: $(STAMP)
	$(VPY) -m experiments.report $(CAMPAIGN)
