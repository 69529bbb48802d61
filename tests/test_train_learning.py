"""Learning test: C2E-MARL on Co-Comm beats a uniform random policy within a CI budget.

Budget: 600 episodes (50 iterations of 12 envs, ~590 updates), 2 vmapped seeds, networks
of width 64, K = 2, batch 256, InfoNCE over 64 samples. Both sides are measured here:
the random policy over 240 episodes of the same env, C2E-MARL by summary.json's r_avg
(mean over the final 10% of logged episodes). Stated margin: the mean over seeds must be
at least 0.3 per step above random (random is about -2.1 per step, the trained agents
reach about -1.0 to -1.6 at this budget), and each seed must beat random.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_jax
from c2e_jax.train import train
from c2e_jax.train.cli import parse_args

MARGIN = 0.3


def random_policy_reward(env, episodes: int = 240, seed: int = 123) -> float:
    """Mean per-step reward (over agents, steps, episodes) of uniform random actions."""
    T = env.episode_length
    nA = jnp.asarray(env.action_dims)

    def one(key):
        kr, ks = jax.random.split(key)
        obs, st = env.reset(kr)

        def step(st, k):
            ka, ke = jax.random.split(k)
            a = jnp.floor(jax.random.uniform(ka, nA.shape) * nA).astype(jnp.int32)
            _, st, r, _, _ = env.step(ke, st, a)
            return st, r

        _, rs = jax.lax.scan(step, st, jax.random.split(ks, T))
        return rs.mean()

    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    return float(jax.jit(jax.vmap(one))(keys).mean())


@pytest.mark.slow
def test_c2e_beats_random_on_co_comm(tmp_path):
    cfg = parse_args(["env=co_comm", "episodes=600", "seeds=2", "progress=false",
                      "chunk_episodes=600", f"out={tmp_path}",
                      "algo.actor_hidden=[64,64]", "algo.encoder_hidden=64",
                      "algo.critic_hidden=64", "algo.ensemble_size=2",
                      "algo.batch_size=256", "algo.contrastive_batch=64"])
    summary = train(cfg, quiet=True)
    rand = random_policy_reward(envs_jax.make("co_comm"))
    per_seed = [v["r_avg"] for v in summary["points"][0]["per_seed"].values()]
    assert len(per_seed) == 2
    assert summary["r_avg"] >= rand + MARGIN, (summary["r_avg"], rand, per_seed)
    assert all(r > rand for r in per_seed), (per_seed, rand)
    assert summary["episodes_done"] == 600 and np.isfinite(summary["r_std"])
