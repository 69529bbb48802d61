"""Probe learning test: a one-step cooperative matrix game.

Two agents, three actions each, both receive P[a1, a2]. Batches hold uniformly random joint
actions and terminal next states (so the TD target is the standardised reward). After training,
every member-averaged critic must reproduce the standardised payoff table and both greedy
policies must pick the joint optimum (2, 2).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from c2e_jax.algos.c2e.config import C2EConfig
from c2e_jax.algos.c2e.learner import act, default_hparams, init, update_step
from c2e_jax.nets.attention import critic_inputs, fused_ensemble
from c2e_jax.types import Batch, EnvSpec

PAYOFF = np.array([[0.0, 0.0, 1.0], [0.0, 2.0, 0.0], [1.0, 0.0, 5.0]], np.float32)
SPEC = EnvSpec((1, 1), (3, 3))
B = 128
STEPS = 400
CFG = C2EConfig(actor_hidden=(32, 32), encoder_hidden=32, critic_hidden=32, attention_heads=2,
                ensemble_size=3, num_candidates=2)


def game_batch(key):
    acts = jax.random.randint(key, (B, 2), 0, 3).astype(jnp.int32)
    r = jnp.asarray(PAYOFF)[acts[:, 0], acts[:, 1]]
    obs = jnp.ones((B, 2, 1))
    return Batch(obs, acts, jnp.stack([r, r], 1), obs, jnp.ones((B, 2)),
                 jnp.full((2,), PAYOFF.mean()), jnp.full((2,), PAYOFF.std()))


@functools.partial(jax.jit, static_argnums=1)
def train(key, steps):
    state = init(key, CFG, SPEC, default_hparams(CFG, actor_lr=3e-3, critic_lr=3e-3))

    def body(st, k):
        kb, ku = jax.random.split(k)
        st, m = update_step(st, game_batch(kb), ku)
        return st, m["critic_loss"]

    return jax.lax.scan(body, state, jax.random.split(key, steps))


def test_matrix_game_critics_fit_payoff_and_policies_find_joint_optimum():
    state, losses = train(jax.random.key(0), STEPS)
    assert np.all(np.isfinite(losses))
    # all 9 joint actions (each agent's actions stay uniform, so the critic's batch
    # statistics equal the training ones)
    a1, a2 = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    acts = np.stack([a1.ravel(), a2.ravel()], 0)  # [N, 9]
    x = critic_inputs(jnp.ones((2, 9, 1)), jax.nn.one_hot(acts, 3), SPEC, CFG.norm_eps)
    q_all, _, _ = fused_ensemble(state.critic_params, x, SPEC, CFG.attention_heads,
                                 CFG.leaky_slope)
    q = np.asarray(q_all).mean(0)  # [N, 9, A]: Q_i(o, ., a_-i)
    table = (PAYOFF - PAYOFF.mean()) / PAYOFF.std()
    q0 = q[0][np.arange(9), acts[0]].reshape(3, 3)  # Q_0(a1, a2)
    q1 = q[1][np.arange(9), acts[1]].reshape(3, 3)
    # margin: 0.15 standardised units (the table spans 3.2); a constant critic would miss by 2.6
    np.testing.assert_allclose(q0, table, atol=0.15)
    np.testing.assert_allclose(q1, table, atol=0.15)
    # the all-action head is consistent: Q_0(., a2) for fixed a2 is column a2 of the table
    np.testing.assert_allclose(q[0][acts[1] == 2][0], table[:, 2], atol=0.15)
    assert np.mean(np.asarray(losses[-50:])) < 0.1 * np.mean(np.asarray(losses[:10]))
    obs = jnp.ones((1, 2, 1))
    np.testing.assert_array_equal(act(state, obs, jax.random.key(1), False), [[2, 2]])
    samples = act(state, jnp.ones((1000, 2, 1)), jax.random.key(2), True)
    assert np.mean(np.asarray(samples) == 2) > 0.9  # policies concentrate on the optimum
