"""Networks of C2E-MARL (flax.linen), with every per-agent parameter stacked on an agent axis.

Layout conventions (agent-major inside the learner, so one batched einsum serves all agents):

- N agents, B samples, D = max obs dim, A = max action dim, H = encoder width,
  E = 2H embedding width (the Q head input), K ensemble members.
- observations ``[N, B, D]`` (zero-padded), one-hot actions ``[N, B, A]`` (zero-padded).
- a stacked kernel is ``[N, F_in, F_out]``; padded rows/columns are initialised to zero and
  receive zero gradients, so they stay zero (the weight decay of zero is zero).
- the ensemble is the vmap of one `CriticMember` over stacked parameters ``[K, ...]``
  (`ensemble_apply`), never a Python loop over members.

Initialisation follows PyTorch's default Linear init (MAAC): weights and biases
``U(-1/sqrt(fan_in), 1/sqrt(fan_in))`` with the agent's true fan-in.
"""

from __future__ import annotations

from collections.abc import Sequence

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from c2e_jax.types import EnvSpec

NEG_INF = -1e9  # finite "minus infinity" for masked logits (keeps 0 * logp finite)


# ----------------------------------------------------------------------------- masks


def obs_mask(spec: EnvSpec) -> np.ndarray:
    """[N, D] float32, 1 where the padded observation feature exists."""
    d = np.arange(spec.max_obs_dim)
    return (d[None, :] < np.asarray(spec.obs_dims)[:, None]).astype(np.float32)


def action_mask(spec: EnvSpec) -> np.ndarray:
    """[N, A] float32, 1 where the padded action exists."""
    a = np.arange(spec.max_action_dim)
    return (a[None, :] < np.asarray(spec.action_dims)[:, None]).astype(np.float32)


def _as_tuple2(m: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(m))


# ----------------------------------------------------------------------------- primitives


def leaky_relu(x: jax.Array, slope: float) -> jax.Array:
    return jnp.where(x >= 0, x, slope * x)


def batch_norm(x: jax.Array, mask: jax.Array | np.ndarray, eps: float):
    """Affine-free BatchNorm in training mode over the batch axis.

    Args:
      x: [N, B, F]; mask: [N, F] (1 = real feature).
    Returns:
      (normalised x [N, B, F] (padded features exactly 0), batch mean [N, F],
       biased batch variance [N, F]).
    """
    mean = jnp.mean(x, axis=1)
    var = jnp.mean(jnp.square(x - mean[:, None]), axis=1)
    y = (x - mean[:, None]) * jax.lax.rsqrt(var[:, None] + eps)
    return y * mask[:, None, :], mean, var


def normalise_with_stats(x: jax.Array, mean: jax.Array, var: jax.Array, mask, eps: float):
    """Eval-mode normalisation with running statistics. x [..., N, F]; mean, var, mask [N, F]."""
    return (x - mean) * jax.lax.rsqrt(var + eps) * mask


def dropout(key: jax.Array, x: jax.Array, rate: jax.Array) -> jax.Array:
    """Inverted dropout with a *traced* rate (so it can be a swept pytree leaf).

    rate must lie in [0, 1); ``rate = 0`` is the identity.
    """
    keep = 1.0 - rate
    m = jax.random.bernoulli(key, keep, x.shape)
    return jnp.where(m, x / keep, jnp.zeros_like(x))


def _stacked_init(in_mask: np.ndarray, out_mask: np.ndarray, fan_in: np.ndarray, bias: bool):
    """Initializer U(+-1/sqrt(fan_in_i)) per agent, zero on padded rows/columns."""

    def init(key, shape, dtype=jnp.float32):
        bound = (1.0 / np.sqrt(np.maximum(fan_in, 1))).astype(np.float32)
        if bias:  # shape [N, F_out]
            w = jax.random.uniform(key, shape, dtype, -1.0, 1.0) * bound[:, None]
            return w * out_mask
        w = jax.random.uniform(key, shape, dtype, -1.0, 1.0) * bound[:, None, None]
        return w * in_mask[:, :, None] * out_mask[:, None, :]

    return init


class StackedDense(nn.Module):
    """N independent dense layers applied as one batched einsum.

    x [N, B, F_in] -> [N, B, F_out]. ``in_mask`` [N, F_in] / ``out_mask`` [N, F_out] (tuples of
    0/1) mark real rows/columns; None = all real.
    """

    features: int
    num_agents: int
    in_mask: tuple | None = None
    out_mask: tuple | None = None
    use_bias: bool = True

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        n, f_in, f_out = self.num_agents, x.shape[-1], self.features
        im = np.ones((n, f_in), np.float32) if self.in_mask is None else np.asarray(
            self.in_mask, np.float32)
        om = np.ones((n, f_out), np.float32) if self.out_mask is None else np.asarray(
            self.out_mask, np.float32)
        fan = im.sum(-1)
        kernel = self.param("kernel", _stacked_init(im, om, fan, False), (n, f_in, f_out))
        y = jnp.einsum("nbf,nfh->nbh", x, kernel)
        if self.use_bias:
            y = y + self.param("bias", _stacked_init(im, om, fan, True), (n, f_out))[:, None]
        return y


# ----------------------------------------------------------------------------- actor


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
            im = _as_tuple2(obs_mask(self.spec)) if li == 0 else None
            h = leaky_relu(StackedDense(width, n, in_mask=im, name=f"dense_{li}")(h), self.slope)
        raw = StackedDense(self.spec.max_action_dim, n, out_mask=_as_tuple2(amask),
                           name="logits")(h)
        masked = jnp.where(amask[:, None, :] > 0, raw, NEG_INF)
        return masked, raw


# ----------------------------------------------------------------------------- critic


def _torch_uniform(fan_in: int):
    b = 1.0 / np.sqrt(fan_in)
    return lambda key, shape, dtype=jnp.float32: jax.random.uniform(key, shape, dtype, -b, b)


class CriticMember(nn.Module):
    """One ensemble member: MAAC's attention critic with the encoder f_psi(o, a^-i) split out.

    Parameters (per member):
      enc_sa_kernel [N, D+A, H], enc_sa_bias [N, H]: state-action encoders E_j (shared group)
      enc_s_kernel [N, D, H], enc_s_bias [N, H]:     state encoders S_i
      key [H, H], query [H, H], value [H, H], value_bias [H]: attention, shared by agents
      head1_kernel [N, 2H, Hc], head1_bias [N, Hc], head2_kernel [N, Hc, A], head2_bias [N, A]
      nce_W [N, 2H, 2H] (only if ``contrastive``): the bilinear similarity W_ij of Eq. 9.
    """

    spec: EnvSpec
    hidden: int = 128
    critic_hidden: int = 128
    heads: int = 4
    slope: float = 0.01
    contrastive: bool = True

    def setup(self):
        n, d, a, h = (self.spec.num_agents, self.spec.max_obs_dim, self.spec.max_action_dim,
                      self.hidden)
        om, am = obs_mask(self.spec), action_mask(self.spec)
        sa_mask = np.concatenate([om, am], axis=1)
        ones_h = np.ones((n, h), np.float32)
        self.enc_sa_kernel = self.param(
            "enc_sa_kernel", _stacked_init(sa_mask, ones_h, sa_mask.sum(-1), False), (n, d + a, h))
        self.enc_sa_bias = self.param(
            "enc_sa_bias", _stacked_init(sa_mask, ones_h, sa_mask.sum(-1), True), (n, h))
        self.enc_s_kernel = self.param(
            "enc_s_kernel", _stacked_init(om, ones_h, om.sum(-1), False), (n, d, h))
        self.enc_s_bias = self.param(
            "enc_s_bias", _stacked_init(om, ones_h, om.sum(-1), True), (n, h))
        self.key = self.param("key", _torch_uniform(h), (h, h))
        self.query = self.param("query", _torch_uniform(h), (h, h))
        self.value = self.param("value", _torch_uniform(h), (h, h))
        self.value_bias = self.param("value_bias", _torch_uniform(h), (h,))
        hc, ones_hc = self.critic_hidden, np.ones((n, self.critic_hidden), np.float32)
        ones_e = np.ones((n, 2 * h), np.float32)
        self.head1_kernel = self.param(
            "head1_kernel", _stacked_init(ones_e, ones_hc, ones_e.sum(-1), False), (n, 2 * h, hc))
        self.head1_bias = self.param(
            "head1_bias", _stacked_init(ones_e, ones_hc, ones_e.sum(-1), True), (n, hc))
        self.head2_kernel = self.param(
            "head2_kernel", _stacked_init(ones_hc, am, ones_hc.sum(-1), False), (n, hc, a))
        self.head2_bias = self.param(
            "head2_bias", _stacked_init(ones_hc, am, ones_hc.sum(-1), True), (n, a))
        if self.contrastive:
            self.nce_W = self.param(
                "nce_W", lambda k, s: jnp.broadcast_to(jnp.eye(2 * h), s), (n, 2 * h, 2 * h))

    def encode(self, x_sa: jax.Array, drop_key: jax.Array | None = None, rate=0.0):
        """Joint-information encoder f_psi: normalised [o; a] -> embeddings z_i.

        Args:
          x_sa: [N, B, D+A] batch-normalised observation and one-hot action of every agent.
          drop_key: PRNG key of this pass's dropout mask (None = no dropout).
          rate: dropout probability (traced scalar allowed).
        Returns:
          z [N, B, 2H] = [s_i ; attention_i] (the Q head input of agent i),
          attention regulariser [N]: sum_h mean_{b, j != i} logit^2 (unscaled logits).
        """
        n, d, h = self.spec.num_agents, self.spec.max_obs_dim, self.hidden
        chex.assert_shape(x_sa, (n, None, d + self.spec.max_action_dim))
        b = x_sa.shape[1]
        nh, dk = self.heads, h // self.heads
        # fused state-action + state encoder: one [N, D+A, 2H] matmul (state rows see only o)
        s_kernel = jnp.concatenate(
            [self.enc_s_kernel, jnp.zeros((n, self.spec.max_action_dim, h))], axis=1)
        kernel = jnp.concatenate([self.enc_sa_kernel, s_kernel], axis=2)
        bias = jnp.concatenate([self.enc_sa_bias, self.enc_s_bias], axis=1)
        es = leaky_relu(jnp.einsum("nbf,nfh->nbh", x_sa, kernel) + bias[:, None], self.slope)
        if drop_key is not None:
            es = dropout(drop_key, es, rate)
        e, s = es[..., :h], es[..., h:]
        # keys and values of all heads in one matmul, queries from the state encoding
        kv = jnp.einsum("nbh,hf->nbf", e, jnp.concatenate([self.key, self.value], axis=1))
        k = kv[..., :h].reshape(n, b, nh, dk)
        v = leaky_relu(kv[..., h:] + self.value_bias, self.slope).reshape(n, b, nh, dk)
        q = jnp.einsum("nbh,hf->nbf", s, self.query).reshape(n, b, nh, dk)
        logits = jnp.einsum("ibhd,jbhd->bhij", q, k)  # [B, heads, N(i), N(j)]
        off = 1.0 - np.eye(n, dtype=np.float32)  # j != i
        w = jax.nn.softmax(jnp.where(off > 0, logits / np.sqrt(dk), NEG_INF), axis=-1)
        x = jnp.einsum("bhij,jbhd->ibhd", w, v).reshape(n, b, h)
        reg = jnp.sum(jnp.square(logits) * off, axis=(0, 3)) / (b * (n - 1))  # [heads, N]
        z = jnp.concatenate([s, x], axis=-1)
        return z, jnp.sum(reg, axis=0)

    def q_head(self, z: jax.Array) -> jax.Array:
        """z [N, B, 2H] -> Q values for all own actions [N, B, A] (padded actions: 0)."""
        h1 = leaky_relu(jnp.einsum("nbe,nec->nbc", z, self.head1_kernel)
                        + self.head1_bias[:, None], self.slope)
        return jnp.einsum("nbc,nca->nba", h1, self.head2_kernel) + self.head2_bias[:, None]

    def similarity(self, anchor: jax.Array, positive: jax.Array) -> jax.Array:
        """Bilinear scores e_b^T W_i e+_c: anchor, positive [N, Bc, 2H] -> [N, Bc, Bc]."""
        aw = jnp.einsum("nbe,nef->nbf", anchor, self.nce_W)
        return jnp.einsum("nbf,ncf->nbc", aw, positive)

    def __call__(self, x_sa: jax.Array, drop_key: jax.Array | None = None, rate=0.0):
        """Full member: returns (q_all [N, B, A], z [N, B, 2H], attention reg [N])."""
        z, reg = self.encode(x_sa, drop_key, rate)
        q = self.q_head(z)
        if self.contrastive:  # touch W so that `init` creates it
            _ = self.similarity(z[:, :2], z[:, :2])
        return q, z, reg


def critic_inputs(obs: jax.Array, act_onehot: jax.Array, spec: EnvSpec, eps: float):
    """Batch-normalised critic input BN([o; a]) [N, B, D+A] from obs [N, B, D], act [N, B, A]."""
    m = np.concatenate([obs_mask(spec), action_mask(spec)], axis=1)
    x, _, _ = batch_norm(jnp.concatenate([obs, act_onehot], axis=-1), m, eps)
    return x


def ensemble_apply(member: CriticMember, params, x_sa: jax.Array, drop_keys=None, rate=0.0,
                   method=None):
    """Evaluate all K members in one vmapped call.

    Args:
      params: member parameters stacked on a leading axis K.
      x_sa: [N, B, D+A] (shared by all members).
      drop_keys: [K] keys (one dropout mask per member) or None.
    Returns the member outputs with a leading K axis.
    """
    fn = method

    def one(p, k):
        return member.apply({"params": p}, x_sa, k, rate, method=fn)

    if drop_keys is None:
        return jax.vmap(lambda p: member.apply({"params": p}, x_sa, None, rate, method=fn))(
            params)
    return jax.vmap(one)(params, drop_keys)


def ensemble_q_head(member: CriticMember, params, z: jax.Array) -> jax.Array:
    """z [K, N, B, 2H] -> [K, N, B, A]."""
    return jax.vmap(lambda p, zz: member.apply({"params": p}, zz, method=CriticMember.q_head))(
        params, z)


def ensemble_similarity(member: CriticMember, params, anchor, positive) -> jax.Array:
    """anchor, positive [K, N, Bc, 2H] -> scores [K, N, Bc, Bc]."""
    return jax.vmap(lambda p, a, b: member.apply({"params": p}, a, b,
                                                 method=CriticMember.similarity))(
        params, anchor, positive)


def count_params(tree) -> int:
    """Number of scalar parameters in a pytree."""
    return int(sum(np.size(x) for x in jax.tree_util.tree_leaves(tree)))
