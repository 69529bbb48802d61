# c2e-jax: every target installs what it needs first (idempotent).
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
ENV     ?= co_comm
EPISODES ?= 3000
SEEDS   ?= 5

.PHONY: install test lint bench train sweep clean

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e ".[dev,bench]"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(VPY) -m pytest tests

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(VPY) -m experiments.bench

train: $(STAMP)
	$(VPY) -m c2e_jax.train env=co_comm episodes=600 seeds=1 out=runs/make_train

sweep: $(STAMP)
	$(VPY) -m experiments.sweep env=$(ENV) episodes=$(EPISODES) seeds=$(SEEDS) out=runs/sweep_$(ENV)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
