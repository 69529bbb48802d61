"""`make bench` section "update": learner update throughput against a dense-matmul peak.

For each task's dims (co_comm, rover_tower, co_tc) at batch 1024 and K in (1, 5) (defaults
otherwise: InfoNCE on, full-batch negatives), this measures updates/s of the jitted
`update_step`, its compile time, the analytic matmul FLOPs of one update (`update_flops`), and
the achieved FLOP/s as a fraction of a dense float32 matmul peak measured in the same run
(a jitted 2048^3 matmul, FLOP/s = 2 m n k / t). Peak and update timings are interleaved and
each reported time is the minimum over repeats, so that load from other processes on the
machine biases both alike.

Run alone: ``python -m experiments.bench_update [tasks=rover_tower,co_tc] [ks=5] [reps=5]``
(prints the JSON dict; progress goes to stderr).
"""

from __future__ import annotations

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from c2e_jax.config import C2EConfig
from c2e_jax.learner import init, update_step
from c2e_jax.types import Batch, EnvSpec

TASKS = {
    "co_comm": EnvSpec((3, 11), (3, 5)),
    "rover_tower": EnvSpec((13, 13, 13, 13, 8, 8, 8, 8), (5,) * 8),
    "co_tc": EnvSpec((86,) * 6 + (84,) * 2, (5,) * 8),
}
BATCH = 1024
PEAK_N = 2048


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


def xla_flops(compiled) -> float:
    """FLOPs of a compiled program by XLA's own cost model (counts elementwise ops too)."""
    ca = compiled.cost_analysis()
    if isinstance(ca, list | tuple):
        ca = ca[0]
    return float(ca["flops"])


def random_batch(key: jax.Array, spec: EnvSpec, b: int) -> Batch:
    """A random replay batch with the Batch layout (padded obs entries zero)."""
    ks = jax.random.split(key, 4)
    n, d = spec.num_agents, spec.max_obs_dim
    m = (np.arange(d)[None] < np.asarray(spec.obs_dims)[:, None]).astype(np.float32)
    acts = jax.random.randint(ks[2], (b, n), 0, 10_000) % jnp.asarray(spec.action_dims)
    return Batch(
        obs=jax.random.normal(ks[0], (b, n, d)) * m,
        actions=acts.astype(jnp.int32),
        rewards=jax.random.normal(ks[3], (b, n)),
        next_obs=jax.random.normal(ks[1], (b, n, d)) * m,
        dones=jnp.zeros((b, n)),
        reward_mean=jnp.zeros(n),
        reward_std=jnp.ones(n),
    )


def _peak_fn():
    x = jax.random.normal(jax.random.key(0), (PEAK_N, PEAK_N), jnp.float32)
    y = jax.random.normal(jax.random.key(1), (PEAK_N, PEAK_N), jnp.float32)
    f = jax.jit(lambda p, q: p @ q)
    jax.block_until_ready(f(x, y))
    return lambda: jax.block_until_ready(f(x, y)), 2.0 * PEAK_N**3


def _time(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def bench_one(task: str, k: int, reps: int, peak, log=print) -> dict:
    spec = TASKS[task]
    cfg = C2EConfig(ensemble_size=k, num_candidates=min(2, k))
    state = init(jax.random.key(0), cfg, spec)
    batch = random_batch(jax.random.key(1), spec, BATCH)
    step = jax.jit(update_step)
    t0 = time.perf_counter()
    compiled = step.lower(state, batch, jax.random.key(2)).compile()
    compile_s = time.perf_counter() - t0
    xla = xla_flops(compiled)
    holder = {"s": state}

    def run_update():
        s, m = compiled(holder["s"], batch, jax.random.key(3))
        jax.block_until_ready(m)
        holder["s"] = s

    run_update()  # warm-up
    peak_fn, peak_flops = peak
    t_up, t_pk = [], []
    for _ in range(reps):
        for _ in range(3):  # the peak is cheap: sample it more often for a stable minimum
            t_pk.append(_time(peak_fn))
        t_up.append(_time(run_update))
    flops = update_flops(cfg, spec, BATCH)["total"]
    best_up, best_pk = min(t_up), min(t_pk)
    peak_fps = peak_flops / best_pk
    out = {
        "updates_per_s": 1.0 / best_up,
        "update_ms": 1e3 * best_up,
        "flops_per_update": float(flops),
        "xla_flops": xla,
        "achieved_gflops": flops / best_up / 1e9,
        "peak_gflops": peak_fps / 1e9,
        "peak_fraction": (flops / best_up) / peak_fps,
        "compile_s": compile_s,
    }
    log(f"[bench_update] {task} K={k}: {out['update_ms']:.0f} ms/update, "
        f"{out['achieved_gflops']:.1f} GFLOP/s = {out['peak_fraction']:.2f} of peak "
        f"{out['peak_gflops']:.1f} GFLOP/s, compile {compile_s:.1f} s")
    return out


def run(tasks=tuple(TASKS), ks=(5, 1), reps: int = 5) -> dict:
    """Bench section entry point: flat dict of ``update.<task>.K<k>.<metric>`` keys."""
    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    peak = _peak_fn()
    res = {"update.batch_size": BATCH}
    for task in tasks:
        for k in ks:
            for key, val in bench_one(task, k, reps, peak, log).items():
                res[f"update.{task}.K{k}.{key}"] = val
    return res


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    kw = dict(a.split("=", 1) for a in argv)
    unknown = set(kw) - {"tasks", "ks", "reps"}
    if unknown:
        raise SystemExit(f"bench_update: unknown options {sorted(unknown)}; use tasks=, ks=, reps=")
    tasks = tuple(kw["tasks"].split(",")) if "tasks" in kw else tuple(TASKS)
    for t in tasks:
        if t not in TASKS:
            raise SystemExit(f"bench_update: unknown task {t!r}; use {tuple(TASKS)}")
    ks = tuple(int(x) for x in kw["ks"].split(",")) if "ks" in kw else (5, 1)
    print(json.dumps(run(tasks, ks, int(kw.get("reps", 5))), sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
