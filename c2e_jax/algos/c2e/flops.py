"""Analytic matmul FLOPs of one C2E-MARL `update_step` (for the benchmarks' peak fraction;
checked against XLA's cost analysis in tests/test_bench_flops.py)."""

from __future__ import annotations

from c2e_jax.algos.c2e.config import C2EConfig
from c2e_jax.types import EnvSpec


def update_flops(cfg: C2EConfig, spec: EnvSpec, batch: int) -> dict:
    """Analytic matmul FLOPs (2 m n k per product, padded dims) of one `update_step`.

    A backward pass is counted as 2x its forward (so forward + backward = 3x forward).
    Elementwise work (activations, softmax, Adam) is not counted.
    Returns a dict with the parts and "total".
    """
    n, d, a = spec.num_agents, spec.max_obs_dim, spec.max_action_dim
    h, hc, e, k = cfg.encoder_hidden, cfg.critic_hidden, 2 * cfg.encoder_hidden, cfg.ensemble_size
    dk = h // cfg.attention_heads

    def encode(b):
        enc = 2 * n * b * ((d + a) * h + d * h)
        proj = 2 * n * b * (h * 2 * h + h * h)  # keys+values, queries
        attn = 2 * 2 * b * cfg.attention_heads * n * n * dk  # logits and weighted sum
        return enc + proj + attn

    def head(b):
        return 2 * n * b * (e * hc + hc * a)

    widths = (d,) + tuple(cfg.actor_hidden) + (a,)
    actor = sum(2 * n * batch * i * o for i, o in zip(widths[:-1], widths[1:], strict=True))
    member = encode(batch) + head(batch)
    parts = {
        "target_actor": actor,
        "target_critic": k * member,
        "critic_fwd_bwd": 3 * k * member,
        "policy_critic_fwd": k * member,
        "actor_fwd_bwd": 3 * actor,
    }
    if cfg.use_contrastive:
        bc = min(cfg.contrastive_batch or batch, batch)
        parts["positive_encoder_fwd_bwd"] = 3 * k * encode(bc)
        parts["infonce_fwd_bwd"] = 3 * k * n * (2 * bc * e * e + 2 * bc * bc * e)
    parts["total"] = sum(parts.values())
    return parts
