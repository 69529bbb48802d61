"""A tiny learner behind the `c2e_jax.algos.base.Learner` protocol, for trainer plumbing
tests (`LEARNER`).

Its "update" moves a per-agent logit table toward the batch's mean reward: cheap, pure,
deterministic given the key, and every metric depends on the sampled batch, so schedule,
replay and checkpoint bugs change the logged numbers.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from c2e_jax.algos.base import Learner
from c2e_jax.algos.c2e.config import C2EConfig

SWEEPABLE_FIELDS = ("actor_lr",)


@flax.struct.dataclass
class HParams:
    actor_lr: jax.Array


@flax.struct.dataclass
class FakeState:
    logits: jax.Array  # [N, A]
    hp: HParams
    steps: jax.Array   # []


def default_hparams(cfg) -> HParams:
    return HParams(actor_lr=jnp.asarray(cfg.actor_lr, jnp.float32))


def init(key, cfg, spec, hparams=None):
    hp = default_hparams(cfg) if hparams is None else hparams
    logits = 0.01 * jax.random.normal(key, (spec.num_agents, spec.max_action_dim))
    return FakeState(logits=logits, hp=hp, steps=jnp.zeros((), jnp.int32))


def act(state, obs, key, explore, t=None):
    lead = obs.shape[:-1]  # [..., N]
    logits = jnp.broadcast_to(state.logits, lead + state.logits.shape[-1:])
    if explore:
        return jax.random.categorical(key, logits).astype(jnp.int32)
    return jnp.argmax(logits, -1).astype(jnp.int32)


def update_step(state, batch, key):
    r = (batch.rewards - batch.reward_mean) / (batch.reward_std + 1e-6)   # [B, N]
    onehot = jax.nn.one_hot(batch.actions, state.logits.shape[-1])          # [B, N, A]
    g = jnp.mean(r[..., None] * onehot, axis=0) + 1e-3 * jnp.mean(batch.obs) \
        + 1e-3 * jax.random.normal(key, state.logits.shape)
    logits = state.logits + state.hp.actor_lr * g
    m = {"critic_loss": jnp.mean(r**2), "policy_loss": -jnp.mean(g),
         "infonce_loss": jnp.mean(batch.next_obs), "infonce_acc": jnp.float32(0.5),
         "q_mean": jnp.mean(batch.rewards), "q_ensemble_std": jnp.std(batch.rewards),
         "entropy": -jnp.mean(jax.nn.log_softmax(logits)),
         "critic_grad_norm": jnp.linalg.norm(g), "policy_grad_norm": jnp.linalg.norm(g)}
    return state.replace(logits=logits, steps=state.steps + 1), m


METRIC_NAMES = ("critic_loss", "policy_loss", "infonce_loss", "infonce_acc", "q_mean",
                "q_ensemble_std", "entropy", "critic_grad_norm", "policy_grad_norm")

LEARNER = Learner(name="fake", config_cls=C2EConfig, init=init, update_step=update_step,
                  act=act, default_hparams=default_hparams, sweepable_fields=SWEEPABLE_FIELDS,
                  metric_names=METRIC_NAMES)
