"""IQL, VDN, QMIX and MMD-MIX through the real trainer (`tests/trainer_checks.py`).

Per learner, three checks share one compiled seeds=2 program (same learner config, env,
n_envs, capacity and chunk length; ``buffer_capacity=3000`` fixes the capacity for every run
length), so each learner compiles only that program and the seeds=1 one (the trainer's own
part of a program, env and buffer, is most of its compile time):

* `check_vmapped_matches_single`: the seeds=2 program against seeds=1 per seed (rollouts
  before the first update to rtol 1e-5, the first updating iteration's metrics to rtol 2e-3,
  see trainer_checks), and seeds=1 twice bitwise;
* `check_resume_exact`: 120 episodes stopped after 1 of 2 chunks (13 update cycles; the
  hard target copy, every 20 gradient steps here, has happened twice) and resumed: every
  leaf of the final state bitwise equal to the uninterrupted run's; then `c2e_jax.evaluate`
  on it (greedy and stochastic modes; IQL and MMD-MIX, whose `act` differ in the particle
  mean, the others share IQL's);
* `check_beats_random` on Co-Comm: 360 episodes, 2 seeds, hidden [64, 64], batch 256, a
  3 000-transition buffer. The epsilon anneal is shortened to ``algo.epsilon_anneal=5000``
  transitions (200 episodes at 12 envs; the default 50 000 would be 2 000 episodes, longer
  than the run). Measured at this budget: r_avg about -0.61 (IQL, VDN), -0.65 (MMD-MIX),
  -0.68 (QMIX) against uniform random play at -1.63. Stated margin: the mean over seeds of
  the final-10% r_avg must be >= 0.5 per step above uniform random play measured in the
  same test, and every seed above random.
  The runs are epsilon-greedy at epsilon = 0.05, i.e. measured on exploring rollouts, as the
  spec (§1.4) asks.
"""

from __future__ import annotations

import numpy as np
import pytest
import trainer_checks

MARGIN = 0.5
BASE = ["env=co_comm", "seeds=2", "seed=3", "chunk_episodes=60", "buffer_capacity=3000",
        "algo.hidden=[64,64]", "algo.batch_size=256",
        "algo.epsilon_anneal=5000", "algo.target_update_interval=20"]
NAMES = ["iql", "vdn", "qmix", "mmd_mix"]


def argv(name: str, episodes: int, quiet: bool = True) -> list[str]:
    return (BASE + [f"algo={name}", f"episodes={episodes}"]
            + (["progress=false"] if quiet else []))


@pytest.mark.parametrize("name", NAMES)
def test_vmapped_seeds_match_single_seeds(name):
    logs = trainer_checks.check_vmapped_matches_single(argv(name, 360), n_iters=5)
    assert np.isfinite(logs["metrics"]).all()            # an update in every iteration


@pytest.mark.parametrize("name", NAMES)
def test_resume_is_exact_and_evaluates(name, tmp_path):
    s = trainer_checks.check_resume_exact(argv(name, 120), tmp_path, stop_after=1)
    assert int(s.runs.learner.step[0]) == int(s.updates) > 20
    trainer_checks.run_dir_files_ok(tmp_path / "full")
    if name in ("iql", "mmd_mix"):      # the scalar and the particle utilities of `act`
        trainer_checks.check_evaluates(tmp_path / "full", episodes=4)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_beats_random_on_co_comm(name, tmp_path):
    summary = trainer_checks.check_beats_random(argv(name, 360, quiet=False), tmp_path,
                                                 MARGIN)
    assert summary["episodes_done"] == 360
