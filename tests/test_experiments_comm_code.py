"""`experiments.comm_code`: the Co-Comm speaker's code and the listener's per-goal reward.

The pure functions against hand-computed values; the CLI's bad-input errors. The tool's run
over a real checkpoint is checked in tests/test_algo_maddpg.py, on the run that test trains.
"""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from c2e_jax.train.config import ConfigError
from experiments import comm_code


def _episodes(code, reps=4, steps=5):
    """goals [3 * reps] (each goal equally often) and symbols [steps, E] = code[goal]."""
    goals = np.tile(np.arange(3), reps)
    return goals, np.broadcast_to(np.asarray(code)[goals][None], (steps, goals.size))


@pytest.mark.parametrize("code, bits", [
    ([2, 0, 1], math.log2(3)),                                   # a complete code
    ([1, 1, 0], math.log2(3) - 2 / 3),                           # goals 0 and 1 merged: H(2/3, 1/3)
    ([2, 2, 2], 0.0),                                            # a constant symbol
])
def test_speaker_code_information(code, bits):
    goals, symbols = _episodes(code)
    res = comm_code.speaker_code(goals, symbols)
    assert res["mi_bits"] == pytest.approx(bits, abs=1e-12)
    expect = np.zeros((3, 3))
    expect[np.arange(3), code] = 1.0
    np.testing.assert_array_equal(res["channel"], expect)


def test_speaker_code_mixed_symbols_and_missing_goal():
    """A speaker that says symbol 0 or 1 half the time each for goal 0, and symbol 2 for goal 1;
    goal 2 never drawn: its channel row is zeros; I = H(goal) = 1 bit (the goals are 50/50 and
    the symbols tell them apart)."""
    goals = np.array([0, 1])
    symbols = np.array([[0, 2], [1, 2]])
    res = comm_code.speaker_code(goals, symbols)
    np.testing.assert_allclose(res["channel"], [[0.5, 0.5, 0], [0, 0, 1], [0, 0, 0]])
    assert res["mi_bits"] == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(ValueError, match=r"goals \[E\] and symbols \[T, E\]"):
        comm_code.speaker_code(goals, symbols[:, :1])


def test_per_goal_reward():
    goals = np.array([0, 2, 0])
    rewards = np.zeros((2, 3, 2))
    rewards[:, 0] = -1.0
    rewards[:, 1] = -0.5
    rewards[:, 2] = -3.0
    out = comm_code.per_goal_reward(goals, rewards)
    np.testing.assert_allclose(out[[0, 2]], [-2.0, -0.5])
    assert np.isnan(out[1])


def test_cli_bad_input(capsys, tmp_path, monkeypatch):
    assert comm_code.main(["--help"]) == 0
    assert "episodes   = 300" in capsys.readouterr().out
    assert comm_code.main(["runs=x"]) == 2
    assert "unknown key 'runs'" in capsys.readouterr().err
    assert comm_code.main([]) == 2
    assert "run: required" in capsys.readouterr().err
    assert comm_code.main([f"run={tmp_path}", "episodes=0"]) == 2
    assert "episodes=0: must be >= 1" in capsys.readouterr().err
    assert comm_code.main([f"run={tmp_path}"]) == 2                  # no run directory there
    assert capsys.readouterr().err.startswith("error: ")
    import c2e_jax.evaluate as ev
    fake = types.SimpleNamespace(env=types.SimpleNamespace(name="rover_tower"))
    monkeypatch.setattr(ev, "load_run", lambda run_dir, step: (fake, None, 0))
    with pytest.raises(ConfigError, match="accepted: a co_comm run"):
        comm_code.analyse(str(tmp_path))
