"""Cooperative Treasure Collection (MAAC `fullobs_collect_treasure`, FORK engine; spec §4).

Entities (index order): 0-5 collectors (m 1, size 0.05), 6-7 deposits (m 2.25, size 0.075),
8-13 treasures (size 0.025, never move, never collide). All 8 agents move (5 actions,
``dv = 0.225`` per step, speed cap 1) and collide with each other (mass-weighted contacts).

Observation of agent ``s`` (collector 86, deposit 84 + 2 zero pad):
``[p_s, v_s, (collectors: onehot2(holding_s)), 7 others sorted by (distance, index) x
[p_o - p_s, v_o, enc_o (4)], 6 treasures sorted by (distance, index) x [p_t - p_s,
onehot2(type_t)]]`` with ``enc`` = ``[0, 0, onehot2(holding)]`` for a collector and
``[onehot2(d), 0, 0]`` for deposit ``d``.

One step: physics -> observations and rewards (with this step's distances and the holdings
from before the step) -> post-step: pick-ups (treasure index order, first free collector
within 0.075 in index order; the treasure goes to (-999, -999)), respawn of the treasures
that were dead before this step (uniform in [-0.95, 0.95]^2, random type), then deliveries
(a holding collector within 0.125 of its deposit drops the treasure).
"""

from __future__ import annotations

import dataclasses

import chex
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from envs_jax import core
from envs_jax.base import ParticleEnv, as_float, as_int, float_dtype

N_COLLECTORS = 6
N_DEPOSITS = 2
N_AGENTS = N_COLLECTORS + N_DEPOSITS
N_TREASURES = 6
N_ENTITIES = N_AGENTS + N_TREASURES
DIM_C = 2
ACCEL = 1.5
MAX_SPEED = 1.0
AGENT_SIZE = np.array([0.05] * N_COLLECTORS + [0.075] * N_DEPOSITS)
AGENT_MASS = np.array([1.0] * N_COLLECTORS + [2.25] * N_DEPOSITS)
TREASURE_SIZE = 0.025
R_COLLECTOR = 0.05 + 0.05  # collector-collector collision distance (0.1)
R_PICK = 0.05 + TREASURE_SIZE  # collector-treasure (0.075)
R_DEPOSIT = 0.05 + 0.075  # collector-deposit (0.125)
DEAD_POS = -999.0
TREASURE_RANGE = 0.95
NO_HOLD = -1


@flax.struct.dataclass
class CoTCState:
    """State of one Co-TC env.

    pos:  [14, 2] float, positions (collectors 0-5, deposits 0-1, treasures 0-5; a treasure
          collected in the previous step sits at (-999, -999)).
    vel:  [14, 2] float, velocities (treasures: zeros).
    comm: [8, 2] float, communication state (always zeros: everyone is silent).
    treasure_type:  [6] int32 in {0, 1}.
    treasure_alive: [6] bool.
    holding: [6] int32, type held by each collector, -1 = nothing.
    t:    [] int32, steps taken in this episode.
    """

    pos: jax.Array
    vel: jax.Array
    comm: jax.Array
    treasure_type: jax.Array
    treasure_alive: jax.Array
    holding: jax.Array
    t: jax.Array


def _exclusive_any(x: jax.Array) -> jax.Array:
    """[K] bool -> [K] bool, ``out[c] = any(x[:c])`` (log-step shifts; no dot, no cumsum)."""
    k = x.shape[0]
    inc = x
    shift = 1
    while shift < k:
        inc = inc | jnp.concatenate([jnp.zeros((shift,), bool), inc[:-shift]])
        shift *= 2
    return jnp.concatenate([jnp.zeros((1,), bool), inc[:-1]])


def _onehot2(x, dtype):
    """[...] int in {-1, 0, 1} -> [..., 2] (zeros for -1)."""
    return core.one_hot(x, 2, dtype)


@dataclasses.dataclass(frozen=True)
class CoTC(ParticleEnv):
    """Cooperative Treasure Collection; see the module docstring."""

    name = "co_tc"
    agent_names = tuple(f"collector_{i}" for i in range(N_COLLECTORS)) + tuple(
        f"deposit_{i}" for i in range(N_DEPOSITS)
    )
    obs_dims = (86,) * N_COLLECTORS + (84,) * N_DEPOSITS
    action_dims = (5,) * N_AGENTS
    default_episode_length = 100
    dim_c = DIM_C
    n_entities = N_ENTITIES

    def state_from_arrays(
        self,
        pos,
        vel=None,
        comm=None,
        treasure_type=None,
        treasure_alive=None,
        holding=None,
        t=0,
    ) -> CoTCState:
        """Build a state from plain arrays.

        Args:
          pos: [14, 2] positions (collectors 0-5, deposits 0-1, treasures 0-5).
          vel: [14, 2] velocities (default zeros).
          comm: [8, 2] communication state (default zeros).
          treasure_type: [6] int in {0, 1}.
          treasure_alive: [6] bool/int (default all alive). A dead treasure should sit at
            (-999, -999), as in the original.
          holding: [6] int in {-1, 0, 1} (default -1: nothing).
          t: int, steps already taken.
        """
        if treasure_alive is None:
            treasure_alive = np.ones(N_TREASURES, bool)
        if holding is None:
            holding = np.full(N_COLLECTORS, NO_HOLD)
        return CoTCState(
            pos=as_float(pos, (N_ENTITIES, 2), "pos", self.name),
            vel=as_float(vel, (N_ENTITIES, 2), "vel", self.name, default_zero=True),
            comm=as_float(comm, (N_AGENTS, DIM_C), "comm", self.name, default_zero=True),
            treasure_type=as_int(treasure_type, (N_TREASURES,), "treasure_type", self.name),
            treasure_alive=as_int(
                treasure_alive, (N_TREASURES,), "treasure_alive", self.name, dtype=jnp.bool_
            ),
            holding=as_int(holding, (N_COLLECTORS,), "holding", self.name),
            t=as_int(t, (), "t", self.name),
        )

    def _reset_state(self, key) -> CoTCState:
        dtype = float_dtype()
        u = core.key_uniform(key, 2 * N_AGENTS + 3 * N_TREASURES, dtype)
        p_agents = (-1.0 + 2.0 * u[: 2 * N_AGENTS]).reshape(N_AGENTS, 2)
        ut = u[2 * N_AGENTS :].reshape(N_TREASURES, 3)
        p_treas = -TREASURE_RANGE + (2 * TREASURE_RANGE) * ut[:, :2]
        ttype = core.discrete(ut[:, 2], 2)
        return CoTCState(
            pos=jnp.concatenate([p_agents, p_treas]),
            vel=jnp.zeros((N_ENTITIES, 2), dtype),
            comm=jnp.zeros((N_AGENTS, DIM_C), dtype),
            treasure_type=ttype,
            treasure_alive=jnp.ones((N_TREASURES,), bool),
            holding=jnp.full((N_COLLECTORS,), NO_HOLD, jnp.int32),
            t=jnp.zeros((), jnp.int32),
        )

    # ---- geometry, observations, rewards -----------------------------------------------
    @staticmethod
    def _geometry(state: CoTCState):
        """Relative vectors and distances (the fork's distance cache).

        Returns:
          rel_aa [8, 8, 2] (``p_j - p_s``), d_aa [8, 8], rel_at [8, 6, 2], d_at [8, 6].
        """
        a = state.pos[:N_AGENTS]
        tr = state.pos[N_AGENTS:]
        rel_aa = a[None, :, :] - a[:, None, :]
        rel_at = tr[None, :, :] - a[:, None, :]
        return rel_aa, core.norm2(rel_aa), rel_at, core.norm2(rel_at)

    def _observe_geom(self, state: CoTCState, geom) -> jax.Array:
        rel_aa, d_aa, rel_at, d_at = geom
        dtype = state.pos.dtype
        v_a = state.vel[:N_AGENTS]
        tok = (state.pos[0, 0] > 1e30).astype(jnp.int32)  # traced, for core.materialize
        # encodings of the agents as seen by others: [8, 4]
        enc_coll = jnp.concatenate(
            [jnp.zeros((N_COLLECTORS, 2), dtype), _onehot2(state.holding, dtype)], axis=1
        )
        enc_dep = jnp.asarray(np.eye(N_DEPOSITS, 4), dtype)
        enc = jnp.concatenate([enc_coll, enc_dep])
        per_agent = jnp.concatenate([v_a, enc], 1)  # [8, 6]
        feat = jnp.concatenate(
            [rel_aa, jnp.broadcast_to(per_agent, (N_AGENTS, N_AGENTS, 6))], axis=-1
        )  # [8 observers, 8 agents, 8]
        # self is at distance exactly 0, so it gets rank 0 (dropped) and the others keep
        # their (distance, index) order. (Only an agent exactly on top of another one,
        # which gives NaN forces in the original, could tie with it.)
        tfeat = jnp.concatenate(
            [rel_at, jnp.broadcast_to(_onehot2(state.treasure_type, dtype), (N_AGENTS, 6, 2))],
            axis=-1,
        )  # [8, 6, 4]
        # XLA:CPU would otherwise recompute ranks per gathered element (see core.materialize)
        keys_o, keys_t = core.materialize((d_aa, d_at), tok)
        rank_o, rank_t = core.materialize((core.ranks(keys_o), core.ranks(keys_t)), tok)
        src_o, src_t, feat, tfeat = core.materialize(
            (core.inverse_ranks(rank_o, start=1), core.inverse_ranks(rank_t), feat, tfeat), tok
        )
        others = core.take_items(feat, src_o)  # [8, 7, 8]
        treas = core.take_items(tfeat, src_t)  # [8, 6, 4]
        body = jnp.concatenate(
            [others.reshape(N_AGENTS, -1), treas.reshape(N_AGENTS, -1)], axis=1
        )  # [8, 80]
        own = jnp.concatenate([state.pos[:N_AGENTS], v_a], axis=1)  # [8, 4]
        coll = jnp.concatenate(
            [own[:N_COLLECTORS], _onehot2(state.holding, dtype), body[:N_COLLECTORS]], axis=1
        )
        dep = jnp.concatenate(
            [own[N_COLLECTORS:], body[N_COLLECTORS:], jnp.zeros((N_DEPOSITS, 2), dtype)], axis=1
        )
        return jnp.concatenate([coll, dep])

    def observe(self, state: CoTCState) -> jax.Array:
        """Observations [8, 86] of a state (deposit rows zero-padded from 84).

        Note: ``step`` returns observations computed before its post-step effects, so
        ``observe(next_state)`` differs from the returned obs after a pick-up or delivery.
        """
        chex.assert_shape(state.pos, (N_ENTITIES, 2))
        return self._observe_geom(state, self._geometry(state))

    def _rewards_geom(self, state: CoTCState, geom) -> jax.Array:
        _, d_aa, _, d_at = geom
        dtype = state.pos.dtype
        h = state.holding
        free = h == NO_HOLD
        d_ct = d_at[:N_COLLECTORS]  # [6 collectors, 6 treasures]
        d_cd = d_aa[:N_COLLECTORS, N_COLLECTORS:]  # [6, 2]
        d_held = jnp.where(h == 0, d_cd[:, 0], d_cd[:, 1])
        n_pick = jnp.sum(free[:, None] & (d_ct < R_PICK))
        n_drop = jnp.sum((~free) & (d_held < R_DEPOSIT))
        g = (5.0 * (n_pick + n_drop)).astype(dtype)
        close = (d_aa[:N_COLLECTORS, :N_COLLECTORS] < R_COLLECTOR) & ~jnp.eye(
            N_COLLECTORS, dtype=bool
        )
        n_close = jnp.sum(close, axis=1).astype(dtype)
        shaping = jnp.where(free, jnp.min(d_ct, axis=1), d_held)
        r_coll = -5.0 * n_close - 0.1 * shaping + g
        holders = h[:, None] == jnp.arange(N_DEPOSITS)[None, :]  # [6, 2]
        d_min_hold = jnp.min(jnp.where(holders, d_cd, jnp.inf), axis=0)  # [2]
        a = state.pos[:N_AGENTS]
        centroid = jnp.mean(a[:N_COLLECTORS][:, None, :] - a[None, N_COLLECTORS:, :], axis=0)
        d_cent = core.norm2(centroid)  # [2]
        r_dep = -0.1 * jnp.where(jnp.any(holders, axis=0), d_min_hold, d_cent) + g
        return jnp.concatenate([r_coll, r_dep])

    def rewards(self, state: CoTCState) -> jax.Array:
        """[8] rewards of a state (after physics, before post-step), as ``step`` computes."""
        return self._rewards_geom(state, self._geometry(state))

    # ---- dynamics --------------------------------------------------------------------
    def _physics(self, state: CoTCState, actions) -> CoTCState:
        dtype = state.pos.dtype
        p, v = state.pos[:N_AGENTS], state.vel[:N_AGENTS]
        force = core.action_force(actions, AGENT_MASS, ACCEL, dtype)
        tok = (p[0, 0] > 1e30).astype(jnp.int32)  # traced, for core.materialize
        force = core.contact_forces(p, AGENT_SIZE, AGENT_MASS, base_force=force, token=tok)
        p, v = core.integrate(p, v, force, AGENT_MASS, MAX_SPEED)
        return state.replace(
            pos=jnp.concatenate([p, state.pos[N_AGENTS:]]),
            vel=jnp.concatenate([v, state.vel[N_AGENTS:]]),
            comm=jnp.zeros_like(state.comm),
        )

    def _post_step(self, key, state: CoTCState, geom) -> CoTCState:
        """Pick-ups -> respawns -> deliveries, with the distances of this step."""
        _, d_aa, _, d_at = geom
        dtype = state.pos.dtype
        d_ct = d_at[:N_COLLECTORS]
        h = state.holding
        alive = state.treasure_alive
        ttype = state.treasure_type
        picked = []
        for m in range(N_TREASURES):  # sequential: a collector takes at most one treasure
            cand = (h == NO_HOLD) & (d_ct[:, m] < R_PICK) & alive[m]
            first = cand & ~_exclusive_any(cand)
            h = jnp.where(first, ttype[m], h)
            picked.append(jnp.any(cand))
        picked = jnp.stack(picked)
        respawn = ~alive
        u = core.key_uniform(key, 3 * N_TREASURES, dtype).reshape(N_TREASURES, 3)
        new_pos = -TREASURE_RANGE + (2 * TREASURE_RANGE) * u[:, :2]
        new_type = core.discrete(u[:, 2], 2)
        tpos = state.pos[N_AGENTS:]
        tpos = jnp.where(picked[:, None], DEAD_POS, jnp.where(respawn[:, None], new_pos, tpos))
        ttype = jnp.where(respawn, new_type, ttype)
        alive = jnp.where(alive, ~picked, True)
        d_cd = d_aa[:N_COLLECTORS, N_COLLECTORS:]
        d_held = jnp.where(h == 0, d_cd[:, 0], d_cd[:, 1])
        h = jnp.where((h != NO_HOLD) & (d_held < R_DEPOSIT), NO_HOLD, h)
        return state.replace(
            pos=jnp.concatenate([state.pos[:N_AGENTS], tpos.astype(dtype)]),
            treasure_type=ttype,
            treasure_alive=alive,
            holding=h,
        )

    def _step(self, key, state: CoTCState, actions):
        state = self._physics(state, actions)
        geom = self._geometry(state)
        obs = self._observe_geom(state, geom)
        rew = self._rewards_geom(state, geom)
        state = self._post_step(key, state, geom)
        return obs, state, rew
