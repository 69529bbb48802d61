"""Stacked per-agent MLPs of MADDPG / MAD3PG (baselines spec §2.1, §3.1), all agents in one
batched call.

Conventions (`c2e_jax.nets.common`): agent-major activations ``[N, B, F]``, stacked kernels
``[N, F_in, F_out]`` with PyTorch's U(+-1/sqrt(fan_in)) init on the true fan-in, padded
rows/columns zero.

* `StackedMLP`: N independent MLPs ``BN(x) -> [Linear, ReLU] x L -> Linear``. The input
  BatchNorm is MPT's BatchNorm1d *with* affine parameters (``bn_scale`` init 1, ``bn_shift``
  init 0, per agent and feature), in training mode (batch statistics, biased variance) unless
  running statistics are given (eval mode, used by the rollout policies).
* `Policy`: agent i's logits from its own (zero-padded) observation; padded actions are 0 in
  the raw output and `mask_logits` sets them to NEG_INF.
* `Critic`: agent i's critic on the joint input x = [o_1; ...; o_N; a_1; ...; a_N] with the
  TRUE per-agent sizes, built by `joint_input` with a fixed gather (`joint_input_index`): the
  zero padding of observations and actions is stripped in agent order, so the input has
  sum(d_i) + sum(n_i) features (22 / 124 / 724 on Co-Comm / Rover-Tower / Co-TC, spec §1.2)
  and the first critic kernel is ``[N, sum d + sum n, H]`` with no padded rows.
"""

from __future__ import annotations

from collections.abc import Sequence

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from c2e_jax.nets.common import (
    NEG_INF,
    StackedDense,
    action_mask,
    as_tuple2,
    batch_norm,
    obs_mask,
)
from c2e_jax.types import EnvSpec

# ----------------------------------------------------------------------------- joint input


def joint_input_index(spec: EnvSpec) -> tuple[np.ndarray, np.ndarray]:
    """Static gather indices of the critic input's two blocks.

    Returns (obs_idx [sum d_i], act_idx [sum n_i]): positions in the flattened padded
    observations [N * D] (entry i * D + k for k < d_i) and one-hot actions [N * A] (entry
    i * A + a for a < n_i), agent by agent.
    """
    d, a = spec.max_obs_dim, spec.max_action_dim
    obs_idx = np.concatenate([i * d + np.arange(di) for i, di in enumerate(spec.obs_dims)])
    act_idx = np.concatenate([i * a + np.arange(ni) for i, ni in enumerate(spec.action_dims)])
    return obs_idx.astype(np.int32), act_idx.astype(np.int32)


def joint_input_dim(spec: EnvSpec) -> int:
    """sum(d_i) + sum(n_i): the width of the critic input."""
    return sum(spec.obs_dims) + sum(spec.action_dims)


def joint_input(obs: jax.Array, actions: jax.Array, spec: EnvSpec) -> jax.Array:
    """The critic input [o_1; ...; o_N; a_1; ...; a_N] without padding.

    Args:
      obs: [B, N, D] zero-padded observations (sample-major, as in `Batch`).
      actions: [..., B, N, A] one-hot (or straight-through) actions; leading dims (e.g. one
        joint action per critic) broadcast against ``obs``.
    Returns: [..., B, sum d + sum n].
    """
    n, d, a = spec.num_agents, spec.max_obs_dim, spec.max_action_dim
    chex.assert_shape(obs, (None, n, d))
    b = obs.shape[0]
    chex.assert_shape(actions, (..., b, n, a))
    obs_idx, act_idx = joint_input_index(spec)
    o = jnp.take(obs.reshape(b, n * d), obs_idx, axis=-1)
    u = jnp.take(actions.reshape(actions.shape[:-2] + (n * a,)), act_idx, axis=-1)
    o = jnp.broadcast_to(o, u.shape[:-1] + o.shape[-1:])
    return jnp.concatenate([o, u], axis=-1)


# ----------------------------------------------------------------------------- modules


def mask_logits(raw: jax.Array, spec: EnvSpec) -> jax.Array:
    """[N, B, A] raw logits -> logits with padded actions at NEG_INF (never sampled)."""
    return jnp.where(action_mask(spec)[:, None, :] > 0, raw, NEG_INF)


class StackedMLP(nn.Module):
    """N independent MLPs: optional affine input BatchNorm, ReLU hidden layers, linear output.

    ``in_mask`` [N, F] / ``out_mask`` [N, O] (tuples of 0/1, None = all real) mark real input
    features and outputs; padded ones stay exactly zero.
    """

    num_agents: int
    hidden: Sequence[int]
    out_features: int
    in_mask: tuple | None = None
    out_mask: tuple | None = None
    norm_in: bool = True
    eps: float = 1e-5

    @nn.compact
    def __call__(self, x: jax.Array, stats: tuple | None = None):
        """x [N, B, F]; stats: None (training mode: batch statistics) or the running
        (mean, var) [N, F] (eval mode).

        Returns (out [N, B, O], (mean, var) [N, F] the batch statistics used; in eval mode the
        given running statistics).
        """
        n, f = self.num_agents, x.shape[-1]
        chex.assert_shape(x, (n, None, f))
        mask = (np.ones((n, f), np.float32) if self.in_mask is None
                else np.asarray(self.in_mask, np.float32))
        if stats is None:
            xh, mean, var = batch_norm(x, mask, self.eps)
        else:
            mean, var = stats
            xh = (x - mean[:, None]) * jax.lax.rsqrt(var[:, None] + self.eps) * mask[:, None]
        if self.norm_in:
            scale = self.param("bn_scale", lambda k, s: jnp.asarray(mask), (n, f))
            shift = self.param("bn_shift", nn.initializers.zeros, (n, f))
            h = (xh * scale[:, None] + shift[:, None]) * mask[:, None]
        else:
            h = x * mask[:, None]
        for li, width in enumerate(self.hidden):
            h = jax.nn.relu(StackedDense(width, n, in_mask=self.in_mask if li == 0 else None,
                                         name=f"dense_{li}")(h))
        out = StackedDense(self.out_features, n, out_mask=self.out_mask, name="out")(h)
        return out, (mean, var)


class Policy(nn.Module):
    """All N policies mu_i(o_i): raw logits [N, B, A] (padded actions exactly 0) from the
    zero-padded observations [N, B, D]. Call with ``stats`` for eval mode (`StackedMLP`)."""

    spec: EnvSpec
    hidden: Sequence[int] = (128, 128)
    norm_in: bool = True
    eps: float = 1e-5

    @nn.compact
    def __call__(self, obs: jax.Array, stats: tuple | None = None):
        spec = self.spec
        chex.assert_shape(obs, (spec.num_agents, None, spec.max_obs_dim))
        return StackedMLP(spec.num_agents, tuple(self.hidden), spec.max_action_dim,
                          in_mask=as_tuple2(obs_mask(spec)),
                          out_mask=as_tuple2(action_mask(spec)), norm_in=self.norm_in,
                          eps=self.eps, name="mlp")(obs, stats)


class Critic(nn.Module):
    """All N critics on their joint inputs x [N, B, sum d + sum n] (`joint_input`, one row
    block per critic). Output [N, B, out_features]: 1 value (MADDPG) or K atom logits
    (MAD3PG). Always in training mode (batch statistics), as every update runs it."""

    spec: EnvSpec
    hidden: Sequence[int] = (128, 128)
    out_features: int = 1
    norm_in: bool = True
    eps: float = 1e-5

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        n = self.spec.num_agents
        chex.assert_shape(x, (n, None, joint_input_dim(self.spec)))
        out, _ = StackedMLP(n, tuple(self.hidden), self.out_features, norm_in=self.norm_in,
                            eps=self.eps, name="mlp")(x)
        return out
