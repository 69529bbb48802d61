"""Learning test: C2E-MARL on Co-Comm beats a uniform random policy within a CI budget.

Budget: 600 episodes (50 iterations of 12 envs, ~590 updates), 2 vmapped seeds, networks
of width 64, K = 2, batch 256, InfoNCE over 64 samples. Both sides are measured here:
the random policy over 240 episodes of the same env (`trainer_checks.random_policy_reward`:
-1.63 per step), C2E-MARL by summary.json's r_avg (mean over the final 10% of logged
episodes). Stated margin: the mean over seeds must be at least 0.3 per step above random,
and each seed must beat random.
"""

from __future__ import annotations

import numpy as np
import pytest
import trainer_checks

MARGIN = 0.3


@pytest.mark.slow
def test_c2e_beats_random_on_co_comm(tmp_path):
    summary = trainer_checks.check_beats_random(
        ["env=co_comm", "episodes=600", "seeds=2", "chunk_episodes=600",
         "algo.actor_hidden=[64,64]", "algo.encoder_hidden=64", "algo.critic_hidden=64",
         "algo.ensemble_size=2", "algo.batch_size=256", "algo.contrastive_batch=64"],
        tmp_path, MARGIN)
    assert len(summary["points"][0]["per_seed"]) == 2
    assert summary["episodes_done"] == 600 and np.isfinite(summary["r_std"])
