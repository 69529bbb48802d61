"""The agent network of the value-based baselines (IQL / VDN / QMIX / MMD-MIX).

Feed-forward form of pymarl's agent (baselines spec §4.1, §9.1): a ReLU MLP with the output
widened to A x P values per agent (P = 1 for the scalar methods, N_p particles for MMD-MIX,
§7.1). All N agents run in one batched call:

- ``share_params=True`` (default, spec §1.6): one network on x_i = [o_i zero-padded to D ;
  onehot_N(i)], applied to the [N, B, D + N] stack as plain matmuls;
- ``share_params=False``: one network per agent on o_i, the kernels stacked on an agent axis
  (`StackedDense`; the padded input features are zero, so their kernel rows never matter).

Initialisation is PyTorch's default Linear init, U(+-1/sqrt(fan_in)) for weights and biases,
fan_in = the layer's (padded) input width; `torch_init` draws a whole parameter tree from one
counter-hash stream (`c2e_jax.nets.common.hash_uniform`).
"""

from __future__ import annotations

from collections.abc import Sequence

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from c2e_jax.nets.common import StackedDense, as_tuple2, dropout_seed, hash_uniform, obs_mask
from c2e_jax.types import EnvSpec


def torch_uniform(fan_in: int):
    """Initializer U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (PyTorch's nn.Linear default) for flax's
    ``module.init``; the key's raw words seed the counter hash."""
    bound = float(1.0 / np.sqrt(max(fan_in, 1)))

    def init(key, shape, dtype=jnp.float32):
        u = hash_uniform(jax.random.key_data(key).reshape(-1)[:2], tuple(shape))
        return ((2.0 * u - 1.0) * bound).astype(dtype)

    return init


def torch_init(shapes: dict, key: jax.Array) -> dict:
    """Fill a parameter tree of dense layers (dicts with "kernel" [..., F_in, F_out] and
    "bias" [..., F_out], nested anyhow; e.g. ``jax.eval_shape`` of ``module.init``) with
    PyTorch's default init U(+-1/sqrt(F_in)), every leaf from one counter-hash stream keyed
    by ``key`` at its own offset.

    Same distribution as flax's ``module.init`` with `torch_uniform`, but one threefry call
    for the whole tree instead of one per parameter (those dominated the init's compile time).
    """
    leaves = jax.tree.leaves(shapes)
    u = 2.0 * hash_uniform(dropout_seed(key), (sum(int(np.prod(x.shape)) for x in leaves),)) - 1
    offset = 0

    def fill(tree: dict) -> dict:
        nonlocal offset
        if "kernel" not in tree:
            return {name: fill(sub) for name, sub in sorted(tree.items())}
        bound = float(1.0 / np.sqrt(max(tree["kernel"].shape[-2], 1)))
        out = {}
        for name, leaf in sorted(tree.items()):
            size = int(np.prod(leaf.shape))
            out[name] = (u[offset:offset + size].reshape(leaf.shape) * bound).astype(leaf.dtype)
            offset += size
        return out

    return fill(shapes)


class Linear(nn.Module):
    """Dense layer [..., F_in] -> [..., F_out] with PyTorch's default init."""

    features: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        f_in = x.shape[-1]
        kernel = self.param("kernel", torch_uniform(f_in), (f_in, self.features))
        bias = self.param("bias", torch_uniform(f_in), (self.features,))
        return x @ kernel.astype(x.dtype) + bias.astype(x.dtype)


class QNetwork(nn.Module):
    """Every agent's values z_i(o_i, a) (particles for MMD-MIX) in one call.

    Input ``obs`` [N, B, D] (zero-padded, agent-major). Output [N, B, A, P] (A = padded action
    count; the padded actions' values are meaningless and must be masked by the caller).
    """

    spec: EnvSpec
    hidden: Sequence[int] = (128, 128)
    num_particles: int = 1
    share_params: bool = True

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        n, d, a = self.spec.num_agents, self.spec.max_obs_dim, self.spec.max_action_dim
        p = self.num_particles
        chex.assert_shape(obs, (n, None, d))
        b = obs.shape[1]
        if self.share_params:
            ids = jnp.broadcast_to(jnp.eye(n, dtype=obs.dtype)[:, None, :], (n, b, n))
            h = jnp.concatenate([obs, ids], axis=-1)                     # [N, B, D + N]
            for li, width in enumerate(self.hidden):
                h = jax.nn.relu(Linear(width, name=f"dense_{li}")(h))
            out = Linear(a * p, name="out")(h)
        else:
            om = as_tuple2(obs_mask(self.spec))
            h = obs
            for li, width in enumerate(self.hidden):
                layer = StackedDense(width, n, in_mask=om if li == 0 else None,
                                     name=f"dense_{li}")
                h = jax.nn.relu(layer(h))
            out = StackedDense(a * p, n, name="out")(h)
        return out.reshape(n, b, a, p)


class GRUCell(nn.Module):
    """PyTorch's ``nn.GRUCell`` (pymarl's agent), gates in torch's order r, z, n:

    r = sigmoid(W_ir x + b_ir + W_hr h + b_hr), z = sigmoid(W_iz x + b_iz + W_hz h + b_hz),
    n = tanh(W_in x + b_in + r * (W_hn h + b_hn)), h' = (1 - z) * n + z * h.

    x [..., F], h [..., H] -> h' [..., H]; parameters ``ih`` (kernel [F, 3H]) and ``hh``
    (kernel [H, 3H]), each with a bias [3H] (torch's weight_ih / weight_hh transposed).
    """

    features: int

    @nn.compact
    def __call__(self, h: jax.Array, x: jax.Array) -> jax.Array:
        gi = Linear(3 * self.features, name="ih")(x)
        gh = Linear(3 * self.features, name="hh")(h)
        i_r, i_z, i_n = jnp.split(gi, 3, axis=-1)
        h_r, h_z, h_n = jnp.split(gh, 3, axis=-1)
        r = jax.nn.sigmoid(i_r + h_r)
        z = jax.nn.sigmoid(i_z + h_z)
        n = jnp.tanh(i_n + r * h_n)
        return (1.0 - z) * n + z * h


class LSTMCell(nn.Module):
    """PyTorch's ``nn.LSTMCell``, gates in torch's order i, f, g, o:

    i = sigmoid(W_ii x + b_ii + W_hi h + b_hi), f = sigmoid(...), g = tanh(...),
    o = sigmoid(...), c' = f * c + i * g, h' = o * tanh(c').

    The carry is one array [..., 2H] = [h ; c] (so that a recurrent agent's memory has one
    leaf whatever its cell); x [..., F] -> carry' [..., 2H]. Parameters ``ih`` (kernel
    [F, 4H]) and ``hh`` (kernel [H, 4H]), each with a bias [4H].
    """

    features: int

    @nn.compact
    def __call__(self, carry: jax.Array, x: jax.Array) -> jax.Array:
        h, c = jnp.split(carry, 2, axis=-1)
        gates = Linear(4 * self.features, name="ih")(x) + Linear(4 * self.features, name="hh")(h)
        i, f, g, o = jnp.split(gates, 4, axis=-1)
        c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
        h = jax.nn.sigmoid(o) * jnp.tanh(c)
        return jnp.concatenate([h, c], axis=-1)


RNN_CELLS = ("gru", "lstm")


def carry_width(cell: str, hidden: int) -> int:
    """Width of a recurrent agent's carry: H for the GRU, 2H ([h ; c]) for the LSTM."""
    return 2 * hidden if cell == "lstm" else hidden


class RecurrentQNetwork(nn.Module):
    """pymarl's recurrent agent (baselines spec §9.2), one network shared by all agents:
    x_i = [o_i zero-padded to D ; onehot_A(a_i^{t-1}) (zeros at t = 0; with ``last_action``) ;
    onehot_N(i)] -> Linear(H), ReLU -> GRUCell(H) (or ``cell="lstm"``: LSTMCell(H), C2E's
    wording) -> Linear(A x P).

    One step for every agent: obs [N, B, D], prev_action int32 [N, B] (-1 = none, the
    episode start), carry h [N, B, W] (W = `carry_width`: H, or 2H for the LSTM's [h ; c])
    -> (values [N, B, A, P], h' [N, B, W]). PyTorch's default init throughout
    (`torch_init`: every layer's fan-in is D + A + N or H, so the cell gets torch's
    U(+-1/sqrt(H))).
    """

    spec: EnvSpec
    hidden: int = 64
    num_particles: int = 1
    last_action: bool = True
    cell: str = "gru"

    @nn.compact
    def __call__(self, obs: jax.Array, prev_action: jax.Array, h: jax.Array):
        n, d, a = self.spec.num_agents, self.spec.max_obs_dim, self.spec.max_action_dim
        chex.assert_shape(obs, (n, None, d))
        b = obs.shape[1]
        chex.assert_shape(prev_action, (n, b))
        chex.assert_shape(h, (n, b, carry_width(self.cell, self.hidden)))
        parts = [obs]
        if self.last_action:
            parts.append(jax.nn.one_hot(prev_action, a, dtype=obs.dtype))
        parts.append(jnp.broadcast_to(jnp.eye(n, dtype=obs.dtype)[:, None, :], (n, b, n)))
        x = jax.nn.relu(Linear(self.hidden, name="fc1")(jnp.concatenate(parts, axis=-1)))
        if self.cell == "lstm":
            h = LSTMCell(self.hidden, name="lstm")(h.astype(x.dtype), x)
            top = h[..., :self.hidden]
        else:
            h = top = GRUCell(self.hidden, name="gru")(h.astype(x.dtype), x)
        out = Linear(a * self.num_particles, name="out")(top)
        return out.reshape(n, b, a, self.num_particles), h


def num_inputs(spec: EnvSpec, share_params: bool) -> int:
    """Input width of the first layer: D + N shared (with the agent ID), D otherwise."""
    return spec.max_obs_dim + (spec.num_agents if share_params else 0)
