"""The stacked MLP policy of MAAC / C2E-MARL: every agent's actor in one batched call."""

from __future__ import annotations

from collections.abc import Sequence

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from c2e_jax.nets.common import (
    NEG_INF,
    StackedDense,
    action_mask,
    as_tuple2,
    leaky_relu,
    obs_mask,
)
from c2e_jax.types import EnvSpec


class Actor(nn.Module):
    """All N agents' policies: MLP (leaky ReLU) on normalised obs -> masked logits.

    Input ``x`` [N, B, D] already normalised (batch statistics in updates, running statistics in
    rollouts, see `batch_norm` / `normalise_with_stats`). Output: (masked logits [N, B, A] with
    padded actions at NEG_INF, raw logits [N, B, A] for the logit regulariser).
    """

    spec: EnvSpec
    hidden: Sequence[int] = (128, 128)
    slope: float = 0.01

    @nn.compact
    def __call__(self, x: jax.Array):
        n = self.spec.num_agents
        chex.assert_shape(x, (n, None, self.spec.max_obs_dim))
        amask = action_mask(self.spec)
        h = x
        for li, width in enumerate(self.hidden):
            im = as_tuple2(obs_mask(self.spec)) if li == 0 else None
            h = leaky_relu(StackedDense(width, n, in_mask=im, name=f"dense_{li}")(h), self.slope)
        raw = StackedDense(self.spec.max_action_dim, n, out_mask=as_tuple2(amask),
                           name="logits")(h)
        masked = jnp.where(amask[:, None, :] > 0, raw, NEG_INF)
        return masked, raw
