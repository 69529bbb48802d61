"""Cooperative Communication (`simple_speaker_listener`, FORK semantics; spec §2).

Entities (index order): 0 speaker, 1 listener, 2-4 landmarks. Agents: speaker (3 actions,
its symbol), listener (5 move actions). Observations: speaker [3] = goal colour; listener [11] =
``[v_l, p_L0 - p_l, p_L1 - p_l, p_L2 - p_l, c_speaker]``. Both agents get ``-|p_l - p_goal|^2``.
"""

from __future__ import annotations

import dataclasses

import chex
import flax.struct
import jax
import jax.numpy as jnp

from envs_jax import core
from envs_jax.base import ParticleEnv, as_float, as_int, float_dtype

N_LANDMARKS = 3
DIM_C = 3
N_ENTITIES = 2 + N_LANDMARKS
SPEAKER, LISTENER = 0, 1


@flax.struct.dataclass
class CoCommState:
    """State of one Co-Comm env.

    pos:  [5, 2] float, entity positions (speaker, listener, landmarks 0-2).
    vel:  [5, 2] float, entity velocities (only the listener's is ever non-zero).
    comm: [2, 3] float, communication state (speaker: one-hot symbol; listener: zeros).
    goal: [] int32, index of the goal landmark (0-2).
    t:    [] int32, steps taken in this episode.
    """

    pos: jax.Array
    vel: jax.Array
    comm: jax.Array
    goal: jax.Array
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class CoComm(ParticleEnv):
    """Cooperative Communication; see the module docstring."""

    name = "co_comm"
    agent_names = ("speaker_0", "listener_0")
    obs_dims = (3, 11)
    action_dims = (DIM_C, 5)
    default_episode_length = 25
    dim_c = DIM_C
    n_entities = N_ENTITIES

    def state_from_arrays(self, pos, vel=None, comm=None, goal=None, t=0) -> CoCommState:
        """Build a state from plain arrays.

        Args:
          pos: [5, 2] entity positions (speaker, listener, landmarks 0-2).
          vel: [5, 2] velocities (default zeros).
          comm: [2, 3] communication state (default zeros).
          goal: int in {0, 1, 2}, the goal landmark.
          t: int, steps already taken.
        """
        return CoCommState(
            pos=as_float(pos, (N_ENTITIES, 2), "pos", self.name),
            vel=as_float(vel, (N_ENTITIES, 2), "vel", self.name, default_zero=True),
            comm=as_float(comm, (2, DIM_C), "comm", self.name, default_zero=True),
            goal=as_int(goal, (), "goal", self.name),
            t=as_int(t, (), "t", self.name),
        )

    def _reset_state(self, key) -> CoCommState:
        dtype = float_dtype()
        u = core.key_uniform(key, 1 + 2 * N_ENTITIES, dtype)
        goal = core.discrete(u[0], N_LANDMARKS)
        pos = (-1.0 + 2.0 * u[1:]).reshape(N_ENTITIES, 2)
        return CoCommState(
            pos=pos,
            vel=jnp.zeros((N_ENTITIES, 2), dtype),
            comm=jnp.zeros((2, DIM_C), dtype),
            goal=goal,
            t=jnp.zeros((), jnp.int32),
        )

    def observe(self, state: CoCommState) -> jax.Array:
        """Observations [2, 11] of a state (speaker row zero-padded from 3)."""
        chex.assert_shape(state.pos, (N_ENTITIES, 2))
        dtype = state.pos.dtype
        hot = jnp.arange(N_LANDMARKS) == state.goal
        speaker = jnp.where(hot, 0.65, 0.15).astype(dtype)
        p_l = state.pos[LISTENER]
        rel = (state.pos[2:] - p_l[None, :]).reshape(-1)
        listener = jnp.concatenate([state.vel[LISTENER], rel, state.comm[SPEAKER]])
        pad = jnp.zeros((self.max_obs_dim - 3,), dtype)
        return jnp.stack([jnp.concatenate([speaker, pad]), listener])

    def rewards(self, state: CoCommState) -> jax.Array:
        """[2] rewards ``-|p_listener - p_goal|^2`` for both agents."""
        hot = (jnp.arange(N_LANDMARKS) == state.goal).astype(state.pos.dtype)
        p_goal = jnp.sum(hot[:, None] * state.pos[2:], axis=0)
        diff = state.pos[LISTENER] - p_goal
        r = -(diff[0] * diff[0] + diff[1] * diff[1])
        return jnp.stack([r, r])

    def _step(self, key, state: CoCommState, actions):
        dtype = state.pos.dtype
        force = core.action_force(actions[LISTENER][None], 1.0, None, dtype)
        p, v = core.integrate(
            state.pos[LISTENER][None], state.vel[LISTENER][None], force, 1.0, None
        )
        pos = state.pos.at[LISTENER].set(p[0])
        vel = state.vel.at[LISTENER].set(v[0])
        comm = jnp.stack(
            [core.one_hot(actions[SPEAKER], DIM_C, dtype), jnp.zeros((DIM_C,), dtype)]
        )
        state = state.replace(pos=pos, vel=vel, comm=comm)
        return self.observe(state), state, self.rewards(state)
