"""The learner contract, checked for every learner behind the registry (`algos.learners()`)
and for a fake one registered here: a learner registered tomorrow gets these tests for free.

Through the trainer, on a tiny Co-Comm config (10-step episodes, 4 envs, 16-wide networks,
batch 64, 240-transition buffers; the first update cycle in the third iteration):

* vmapped seeds equal the same seeds run alone (float32 tolerances of `trainer_checks`), and
  one program run twice from the same seed is bitwise identical;
* a run stopped after two chunks and resumed ends bitwise equal (every leaf, metrics.csv) to
  the uninterrupted one, and its run directory has its files;
* `c2e_jax.evaluate` restores the finished run through the registry: finite greedy and
  exploring returns.

Learner-specific checks (probe games, references, learning) stay in each `test_algo_*` file.
"""

from __future__ import annotations

import numpy as np
import pytest
import train_fakes
import trainer_checks

from c2e_jax import algos
from c2e_jax.train.cli import learner_fields
from experiments.run import BUDGETS

pytestmark = pytest.mark.e2e  # end to end: left out of make test-fast (docs/testing.md)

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


@pytest.fixture
def fake_registered(monkeypatch):
    """A fake learner registered under FAKE_NAME for the test (the registry restored after)."""
    reg = dict(algos.registry())
    reg[FAKE_NAME] = algos.Algo(FAKE_NAME, train_fakes.LEARNER, {}, "contract-test fake")
    monkeypatch.setattr(algos, "_REGISTRY", reg)
    return train_fakes.LEARNER


CASES = [pytest.param(representative(lr), id=lr.name) for lr in algos.learners()]
CASES.append(pytest.param(FAKE_NAME, id="fake"))
# a second reading of one learner: pymarl's recurrent agent on whole episodes (batch 4 of
# the 10-step episodes; the resume case's 12-episode buffer wraps, so the sampler skips the
# block being overwritten)
CASES.append(pytest.param("qmix_pymarl", id="qmix_pymarl"))
EXTRA = {"qmix_pymarl": {"batch_size": 4, "rnn_hidden": 16}}  # learner fields
RESUME_EXTRA = {"qmix_pymarl": ["buffer_episodes=12"]}


@pytest.fixture
def contract_algo(request, fake_registered):
    return request.param, algos.get(request.param).learner


def test_a_registered_learner_is_picked_up(fake_registered):
    """`learners()` (what CASES is built from) lists a learner as soon as it is registered."""
    assert fake_registered in algos.learners()
    assert representative(fake_registered) == FAKE_NAME


@pytest.mark.parametrize("contract_algo", CASES, indirect=True)
def test_vmapped_equals_single_and_same_seed_is_bitwise(contract_algo):
    algo, learner = contract_algo
    logs = trainer_checks.check_vmapped_matches_single(
        tiny_argv(algo, learner, "seeds=2", "seed=3", "episodes=12"))
    assert np.isfinite(logs["metrics"][2]).all()  # the update cycle of the third iteration


@pytest.mark.parametrize("contract_algo", CASES, indirect=True)
def test_resume_is_exact_and_the_run_evaluates(contract_algo, tmp_path):
    algo, learner = contract_algo
    s = trainer_checks.check_resume_exact(
        tiny_argv(algo, learner, "seeds=2", "episodes=36", *RESUME_EXTRA.get(algo, ())),
        tmp_path, stop_after=2)
    assert int(s.updates) > 0
    trainer_checks.run_dir_files_ok(tmp_path / "full")
    trainer_checks.check_evaluates(tmp_path / "full")
