"""The cases and the tiny config of the learner contract (tests/test_learner_contract*.py;
its fixtures `fake_registered` and `contract_algo` live in tests/conftest.py)."""

from __future__ import annotations

import pytest

from c2e_jax import algos
from c2e_jax.train.cli import learner_fields
from experiments.run import BUDGETS

TINY = ["env=co_comm", "episode_length=10", "n_envs=4", "chunk_episodes=12",
        "buffer_capacity=240", "progress=false"]
FAKE_NAME = "contract_fake"


def representative(learner) -> str:
    """The first registry name whose entry is ``learner`` (its presets then apply)."""
    return next(n for n, e in algos.registry().items() if e.learner is learner)


# small periodic intervals, so that the resumed stretch crosses them (a hard target copy every
# 5 gradient steps: 12 steps in the run, 8 before the stop)
INTERVALS = {"target_update_interval": "5"}


def tiny_argv(algo: str, learner, *extra: str) -> list[str]:
    """TINY plus the smoke budget's small network sizes and `INTERVALS`, for the fields this
    learner has."""
    names = set(learner_fields(learner.config_cls))
    small = {**BUDGETS["smoke"]["learner"], **INTERVALS, **EXTRA.get(algo, {})}
    sizes = [f"algo.{k}={v}" for k, v in small.items() if k in names]
    return [*TINY, f"algo={algo}", *sizes, *extra]


CASES = [pytest.param(representative(lr), id=lr.name) for lr in algos.learners()]
CASES.append(pytest.param(FAKE_NAME, id="fake"))
# a second reading of one learner: pymarl's recurrent agent on whole episodes (batch 4 of
# the 10-step episodes; the resume case's 12-episode buffer wraps, so the sampler skips the
# block being overwritten)
CASES.append(pytest.param("qmix_pymarl", id="qmix_pymarl"))
EXTRA = {"qmix_pymarl": {"batch_size": 4, "rnn_hidden": 16}}  # learner fields
RESUME_EXTRA = {"qmix_pymarl": ["buffer_episodes=12"]}
