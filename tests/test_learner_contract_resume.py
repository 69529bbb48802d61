"""The learner contract, second half (its own module so that the suite's two workers can run
the halves side by side): a run stopped after two chunks and resumed ends bitwise equal
(every leaf, metrics.csv) to the uninterrupted one, its run directory has its files, and
`c2e_jax.evaluate` restores it through the registry. The cases and the tiny config are
tests/contract_cases.py, the fixtures tests/conftest.py's.
"""

from __future__ import annotations

import pytest
import trainer_checks
from contract_cases import CASES, RESUME_EXTRA, tiny_argv

pytestmark = pytest.mark.e2e


@pytest.mark.parametrize("contract_algo", CASES, indirect=True)
def test_resume_is_exact_and_the_run_evaluates(contract_algo, tmp_path):
    algo, learner = contract_algo
    s = trainer_checks.check_resume_exact(
        tiny_argv(algo, learner, "seeds=2", "episodes=36", *RESUME_EXTRA.get(algo, ())),
        tmp_path, stop_after=2)
    assert int(s.updates) > 0
    trainer_checks.run_dir_files_ok(tmp_path / "full")
    trainer_checks.check_evaluates(tmp_path / "full")
