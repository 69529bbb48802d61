"""Static-shape circular replay buffer of joint transitions (one per seed), pure JAX.

Layout (capacity C, agents N, padded obs dim D):
  obs      [C, N, D] float32     next_obs [C, N, D] float32 (true o_{t+1}, before any reset)
  actions  [C, N]    int32       rewards  [C, N]    float32 (raw)
Dones are not stored: MAAC's episodes end only by the time limit, which is not terminal, so
every stored `done` would be 0 (spec §5.2); `sample` returns zeros.

Bytes per transition = 4 * (2*N*D + 2*N); see `bytes_per_transition` and docs/training.md.
"""

from __future__ import annotations

import chex
import flax.struct
import jax
import jax.numpy as jnp

from c2e_jax.types import Batch


@flax.struct.dataclass
class ReplayBuffer:
    obs: jax.Array       # [C, N, D] float32
    actions: jax.Array   # [C, N] int32
    rewards: jax.Array   # [C, N] float32
    next_obs: jax.Array  # [C, N, D] float32
    ptr: jax.Array       # [] int32, next write position
    size: jax.Array      # [] int32, filled entries (<= C)

    @property
    def capacity(self) -> int:
        return self.obs.shape[-3]


def bytes_per_transition(num_agents: int, obs_dim: int) -> int:
    """Bytes one joint transition occupies in the buffer (float32 obs/next_obs/rewards,
    int32 actions)."""
    return 4 * (2 * num_agents * obs_dim + 2 * num_agents)


def init(capacity: int, num_agents: int, obs_dim: int) -> ReplayBuffer:
    """An empty buffer of `capacity` joint transitions."""
    z = jnp.zeros
    return ReplayBuffer(
        obs=z((capacity, num_agents, obs_dim), jnp.float32),
        actions=z((capacity, num_agents), jnp.int32),
        rewards=z((capacity, num_agents), jnp.float32),
        next_obs=z((capacity, num_agents, obs_dim), jnp.float32),
        ptr=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def add(buf: ReplayBuffer, obs, actions, rewards, next_obs) -> ReplayBuffer:
    """Append E transitions FIFO: obs/next_obs [E, N, D], actions [E, N], rewards [E, N]."""
    E = obs.shape[0]
    C = buf.capacity
    chex.assert_equal_shape([obs, next_obs])
    chex.assert_shape([actions, rewards], (E, buf.actions.shape[-1]))
    idx = (buf.ptr + jnp.arange(E, dtype=jnp.int32)) % C
    return buf.replace(
        obs=buf.obs.at[idx].set(obs.astype(jnp.float32)),
        actions=buf.actions.at[idx].set(actions.astype(jnp.int32)),
        rewards=buf.rewards.at[idx].set(rewards.astype(jnp.float32)),
        next_obs=buf.next_obs.at[idx].set(next_obs.astype(jnp.float32)),
        ptr=((buf.ptr + E) % C).astype(jnp.int32),
        size=jnp.minimum(buf.size + E, C).astype(jnp.int32),
    )


@flax.struct.dataclass
class RewardStats:
    """Whole-buffer reward statistics: per agent ``mean``/``std`` [N] and of the team reward
    r_tot = sum_i r_i, ``team_mean``/``team_std`` [] (population std, no epsilon)."""

    mean: jax.Array
    std: jax.Array
    team_mean: jax.Array
    team_std: jax.Array


def reward_stats(buf: ReplayBuffer) -> RewardStats:
    """Mean and population std (ddof 0) of every filled reward, per agent and of the team sum.

    Two-pass over the whole static buffer with a fill mask (spec §5.3: MAAC standardises
    with the statistics of every filled entry; baselines §1.4: the team-reward methods use
    the statistics of r_tot itself). No epsilon is added here.
    """
    fill = jnp.arange(buf.capacity) < buf.size                           # [C]
    n = jnp.maximum(buf.size, 1).astype(jnp.float32)

    def stats(x):  # x [C, ...] -> mean, std over the filled rows
        m = fill.reshape((-1,) + (1,) * (x.ndim - 1))
        mean = jnp.sum(jnp.where(m, x, 0.0), axis=0) / n
        var = jnp.sum(jnp.where(m, (x - mean) ** 2, 0.0), axis=0) / n
        return mean, jnp.sqrt(var)

    mean, std = stats(buf.rewards)
    team_mean, team_std = stats(jnp.sum(buf.rewards, axis=-1))
    return RewardStats(mean=mean, std=std, team_mean=team_mean, team_std=team_std)


def sample(buf: ReplayBuffer, key: jax.Array, batch_size: int,
           stats: RewardStats | None = None) -> Batch:
    """Uniform sample with replacement over the filled entries (MAAC `utils/buffer.py`).

    Returns a `Batch` with obs [B, N, D], raw rewards and the buffer's reward statistics
    (`stats` = precomputed `reward_stats(buf)`, reused over one update cycle).
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buf.size, 1))
    st = reward_stats(buf) if stats is None else stats
    return Batch(
        obs=buf.obs[idx],
        actions=buf.actions[idx],
        rewards=buf.rewards[idx],
        next_obs=buf.next_obs[idx],
        dones=jnp.zeros(buf.actions[idx].shape, jnp.float32),
        reward_mean=st.mean,
        reward_std=st.std,
        team_reward_mean=st.team_mean,
        team_reward_std=st.team_std,
    )
