"""C2EConfig / HParams validation and defaults (paper Table 1 + MAAC)."""

import jax
import jax.numpy as jnp
import pytest

from c2e_jax.algos.c2e.config import C2EConfig
from c2e_jax.algos.c2e.learner import SWEEPABLE_FIELDS, HParams, default_hparams


def test_defaults_follow_table1_and_maac():
    c = C2EConfig()
    assert c.actor_hidden == (128, 128) and c.encoder_hidden == 128 and c.critic_hidden == 128
    assert c.actor_lr == c.critic_lr == 1e-3
    assert (c.ensemble_size, c.num_candidates, c.target_mode) == (5, 2, "random_min")
    assert (c.dropout, c.gamma, c.tau) == (0.01, 0.99, 0.995)
    assert (c.batch_size, c.attention_heads) == (1024, 4)
    assert c.alpha == 0.01 and c.reward_scale == pytest.approx(100.0)
    assert c.use_contrastive
    hash(c)  # static config must be hashable (it is a non-pytree field of the state)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"ensemble_size": 1}, "num_candidates"),
        ({"num_candidates": 6}, "num_candidates"),
        ({"dropout": 1.0}, "dropout"),
        ({"dropout": -0.1}, "dropout"),
        ({"bootstrap_prob": 1.5}, "bootstrap_prob"),
        ({"bootstrap_prob": 0.0}, "bootstrap_prob"),
        ({"gamma": 1.2}, "gamma"),
        ({"tau": -0.5}, "tau"),
        ({"contrastive_temperature": 0.0}, "contrastive_temperature"),
        ({"contrastive_temperature": -1.0}, "contrastive_temperature"),
        ({"contrastive_weight": -1.0}, "contrastive_weight"),
        ({"target_mode": "median"}, "target_mode"),
        ({"attention_heads": 3}, "attention_heads"),
        ({"ensemble_size": 0}, "ensemble_size"),
        ({"actor_hidden": ()}, "actor_hidden"),
        ({"contrastive_batch": 1}, "contrastive_batch"),
        ({"critic_lr": float("nan")}, "critic_lr"),
    ],
)
def test_invalid_values_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        C2EConfig(**kwargs)


def test_bool_fields_are_type_checked():
    with pytest.raises(TypeError, match="entropy_in_discount"):
        C2EConfig(entropy_in_discount=1)


def test_min_and_mean_modes_ignore_num_candidates():
    assert C2EConfig(ensemble_size=1, target_mode="mean").ensemble_size == 1
    assert C2EConfig(ensemble_size=2, num_candidates=5, target_mode="min").num_candidates == 5


def test_variants():
    assert C2EConfig.variant("wo_en").ensemble_size == 1
    assert not C2EConfig.variant("wo_cl").use_contrastive
    v = C2EConfig.variant("wo_en_cl")
    assert v.ensemble_size == 1 and not v.use_contrastive
    assert C2EConfig.variant("maxmin").target_mode == "min"
    assert C2EConfig.variant("average").target_mode == "mean"
    m = C2EConfig.variant("maac", tau=0.999)
    assert (m.dropout, m.bootstrap_masks, m.entropy_in_discount, m.tau) == (0.0, False, False,
                                                                           0.999)
    with pytest.raises(ValueError, match="unknown name"):
        C2EConfig.variant("nope")


def test_hparams_are_float32_pytree_leaves_and_sweepable():
    cfg = C2EConfig()
    hp = default_hparams(cfg)
    assert isinstance(hp, HParams)
    leaves = jax.tree_util.tree_leaves(hp)
    assert len(leaves) == len(SWEEPABLE_FIELDS) >= 9
    assert all(x.dtype == jnp.float32 and x.shape == () for x in leaves)
    for f in ("actor_lr", "critic_lr", "dropout", "gamma", "tau", "alpha", "contrastive_weight",
              "contrastive_temperature", "bootstrap_prob"):
        assert f in SWEEPABLE_FIELDS
    hp2 = default_hparams(cfg, critic_lr=3e-4)
    assert float(hp2.critic_lr) == pytest.approx(3e-4)
    batched = jax.vmap(lambda lr: default_hparams(cfg).replace(actor_lr=lr))(jnp.ones(3))
    assert batched.actor_lr.shape == (3,) and batched.gamma.shape == (3,)
    with pytest.raises(ValueError, match="dropout"):
        default_hparams(cfg, dropout=2.0)
    with pytest.raises(ValueError, match="unknown fields"):
        default_hparams(cfg, lr=1.0)
