"""MAD3PG: MADDPG (discrete, `c2e_jax.algos.maddpg`) with a C51 / D4PG categorical critic
(baselines spec §3).

Everything but the critic head is MADDPG's update: same networks (the critic's output layer
has K atom logits), same greedy target actions, same straight-through policy step.

* Critic: p_i(x) = softmax(logits) over the support z_k = v_min + k dz, k = 0..K-1,
  dz = (v_max - v_min) / (K - 1); Q_i(x) = sum_k p_k z_k (spec §3.1).
* Target (spec §3.2): the target critic's p_bar at [o'; a'], projected onto the support
  after T z_k = clip(r + gamma (1 - d) z_k, v_min, v_max) (`categorical_projection`).
* Loss: categorical cross-entropy -sum_j m_j log p_j([o; a]) (log-softmax of the logits).
* Policy: ascends the expected value sum_k p_k z_k (spec §3.3).
* Rewards: raw by default (a fixed support needs a stationary scale, spec §3.4);
  ``reward_norm=buffer`` standardises and uses [-300, 300].
* Support: ``algo=mad3pg`` sets ``v_min``/``v_max`` per task (its registry entry's task
  presets, `TASK_SUPPORTS`): the discounted-return range of the task's per-step rewards,
  Co-Comm [-290, 0], Rover-Tower [-240, 590], Co-TC [-160, 110]. With raw rewards any other
  use needs both fields (the learner never guesses the task from its shapes).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from c2e_jax.algos import base, maddpg
from c2e_jax.algos.maddpg import CriticHead, MADDPGConfig
from c2e_jax.types import EnvSpec


def support_from_reward_range(r_lo: float, r_hi: float, gamma: float,
                              step: float = 10.0) -> tuple[float, float]:
    """The support of discounted returns for per-step rewards in [r_lo, r_hi]: the
    infinite-horizon bounds [min(r_lo, 0), max(r_hi, 0)] / (1 - gamma) (a time limit is not
    terminal, so the critic bootstraps through it), rounded outward to multiples of ``step``."""
    lo = min(r_lo, 0.0) / (1.0 - gamma)
    hi = max(r_hi, 0.0) / (1.0 - gamma)
    return (float(np.floor(lo / step + 1e-9) * step) + 0.0,
            float(np.ceil(hi / step - 1e-9) * step) + 0.0)


# The per-task supports of `algo=mad3pg` (its registry entry's task presets): the per-step
# reward range of the paper's Table 2 on the task (min over methods of r_avg - r_std, max of
# r_avg + r_std; our committed cells' 1st-99th percentiles of the per-agent reward lie
# inside it) as discounted returns at gamma 0.99 (`support_from_reward_range`; the numbers
# are in docs/decisions.md and a test recomputes them from experiments.paper_values).
TASK_REWARD_RANGES = {"co_comm": (-2.88, -0.16), "rover_tower": (-2.33, 5.81),
                      "co_tc": (-1.52, 1.03)}
TASK_SUPPORTS = {t: support_from_reward_range(lo, hi, 0.99)
                 for t, (lo, hi) in TASK_REWARD_RANGES.items()}
# The supports before the presets existed (spec §3.4: [-800, 0], [-400, 1000], [-200, 400]),
# keyed by the task's (obs_dims, action_dims): used only for v_min = v_max = None, i.e. to
# rebuild runs saved before 2026-12-23 exactly as they ran.
STANDARDISED_SUPPORT = (-300.0, 300.0)  # spec §3.4, reward_norm="buffer"


@dataclasses.dataclass(frozen=True)
class MAD3PGConfig(MADDPGConfig):
    """MADDPGConfig plus the categorical critic (profile H: K = 51, per-task support, raw
    rewards).

    num_atoms: K atoms of the support (C51 / D4PG / TF2M: 51; option 101).
    v_min, v_max: support bounds; both None = by task (module docstring), both set = that
      support (v_min < v_max).
    reward_norm: "none" (raw, default here) or "buffer" (standardised; support [-300, 300]).
    """

    reward_norm: str = base.field(
        "none", "none = raw rewards (MAD3PG default, fixed support); buffer = whole-buffer "
        "standardisation with support [-300, 300]")
    num_atoms: int = base.field(51, "number K of atoms of the categorical critic (C51 / D4PG: 51)")
    v_min: float | None = base.field(
        None, "lowest atom (algo=mad3pg sets it by task: Co-Comm -290, Rover-Tower -240, Co-TC "
        "-160; None: [-300, 300] with reward_norm=buffer, else required)")
    v_max: float | None = base.field(
        None, "highest atom (algo=mad3pg sets it by task: Co-Comm 0, Rover-Tower 590, Co-TC 110; "
        "None: [-300, 300] with reward_norm=buffer, else required)")

    def __post_init__(self):
        super().__post_init__()
        where = type(self).__name__
        base.check_positive_ints(self, ("num_atoms",), where)
        if self.num_atoms < 2:
            raise ValueError(f"{where}.num_atoms must be an int >= 2, got {self.num_atoms}")
        if (self.v_min is None) != (self.v_max is None):
            raise ValueError(f"{where}.v_min and {where}.v_max must both be None (support by "
                             f"task) or both numbers, got {self.v_min!r}, {self.v_max!r}")
        if self.v_min is not None:
            base.coerce_finite_floats(self, ("v_min", "v_max"), where)
            if not self.v_min < self.v_max:
                raise ValueError(f"{where}.v_min must be < {where}.v_max, got "
                                 f"{self.v_min} and {self.v_max}")


def support_bounds(cfg: MAD3PGConfig, spec: EnvSpec) -> tuple[float, float]:
    """(v_min, v_max): the config's, else [-300, 300] for standardised rewards; ValueError
    for raw rewards without explicit bounds (``algo=mad3pg`` sets them per task)."""
    if cfg.v_min is not None:
        return cfg.v_min, cfg.v_max
    if cfg.reward_norm == "buffer":
        return STANDARDISED_SUPPORT
    raise ValueError(
        f"MAD3PGConfig.v_min / MAD3PGConfig.v_max: no support given for raw rewards (task "
        f"with obs_dims {spec.obs_dims}, action_dims {spec.action_dims}; algo=mad3pg sets one "
        "for co_comm, rover_tower and co_tc: mad3pg.TASK_SUPPORTS); set algo.v_min= and "
        "algo.v_max=, or algo.reward_norm=buffer")


def atoms(cfg: MAD3PGConfig, spec: EnvSpec, dtype=jnp.float32) -> jax.Array:
    """The support z [K], z_k = v_min + k (v_max - v_min) / (K - 1)."""
    lo, hi = support_bounds(cfg, spec)
    return jnp.asarray(lo + np.arange(cfg.num_atoms) * ((hi - lo) / (cfg.num_atoms - 1)), dtype)


def categorical_projection(p_next: jax.Array, r: jax.Array, discount: jax.Array,
                           v_min: float, v_max: float, method: str | None = None):
    """Project the distribution r + discount * Z_bar onto the support (spec §3.2).

    Args:
      p_next: [..., K] target probabilities p_bar_k on z_k = v_min + k dz.
      r, discount: [...] reward and gamma (1 - d).
      method: "scatter" or "triangle" (equal results; None = "scatter" on CPU, where it is
        ~6x faster, "triangle" elsewhere, where a scatter-add with repeated indices runs
        with atomics and is not bitwise reproducible).
    Returns (m [..., K], clipped [..., K] bool). With T z_k = clip(r + discount z_k, v_min,
    v_max) and b_k = (T z_k - v_min) / dz in [0, K - 1], l = floor(b_k), u = ceil(b_k): m_l +=
    p_k (u - b_k) and m_u += p_k (b_k - l); when b_k is an integer (l = u) all of p_k goes to
    l ("scatter"); equivalently m_j = sum_k p_k max(0, 1 - |b_k - j|) ("triangle").
    ``clipped`` marks the atoms whose r + discount z_k lay outside [v_min, v_max].
    """
    k = p_next.shape[-1]
    dz = (v_max - v_min) / (k - 1)
    z = v_min + jnp.arange(k, dtype=p_next.dtype) * dz
    tz = r[..., None] + discount[..., None] * z
    clipped = (tz < v_min) | (tz > v_max)
    b = jnp.clip((jnp.clip(tz, v_min, v_max) - v_min) / dz, 0.0, k - 1)
    method = method or ("scatter" if jax.default_backend() == "cpu" else "triangle")
    if method == "triangle":
        tri = jnp.maximum(0.0, 1.0 - jnp.abs(b[..., :, None] - jnp.arange(k, dtype=b.dtype)))
        return jnp.einsum("...k,...kj->...j", p_next, tri), clipped
    if method != "scatter":
        raise ValueError(f"categorical_projection: method must be 'scatter', 'triangle' or "
                         f"None, got {method!r}")
    lo, hi = jnp.floor(b), jnp.ceil(b)
    w_lo = (hi - b) + (lo == hi).astype(b.dtype)
    w_hi = b - lo
    flat = p_next.reshape(-1, k)
    rows = jnp.arange(flat.shape[0])[:, None]
    m = (jnp.zeros_like(flat)
         .at[rows, lo.astype(jnp.int32).reshape(-1, k)].add(flat * w_lo.reshape(-1, k))
         .at[rows, hi.astype(jnp.int32).reshape(-1, k)].add(flat * w_hi.reshape(-1, k)))
    return m.reshape(p_next.shape), clipped


# ----------------------------------------------------------------------------- head


def _value(out, cfg, spec):
    """Q = sum_k softmax(logits)_k z_k: out [N, B, K] -> [N, B]."""
    return jax.nn.softmax(out, axis=-1) @ atoms(cfg, spec, out.dtype)


def _target(next_out, r, discount, cfg, spec):
    """Projected target m [N, B, K], its mean sum_j m_j z_j [N, B], and the clip diagnostics
    (fraction of target atoms r + gamma z_k outside the support, unweighted and weighted by
    p_bar)."""
    lo, hi = support_bounds(cfg, spec)
    p_next = jax.nn.softmax(next_out, axis=-1)
    m, clipped = categorical_projection(p_next, r, discount, lo, hi)
    clipped = clipped.astype(m.dtype)
    metrics = {"target_clip_frac": jnp.mean(clipped),
               "target_clip_mass": jnp.mean(jnp.sum(p_next * clipped, axis=-1))}
    return m, m @ atoms(cfg, spec, m.dtype), metrics


def cross_entropy_loss(out, m):
    """mean_b -sum_j m_j log p_j per agent: out [N, B, K] logits, m [N, B, K] -> [N]."""
    return -jnp.mean(jnp.sum(m * jax.nn.log_softmax(out, axis=-1), axis=-1), axis=-1)


def _check(cfg, spec):
    support_bounds(cfg, spec)


CATEGORICAL_HEAD = CriticHead("categorical", MAD3PGConfig, lambda cfg: cfg.num_atoms, _value,
                              _target, cross_entropy_loss, _check,
                              ("target_clip_frac", "target_clip_mass"))


def update_flops(cfg: MAD3PGConfig, spec: EnvSpec, batch: int) -> dict:
    """Analytic matmul FLOPs of one MAD3PG update (`maddpg.mlp_update_flops` with K critic
    outputs). The projection is not counted: a scatter on CPU; elsewhere its triangle kernel
    adds 2 N B K^2."""
    return maddpg.mlp_update_flops(cfg, spec, batch, cfg.num_atoms)


LEARNER = maddpg.make_learner(
    "mad3pg", MAD3PGConfig, CATEGORICAL_HEAD,
    "MAD3PG: MADDPG with a C51 categorical critic (51 atoms, per-task support, raw rewards)",
    update_flops)


def _algos() -> dict:
    from c2e_jax.algos import Algo

    return {"mad3pg": Algo("mad3pg", LEARNER, {},
                           "MAD3PG = MADDPG with a categorical (C51) critic: 51 atoms, a "
                           "support by task from its reward range (docs/decisions.md), raw "
                           "rewards",
                           task_overrides={t: {"v_min": lo, "v_max": hi}
                                           for t, (lo, hi) in TASK_SUPPORTS.items()})}


ALGOS = _algos()

__all__ = ["ALGOS", "LEARNER", "MAD3PGConfig", "atoms", "categorical_projection",
           "support_bounds", "update_flops"]
