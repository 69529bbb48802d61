"""The learner contract, checked for every learner behind the registry (`algos.learners()`)
and for a fake one registered here: a learner registered tomorrow gets these tests for free.

Through the trainer, on a tiny Co-Comm config (10-step episodes, 4 envs, 16-wide networks,
batch 64, 240-transition buffers; the first update cycle in the third iteration):

* vmapped seeds equal the same seeds run alone (float32 tolerances of `trainer_checks`), and
  one program run twice from the same seed is bitwise identical;
* (tests/test_learner_contract_resume.py) a run stopped after two chunks and resumed ends
  bitwise equal (every leaf, metrics.csv) to the uninterrupted one, and its run directory
  has its files; `c2e_jax.evaluate` restores the finished run through the registry: finite
  greedy and exploring returns.

Learner-specific checks (probe games, references, learning) stay in each `test_algo_*` file.
"""

from __future__ import annotations

import numpy as np
import pytest
import trainer_checks
from contract_cases import CASES, FAKE_NAME, representative, tiny_argv

from c2e_jax import algos

pytestmark = pytest.mark.e2e  # end to end: left out of make test-fast (docs/testing.md)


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
