"""Rover-Tower (MAAC `multi_speaker_listener`, FORK engine; spec §3).

Entities (index order): 0-3 rovers (listeners, movable, silent), 4-7 towers (speakers, fixed),
8-13 landmarks (goals). Agents: rovers 0-3 then towers 0-3, all with 5 actions (rovers move,
towers send one of 5 symbols). Tower ``i`` is paired with rover ``L(i)`` (a random
permutation) and has goal landmark ``g(i)`` (drawn with replacement).

Observations: rover ``l`` paired with tower ``i`` [13] = ``[onehot4(i), c_i (5), p_l, v_l]``;
tower ``i`` [8] = ``[onehot4(L(i)), p_{L(i)}, p_{g(i)}]`` (absolute positions). Reward of pair
``i`` (given to tower ``i`` and rover ``L(i)``): ``-q + 10 [q < 0.1725]`` with
``q = |p_{L(i)} - p_{g(i)}|^2`` (a *squared* distance against a length-like threshold).
"""

from __future__ import annotations

import dataclasses

import chex
import flax.struct
import jax
import jax.numpy as jnp

from envs_jax import core
from envs_jax.base import ParticleEnv, as_float, as_int, float_dtype

N_PAIRS = 4
N_LANDMARKS = 6
DIM_C = 5
N_AGENTS = 2 * N_PAIRS
N_ENTITIES = N_AGENTS + N_LANDMARKS
ACCEL = 1.5
MAX_SPEED = 1.0
BONUS_THRESHOLD = (0.075 + 0.04) * 1.5  # compared with the squared distance (0.1725)
BONUS = 10.0


@flax.struct.dataclass
class RoverTowerState:
    """State of one Rover-Tower env.

    pos:  [14, 2] float, positions (rovers 0-3, towers 0-3, landmarks 0-5).
    vel:  [14, 2] float, velocities (only rovers move).
    comm: [8, 5] float, communication state (towers: one-hot symbol; rovers: zeros).
    listener_of_speaker: [4] int32, ``L(i)``: rover paired with tower i (a permutation of 0-3).
    goal_of_speaker:     [4] int32, ``g(i)``: goal landmark (0-5) of tower i's pair.
    t:    [] int32, steps taken in this episode.
    """

    pos: jax.Array
    vel: jax.Array
    comm: jax.Array
    listener_of_speaker: jax.Array
    goal_of_speaker: jax.Array
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class RoverTower(ParticleEnv):
    """Rover-Tower; see the module docstring."""

    name = "rover_tower"
    agent_names = tuple(f"rover_{i}" for i in range(N_PAIRS)) + tuple(
        f"tower_{i}" for i in range(N_PAIRS)
    )
    obs_dims = (13,) * N_PAIRS + (8,) * N_PAIRS
    action_dims = (5,) * N_AGENTS
    default_episode_length = 25
    dim_c = DIM_C
    n_entities = N_ENTITIES

    def state_from_arrays(
        self, pos, vel=None, comm=None, listener_of_speaker=None, goal_of_speaker=None, t=0
    ) -> RoverTowerState:
        """Build a state from plain arrays.

        Args:
          pos: [14, 2] positions (rovers 0-3, towers 0-3, landmarks 0-5).
          vel: [14, 2] velocities (default zeros).
          comm: [8, 5] communication state (default zeros).
          listener_of_speaker: [4] int, a permutation of 0-3 (rover of each tower).
          goal_of_speaker: [4] int in 0-5 (goal landmark of each tower's pair).
          t: int, steps already taken.
        """
        return RoverTowerState(
            pos=as_float(pos, (N_ENTITIES, 2), "pos", self.name),
            vel=as_float(vel, (N_ENTITIES, 2), "vel", self.name, default_zero=True),
            comm=as_float(comm, (N_AGENTS, DIM_C), "comm", self.name, default_zero=True),
            listener_of_speaker=as_int(
                listener_of_speaker, (N_PAIRS,), "listener_of_speaker", self.name
            ),
            goal_of_speaker=as_int(goal_of_speaker, (N_PAIRS,), "goal_of_speaker", self.name),
            t=as_int(t, (), "t", self.name),
        )

    def _reset_state(self, key) -> RoverTowerState:
        dtype = float_dtype()
        u = core.key_uniform(key, 2 * N_PAIRS + 2 * N_ENTITIES, dtype)
        perm = core.ranks(u[:N_PAIRS])  # uniform random permutation
        goals = core.discrete(u[N_PAIRS : 2 * N_PAIRS], N_LANDMARKS)  # with replacement
        pos = (-1.0 + 2.0 * u[2 * N_PAIRS :]).reshape(N_ENTITIES, 2)
        return RoverTowerState(
            pos=pos,
            vel=jnp.zeros((N_ENTITIES, 2), dtype),
            comm=jnp.zeros((N_AGENTS, DIM_C), dtype),
            listener_of_speaker=perm,
            goal_of_speaker=goals,
            t=jnp.zeros((), jnp.int32),
        )

    @staticmethod
    def _paired(state: RoverTowerState):
        """Gather by pairing with unrolled selects (cheap, fusible on CPU).

        Returns:
          p_pair [4, 2] (position of tower i's rover), p_goal [4, 2] (its goal landmark),
          and the pairing mask ``hit[l][i] = [L(i) == l]`` as a list over rovers of [4] bools.
        """
        lis, goal = state.listener_of_speaker, state.goal_of_speaker
        p_rover = state.pos[:N_PAIRS]
        p_lm = state.pos[N_AGENTS:]
        hit = [lis == l for l in range(N_PAIRS)]  # hit[l]: [4 towers]
        p_pair = sum(jnp.where(hit[l][:, None], p_rover[l], 0.0) for l in range(N_PAIRS))
        p_goal = sum(
            jnp.where((goal == k)[:, None], p_lm[k], 0.0) for k in range(N_LANDMARKS)
        )
        return p_pair, p_goal, hit

    def observe(self, state: RoverTowerState) -> jax.Array:
        """Observations [8, 13] (tower rows zero-padded from 8)."""
        chex.assert_shape(state.pos, (N_ENTITIES, 2))
        dtype = state.pos.dtype
        p_pair, p_goal, hit = self._paired(state)
        c_tower = state.comm[N_PAIRS:]
        rows = []
        for l in range(N_PAIRS):  # rover l: its tower's one-hot and that tower's symbol
            c_seen = sum(jnp.where(hit[l][i], c_tower[i], 0.0) for i in range(N_PAIRS))
            rows.append(jnp.concatenate([hit[l].astype(dtype), c_seen]))
        rovers = jnp.concatenate(
            [jnp.stack(rows), state.pos[:N_PAIRS], state.vel[:N_PAIRS]], axis=1
        )
        pair = core.one_hot(state.listener_of_speaker, N_PAIRS, dtype)
        towers = jnp.concatenate([pair, p_pair, p_goal], axis=1)
        return self._pad([rovers, towers])

    def rewards(self, state: RoverTowerState) -> jax.Array:
        """[8] rewards: pair reward ``R_i`` to tower i and to rover L(i)."""
        dtype = state.pos.dtype
        p_pair, p_goal, hit = self._paired(state)
        diff = p_pair - p_goal
        q = diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1]
        r_pair = -q + jnp.where(q < BONUS_THRESHOLD, BONUS, 0.0).astype(dtype)  # [4]
        r_rover = jnp.stack(
            [sum(jnp.where(hit[l][i], r_pair[i], 0.0) for i in range(N_PAIRS))
             for l in range(N_PAIRS)]
        )
        return jnp.concatenate([r_rover, r_pair])

    def _step(self, key, state: RoverTowerState, actions):
        dtype = state.pos.dtype
        force = core.action_force(actions[:N_PAIRS], 1.0, ACCEL, dtype)
        p, v = core.integrate(state.pos[:N_PAIRS], state.vel[:N_PAIRS], force, 1.0, MAX_SPEED)
        pos = jnp.concatenate([p, state.pos[N_PAIRS:]])
        vel = jnp.concatenate([v, state.vel[N_PAIRS:]])
        comm = jnp.concatenate(
            [jnp.zeros((N_PAIRS, DIM_C), dtype), core.one_hot(actions[N_PAIRS:], DIM_C, dtype)]
        )
        state = state.replace(pos=pos, vel=vel, comm=comm)
        return self.observe(state), state, self.rewards(state)
