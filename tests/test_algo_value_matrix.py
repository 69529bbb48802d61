"""Cooperative matrix-game probes of IQL, VDN and QMIX, trained by the real `update_with_draws`
on batches of uniformly random joint actions (pure exploration, as in the literature's probes).
Both agents receive the payoff, so the team reward is 2 x payoff; the batch statistics are
set so that both the individual and the team reward standardise to the payoff itself.

1. Climbing game (Claus & Boutilier 1998), one terminal step (the target is the reward)::

           a    b    c
      a   11  -30    0
      b  -30    7    6
      c    0    0    5

   Under uniform joint actions an independent learner's Q_i(a) converges to the payoff's
   marginal mean over the partner's actions (rows -6.33, -5.67, 1.67; columns -6.33, -7.67,
   3.67), and VDN's Q_1 + Q_2 to the least-squares additive projection row mean + column mean
   - grand mean, whose argmax is the same. Both therefore settle on (c, c), payoff 5, not the
   optimum (a, a) = 11: the -30 penalties next to the optimum drag action a's average down
   ("relative overgeneralisation"; IQL's known failure, and VDN's, since with uniform data its
   decomposition has the same argmax; Rashid et al. 2020, Weighted QMIX, show QMIX's
   monotonic projection fails such non-monotonic games too). The test asserts these values
   and the miscoordinated greedy joint action (c, c), i.e. what IQL and VDN actually learn.

2. Two-step game (Rashid et al. 2018, QMIX paper §6.1 / Table 1), gamma = 0.99: in state 1
   agent 1's action picks the next state (a -> 2A, b -> 2B), reward 0; in 2A every joint
   action pays 7; in 2B the payoff is [[0, 1], [1, 8]] (then terminal). The optimum is 2B with
   (b, b): return 8. 2B's payoff is monotonic but not additive: QMIX represents it exactly
   (Q_tot(2B, b, b) = 8, so Q_tot(1, b, .) = 7.92 > 6.93) and finds the optimum, as the QMIX
   paper reports; VDN's additive projection of 2B peaks at 6.5 < 7, so it goes to 2A and earns
   7. The test asserts these greedy policies and values. (IQL goes to 2A too: its marginal
   values of 2B peak at 4.5; measured once, Q_1(1, .) = (6.96, 4.43), not asserted here to
   save a compile; its failure mode is asserted in the climbing game.)
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from c2e_jax.algos.value import IQLConfig, QMIXConfig, VDNConfig
from c2e_jax.algos.value import learner as vl
from c2e_jax.types import Batch, EnvSpec

CLIMBING = np.array([[11.0, -30.0, 0.0], [-30.0, 7.0, 6.0], [0.0, 0.0, 5.0]])
TWO_STEP_2B = np.array([[0.0, 1.0], [1.0, 8.0]])
B = 256
COMMON = {"hidden": (32, 32), "batch_size": B, "gamma": 0.99, "target_update_interval": 50}
CFGS = {"iql": IQLConfig(**COMMON), "vdn": VDNConfig(**COMMON),
        "qmix": QMIXConfig(**COMMON, mixing_embed=8, hypernet_hidden=16)}


def payoff_batch(obs, actions, rewards, next_obs, dones) -> Batch:
    """A Batch whose standardisation is the identity on the payoff: r_i = payoff (mean 0,
    std 1) and r_tot = 2 payoff (team mean 0, std 2)."""
    n = obs.shape[1]
    rew = jnp.broadcast_to(rewards[:, None], (rewards.shape[0], n)).astype(jnp.float32)
    return Batch(obs=obs, actions=actions, rewards=rew, next_obs=next_obs,
                 dones=jnp.broadcast_to(dones[:, None], rew.shape).astype(jnp.float32),
                 reward_mean=jnp.zeros(n), reward_std=jnp.ones(n),
                 team_reward_mean=jnp.float32(0.0), team_reward_std=jnp.float32(2.0))


def climbing_batch(key):
    """B one-step episodes of the climbing game: constant obs, uniform joint actions."""
    a = jax.random.randint(key, (B, 2), 0, 3)
    obs = jnp.ones((B, 2, 1))
    return payoff_batch(obs, a, jnp.asarray(CLIMBING)[a[:, 0], a[:, 1]], obs, jnp.ones(B))


def two_step_batch(key):
    """B / 2 episodes of the two-step game (uniform joint actions in both steps); obs = the
    one-hot state (1, 2A, 2B) for both agents."""
    k1, k2 = jax.random.split(key)
    a1 = jax.random.randint(k1, (B // 2, 2), 0, 2)
    a2 = jax.random.randint(k2, (B // 2, 2), 0, 2)
    eye = jnp.eye(3)
    s1 = jnp.broadcast_to(eye[0], (B // 2, 2, 3))
    s2 = jnp.broadcast_to(eye[1 + a1[:, 0]][:, None, :], (B // 2, 2, 3))
    pay = jnp.where(a1[:, 0] == 0, 7.0, jnp.asarray(TWO_STEP_2B)[a2[:, 0], a2[:, 1]])
    cat = lambda x, y: jnp.concatenate([x, y])
    return payoff_batch(cat(s1, s2), cat(a1, a2), cat(jnp.zeros(B // 2), pay),
                        cat(s2, jnp.zeros_like(s2)), cat(jnp.zeros(B // 2), jnp.ones(B // 2)))


@functools.partial(jax.jit, static_argnums=(1, 2))
def train(state, sample, steps):
    """``steps`` updates at lr 3e-3, then ``steps // 2`` at 3e-4 (to settle the SGD noise),
    in one scan (the lr is a traced `HParams` leaf)."""
    lrs = jnp.concatenate([jnp.full(steps, 3e-3), jnp.full(steps // 2, 3e-4)])

    def body(st, xs):
        key, lr = xs
        st = st.replace(hparams=st.hparams.replace(lr=lr))
        return vl.update_with_draws(st, sample(key), vl.UpdateDraws())[0], None

    keys = jax.random.split(jax.random.key(1), lrs.shape[0])
    return jax.lax.scan(body, state, (keys, lrs))[0]


@jax.jit
def agent_q(state, obs):
    """Q_i(o_i, .) of both agents at M joint observations [M, 2, D] -> [M, 2, A]."""
    z = vl.make_agent(state.cfg, state.spec).apply({"params": state.params["agent"]},
                                                   jnp.swapaxes(obs, 0, 1))
    return jnp.swapaxes(z[..., 0], 0, 1)


@jax.jit
def q_tot(state, q, obs):
    """QMIX's Q_tot of agent values q [M, 2] at joint observations [M, 2, D] -> [M]."""
    s = vl.joint_state(obs, state.cfg, state.spec)
    return vl.mix(state.cfg, state.params, q[..., None], s)[:, 0, 0]


@pytest.mark.parametrize("name", ["iql", "vdn"])
def test_climbing_game_relative_overgeneralisation(name):
    spec = EnvSpec((1, 1), (3, 3))
    st = train(vl.init(jax.random.key(0), CFGS[name], spec), climbing_batch, 400)
    q = np.asarray(agent_q(st, jnp.ones((1, 2, 1))))[0]
    rows, cols = CLIMBING.mean(1), CLIMBING.mean(0)
    if name == "iql":   # Q_i -> marginal means over the partner's uniform actions
        np.testing.assert_allclose(q[0], rows, atol=0.4)
        np.testing.assert_allclose(q[1], cols, atol=0.4)
    else:               # Q_1 + Q_2 -> the additive least-squares projection
        qtot = q[0][:, None] + q[1][None, :]
        proj = rows[:, None] + cols[None, :] - CLIMBING.mean()
        np.testing.assert_allclose(qtot, proj, atol=0.4)
    greedy = tuple(int(np.argmax(qi)) for qi in q)
    assert greedy == (2, 2) and CLIMBING[greedy] == 5.0      # miscoordination: not (a, a)


@pytest.mark.parametrize("name, expected_return", [("qmix", 8.0), ("vdn", 7.0)])
def test_two_step_game(name, expected_return):
    spec = EnvSpec((3, 3), (2, 2))
    st = train(vl.init(jax.random.key(0), CFGS[name], spec), two_step_batch, 600)
    obs = jnp.repeat(jnp.eye(3)[:, None, :], 2, axis=1)       # states 1, 2A, 2B: [3, 2, 3]
    q = np.asarray(agent_q(st, obs))                          # [state, agent, action]
    a1 = int(np.argmax(q[0, 0]))
    acts = tuple(int(np.argmax(qi)) for qi in q[1 + a1])
    ret = 7.0 if a1 == 0 else TWO_STEP_2B[acts]
    assert ret == expected_return, (a1, acts)
    if name == "qmix":
        # the mixer represents 2B exactly: Q_tot(2B, b, b) ~ 8, Q_tot(1, b, .) ~ 0.99 * 8
        greedy_tot = np.asarray(q_tot(st, jnp.asarray(q.max(-1)), obs))
        np.testing.assert_allclose(greedy_tot[[2, 0]], [8.0, 7.92], atol=0.3)
    if name == "vdn":
        # VDN's 2B values are the additive projection, max 4.5 + 4.5 - 2.5 = 6.5 < 7
        assert abs(q[2, 0].max() + q[2, 1].max() - 6.5) < 0.3
