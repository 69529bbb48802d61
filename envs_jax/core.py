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


def contact_forces(pos: jax.Array, size, mass, base_force=None) -> jax.Array:
    """Mass-weighted contact forces among a group of colliding, movable entities.

    Floating-point operations follow the fork's order (``F = c * delta / d * pi``, the
    contributions added to the action force one partner at a time in entity order), so
    that float64 rollouts with many contacts stay within ~1e-13 of the original.

    Args:
      pos: [M, 2] positions.
      size: [M] radii (static numpy or array).
      mass: [M] masses (static numpy or array).
      base_force: [M, 2] force to add the contacts to (e.g. the action force), or None.
    Returns:
      [M, 2] ``base_force`` plus the total contact force on each entity. Coincident
      entities (d = 0, NaN in the original) exert no force on each other here.
    """
    dtype = pos.dtype
    m = pos.shape[0]
    size = jnp.asarray(size, dtype)
    mass = jnp.asarray(mass, dtype)
    delta = pos[:, None, :] - pos[None, :, :]  # [M, M, 2]: p_i - p_j
    dist = jnp.sqrt(delta[..., 0] * delta[..., 0] + delta[..., 1] * delta[..., 1])
    dmin = size[:, None] + size[None, :]
    pen = jnp.logaddexp(0.0, -(dist - dmin) / CONTACT_MARGIN) * CONTACT_MARGIN
    off = ~jnp.eye(m, dtype=bool) & (dist > 0)
    safe = jnp.where(off, dist, 1.0)
    ratio = mass[None, :] / mass[:, None]  # m_j / m_i
    f = (CONTACT_FORCE * delta) / safe[..., None] * pen[..., None]
    f = jnp.where(off[..., None], ratio[..., None] * f, 0.0)  # [M, M, 2] force on i from j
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
    ``0..K-1`` equal to the inverse of a stable argsort. For small K this is much faster
    than ``argsort`` on XLA:CPU.

    Args:
      keys: [..., K].
    Returns:
      [..., K] int32 ranks.
    """
    k = keys.shape[-1]
    kk = keys[..., None, :]  # key_k along the last axis
    kj = keys[..., :, None]  # key_j
    idx = jnp.arange(k)
    before = (kk < kj) | ((kk == kj) & (idx[None, :] < idx[:, None]))
    return jnp.sum(before, axis=-1, dtype=jnp.int32)


def one_hot(x: jax.Array, n: int, dtype) -> jax.Array:
    """[...] int -> [..., n] float; out-of-range values (e.g. -1 = nothing) give zeros."""
    return (x[..., None] == jnp.arange(n)).astype(dtype)


def uniform(key, shape, dtype, lo, hi):
    """U(lo, hi) samples of the default float dtype."""
    return jax.random.uniform(key, shape, dtype=dtype, minval=lo, maxval=hi)


def random_permutation(key, n: int) -> jax.Array:
    """Uniform random permutation of ``0..n-1`` via ranks of n uniforms: [n] int32."""
    return ranks(jax.random.uniform(key, (n,)))
