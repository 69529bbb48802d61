"""Physics of the MAAC fork of the multi-agent particle engine, as pure JAX functions.

Everything here works on one environment (no batch axis); use ``jax.vmap`` for many.
Constants and equations follow the spec §1 (FORK = shariqiqbal2810/multiagent-particle-envs):

* one-hot movement: index 1 = +x, 2 = -x, 3 = +y, 4 = -y, 0 = no-op; ``u = s * (a1 - a2, a3 - a4)``
  with sensitivity ``s = accel`` if set, else 5;
* action force ``F = m * accel * u`` (FORK; ``F = m * u`` without accel), so accel counts twice;
* contact force between colliding entities ``a, b``:
  ``pi = k * logaddexp(0, -(d - d_min) / k)``, ``F = c * pi * (p_a - p_b) / d``, mass-weighted:
  ``F_a += (m_b / m_a) F``, ``F_b -= (m_a / m_b) F``;
* semi-implicit Euler: ``v <- (1 - damping) v``; ``v <- v + F / m * dt``; speed cap;
  ``p <- p + v dt``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

DT = 0.1
DAMPING = 0.25
CONTACT_FORCE = 100.0
CONTACT_MARGIN = 1e-3
DEFAULT_SENSITIVITY = 5.0


def move_direction(actions: jax.Array, dtype) -> jax.Array:
    """Unit movement vector of each one-hot action index.

    Args:
      actions: [M] int, 0 no-op, 1 +x, 2 -x, 3 +y, 4 -y (anything else acts as a no-op).
      dtype: float dtype of the result.
    Returns:
      [M, 2] with entries in {-1, 0, 1}.
    """
    ux = (actions == 1).astype(dtype) - (actions == 2).astype(dtype)
    uy = (actions == 3).astype(dtype) - (actions == 4).astype(dtype)
    return jnp.stack([ux, uy], axis=-1)


def action_force(actions: jax.Array, mass, accel, dtype) -> jax.Array:
    """FORK action force ``F = g * s * e`` of movers.

    Args:
      actions: [M] int one-hot indices.
      mass: scalar or [M] masses.
      accel: None (sensitivity 5, gain m) or a float (sensitivity accel, gain m * accel).
    Returns:
      [M, 2] forces.
    """
    e = move_direction(actions, dtype)
    mass = jnp.asarray(mass, dtype)
    if mass.ndim == 1:
        mass = mass[:, None]
    if accel is None:
        return mass * (DEFAULT_SENSITIVITY * e)
    return (mass * accel) * (accel * e)


def contact_forces(pos: jax.Array, size, mass, base_force=None, token=None) -> jax.Array:
    """Mass-weighted contact forces among a group of colliding, movable entities.

    Floating-point operations follow the fork's order (``F = c * delta / d * pi``, the
    contributions added to the action force one partner at a time in entity order), so
    that float64 rollouts with many contacts stay within ~1e-13 of the original.

    Args:
      pos: [M, 2] positions.
      size: [M] radii (static numpy or array).
      mass: [M] masses (static numpy or array).
      base_force: [M, 2] force to add the contacts to (e.g. the action force), or None.
      token: optional traced int: materialise the pairwise forces (see ``materialize``).
    Returns:
      [M, 2] ``base_force`` plus the total contact force on each entity. Coincident
      entities (d = 0, NaN in the original) exert no force on each other here.
    """
    dtype = pos.dtype
    m = pos.shape[0]
    size = np.asarray(size, np.float64)
    mass = np.asarray(mass, np.float64)
    dmin = jnp.asarray(size[:, None] + size[None, :], dtype)  # static [M, M]
    ratio = jnp.asarray(mass[None, :] / mass[:, None], dtype)  # m_j / m_i, static [M, M]
    delta = pos[:, None, :] - pos[None, :, :]  # [M, M, 2]: p_i - p_j
    dist = jnp.sqrt(delta[..., 0] * delta[..., 0] + delta[..., 1] * delta[..., 1])
    pen = jnp.logaddexp(0.0, -(dist - dmin) / CONTACT_MARGIN) * CONTACT_MARGIN
    off = dist > 0  # the diagonal (and coincident bodies) exert no force
    safe = jnp.where(off, dist, 1.0)
    f = (CONTACT_FORCE * delta) / safe[..., None] * pen[..., None]
    f = jnp.where(off[..., None], ratio[..., None] * f, 0.0)  # [M, M, 2] force on i from j
    if token is not None:
        f = materialize(f, token)
    total = jnp.zeros((m, 2), dtype) if base_force is None else base_force
    for j in range(m):  # static, small: keeps the original's summation order
        total = total + f[:, j]
    return total


def integrate(pos, vel, force, mass, max_speed=None):
    """One semi-implicit Euler step of movable entities.

    Args:
      pos, vel, force: [M, 2].
      mass: scalar or [M].
      max_speed: None or float speed cap.
    Returns:
      (pos, vel), each [M, 2].
    """
    dtype = pos.dtype
    mass = jnp.asarray(mass, dtype)
    if mass.ndim == 1:
        mass = mass[:, None]
    vel = vel * (1.0 - DAMPING)
    vel = vel + (force / mass) * DT
    if max_speed is not None:
        speed = jnp.sqrt(vel[:, 0] * vel[:, 0] + vel[:, 1] * vel[:, 1])[:, None]
        over = speed > max_speed
        vel = jnp.where(over, vel / jnp.where(over, speed, 1.0) * max_speed, vel)
    pos = pos + vel * DT
    return pos, vel


def norm2(x: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis of size 2: [..., 2] -> [...]."""
    return jnp.sqrt(x[..., 0] * x[..., 0] + x[..., 1] * x[..., 1])


def ranks(keys: jax.Array) -> jax.Array:
    """Stable ascending ranks along the last axis from pairwise comparisons.

    ``rank_j = #{k : key_k < key_j or (key_k == key_j and k < j)}``: a permutation of
    ``0..K-1`` equal to the inverse of a stable argsort. The sum over ``k`` is unrolled
    (K is small and static), which on XLA:CPU is much faster than ``argsort`` or a reduce.

    Args:
      keys: [..., K].
    Returns:
      [..., K] int32 ranks.
    """
    k = keys.shape[-1]
    idx = np.arange(k)
    out = jnp.zeros(keys.shape, jnp.int32)
    for j in range(k):
        kj = keys[..., j : j + 1]
        out = out + ((kj < keys) | ((kj == keys) & (j < idx))).astype(jnp.int32)
    return out


def off_diagonal(x: jax.Array) -> jax.Array:
    """Drop the diagonal of the two leading axes: [n, n, ...] -> [n, n - 1, ...].

    Row ``s`` keeps ``x[s, j]`` for ``j != s`` in increasing ``j`` (static slices only).
    """
    n = x.shape[0]
    rows = [jnp.concatenate([x[s, :s], x[s, s + 1 :]], axis=0) for s in range(n)]
    return jnp.stack(rows)


def materialize(x, token: jax.Array):
    """Identity on a pytree that XLA cannot fuse into its consumers.

    XLA:CPU fuses cheap producers into every consumer and recomputes them per element; for
    ranks feeding gathers that multiplies the work by ~50. Passing the value through a
    ``while_loop`` whose trip count (0 or 1) depends on ``token`` (any traced int, e.g. the
    step counter) forces it into a buffer. Both trip counts return ``x`` unchanged.
    """
    n = jnp.minimum(jnp.asarray(token, jnp.int32), 0) + 1

    def body(c):
        i, y = c
        zero = i // 1024  # 0 on the only iteration; not provably so for XLA
        return i + 1, jax.tree.map(lambda a: a + zero.astype(a.dtype), y)

    return jax.lax.while_loop(lambda c: c[0] < n, body, (jnp.zeros((), jnp.int32), x))[1]


def inverse_ranks(rank: jax.Array, start: int = 0) -> jax.Array:
    """Source index of each rank: [..., K] permutation -> [..., K - start] int32.

    ``out[..., r - start] = j`` where ``rank[..., j] = r`` (unrolled over the K candidates).
    """
    k = rank.shape[-1]
    src = []
    for r in range(start, k):
        acc = jnp.zeros(rank.shape[:-1], jnp.int32)
        for j in range(1, k):  # j = 0 contributes 0
            acc = acc + jnp.where(rank[..., j] == r, j, 0)
        src.append(acc)
    return jnp.stack(src, axis=-1)


def take_items(feat: jax.Array, src: jax.Array) -> jax.Array:
    """``out[..., r, :] = feat[..., src[..., r], :]``: [..., K, F], [..., R] -> [..., R, F]."""
    return jnp.take_along_axis(feat, src[..., None], axis=-2, mode="promise_in_bounds")


def sort_by_rank(feat: jax.Array, rank: jax.Array, start: int = 0, token=None) -> jax.Array:
    """Reorder items by their ranks: ``out[..., r, :] = feat[..., j, :]`` where ``rank_j = r``.

    Args:
      feat: [..., K, F] items.
      rank: [..., K] int, a permutation of ``0..K-1`` (e.g. from ``ranks``).
      start: first rank to keep (``start = 1`` drops the item of rank 0).
      token: optional traced int; if given, ranks, source indices and items are
        materialised (see ``materialize``) so that XLA does not recompute them per element.
    Returns:
      [..., K - start, F], via the inverse permutation and one small gather.
    """
    if token is not None:
        rank = materialize(rank, token)
    src = inverse_ranks(rank, start)
    if token is not None:
        src, feat = materialize((src, feat), token)
    return take_items(feat, src)


def one_hot(x: jax.Array, n: int, dtype) -> jax.Array:
    """[...] int -> [..., n] float; out-of-range values (e.g. -1 = nothing) give zeros."""
    return (x[..., None] == jnp.arange(n)).astype(dtype)


def _mix32(x: jax.Array) -> jax.Array:
    """A bijective 32-bit integer hash with good avalanche ("lowbias32", C. Wellons)."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


GOLDEN = 0x9E3779B9


def key_uniform(key: jax.Array, n: int, dtype) -> jax.Array:
    """``n`` U[0, 1) samples from a PRNG key, cheaply: [n] of ``dtype``.

    The key's raw words seed a counter-based integer hash (``h_i = mix(mix(s0 + i*phi) ^ s1)``
    with a bijective mixer), so no threefry rounds run: on XLA:CPU threefry dominates the cost
    of a reset of these small tasks. Keys are themselves threefry outputs (``split``), so
    distinct keys give unrelated streams. float32 samples carry 24 random bits, float64 53.
    """
    words = jax.random.key_data(key).reshape(-1).astype(jnp.uint32)
    w0, w1 = words[0], words[1]
    for j in range(2, words.shape[0]):  # other key implementations (e.g. rbg, 4 words)
        if j % 2 == 0:
            w0 = w0 ^ _mix32(words[j])
        else:
            w1 = w1 ^ _mix32(words[j])
    s0 = _mix32(w0 + jnp.uint32(GOLDEN))
    s1 = _mix32(w1 ^ s0)
    ctr = jnp.arange(n, dtype=jnp.uint32)
    h = _mix32(_mix32(s0 + ctr * jnp.uint32(GOLDEN)) ^ s1)
    if jnp.dtype(dtype) == jnp.float64:
        h2 = _mix32(h ^ jnp.uint32(0x68E31DA4))
        hi = (h >> 5).astype(jnp.float64)
        lo = (h2 >> 6).astype(jnp.float64)
        return (hi * 67108864.0 + lo) * (2.0**-53)
    return (h >> 8).astype(dtype) * jnp.asarray(2.0**-24, dtype)


def discrete(u: jax.Array, k: int) -> jax.Array:
    """Map U[0, 1) samples to uniform integers in ``0..k-1`` (int32, same shape).

    ``floor(u * k)``: with float32 uniforms (23 random mantissa bits) each value's probability
    is within 2^-23 of 1/k. One ``uniform`` draw split into continuous and discrete parts is
    much cheaper on CPU than several ``split``/``randint`` calls.
    """
    return jnp.minimum(jnp.floor(u * k), k - 1).astype(jnp.int32)
