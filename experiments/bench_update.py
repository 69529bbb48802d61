"""`make bench` section "update": learner update throughput against a dense-matmul peak.

For each task's dims (co_comm, rover_tower, co_tc) at batch 1024 and each benchmarked
algorithm (`ALGOS`: C2E-MARL at K = 5 and K = 1, and every registered baseline, at its
registry defaults), this measures updates/s of the jitted `update_step`, its compile time,
the analytic matmul FLOPs of one update (the learner's `update_flops`), XLA's own FLOP count of
the compiled update (`xla_flops`, which also counts elementwise work), and the achieved FLOP/s
as a fraction of a dense float32 matmul peak measured in the same run (a jitted 2048^3 matmul,
FLOP/s = 2 m n k / t). Peak and update timings are interleaved and each reported time is the
minimum over repeats, so that load from other processes biases both alike.

Keys: ``update.<task>.<name>.<metric>``, name ``K5`` (algo=c2e), ``K1`` (algo=c2e_no_en_cl)
or the algorithm's registry name.

Run alone: ``python -m experiments.bench_update [tasks=rover_tower,co_tc] [algos=K5,maddpg]
[reps=5]`` (prints the JSON dict; progress goes to stderr).
"""

from __future__ import annotations

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from c2e_jax import algos
from c2e_jax.algos.c2e.flops import update_flops  # noqa: F401  (re-exported for callers)
from c2e_jax.types import Batch, EnvSpec

TASKS = {
    "co_comm": EnvSpec((3, 11), (3, 5)),
    "rover_tower": EnvSpec((13, 13, 13, 13, 8, 8, 8, 8), (5,) * 8),
    "co_tc": EnvSpec((86,) * 6 + (84,) * 2, (5,) * 8),
}
BATCH = 1024
PEAK_N = 2048
# benchmark name -> registry name (K5/K1 keep the key names of earlier benchmark files)
NAMED = {"K5": "c2e", "K1": "c2e_no_en_cl"}
BASELINES = ("maac", "maddpg", "mad3pg", "iql", "vdn", "qmix", "mmd_mix")


def bench_names() -> tuple[str, ...]:
    """K5, K1 and the registered baselines."""
    return tuple(NAMED) + tuple(b for b in BASELINES if b in algos.names())


def registry_name(name: str) -> str:
    return NAMED.get(name, name)


def xla_flops(compiled) -> float:
    """FLOPs of a compiled program by XLA's own cost model (counts elementwise ops too)."""
    ca = compiled.cost_analysis()
    if isinstance(ca, list | tuple):
        ca = ca[0]
    return float(ca["flops"])


def random_batch(key: jax.Array, spec: EnvSpec, b: int) -> Batch:
    """A random replay batch with the Batch layout (padded obs entries zero, valid actions,
    per-agent and team reward statistics)."""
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
        team_reward_mean=jnp.zeros(()),
        team_reward_std=jnp.ones(()),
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


def compile_update(name: str, task: str, batch_size: int = BATCH, **cfg_fields):
    """(learner, cfg, state, batch, compiled update) of a benchmark name at its registry
    defaults for ``task`` (its per-task presets applied, e.g. MAD3PG's support)."""
    entry = algos.get(registry_name(name))
    spec = TASKS[task]
    if entry.learner.takes_episodes(entry.config()):
        raise ValueError(f"bench_update: {name} replays whole episodes (its batch has a time "
                         "axis); time it with experiments.bench_train instead")
    cfg = entry.config(**{**entry.task_overrides.get(task, {}), **cfg_fields})
    learner = entry.learner
    state = learner.init(jax.random.key(0), cfg, spec)
    batch = random_batch(jax.random.key(1), spec, batch_size)
    compiled = jax.jit(learner.update_step).lower(state, batch, jax.random.key(2)).compile()
    return learner, cfg, state, batch, compiled


def bench_one(task: str, name: str, reps: int, peak, log=print) -> dict:
    spec = TASKS[task]
    t0 = time.perf_counter()
    learner, cfg, state, batch, compiled = compile_update(name, task)
    compile_s = time.perf_counter() - t0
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
    best_up, best_pk = min(t_up), min(t_pk)
    peak_fps = peak_flops / best_pk
    out = {"updates_per_s": 1.0 / best_up, "update_ms": 1e3 * best_up,
           "xla_flops": xla_flops(compiled), "peak_gflops": peak_fps / 1e9,
           "compile_s": compile_s}
    if learner.update_flops is not None:
        flops = learner.update_flops(cfg, spec, BATCH)["total"]
        out.update({"flops_per_update": float(flops), "achieved_gflops": flops / best_up / 1e9,
                    "peak_fraction": (flops / best_up) / peak_fps})
    log(f"[bench_update] {task} {name}: {out['update_ms']:.1f} ms/update"
        + (f", {out['achieved_gflops']:.1f} GFLOP/s = {out['peak_fraction']:.2f} of peak "
           f"{out['peak_gflops']:.1f} GFLOP/s" if "peak_fraction" in out else "")
        + f", compile {compile_s:.1f} s")
    return out


def run(tasks=tuple(TASKS), names=None, reps: int = 5) -> dict:
    """Bench section entry point: flat dict of ``update.<task>.<name>.<metric>`` keys."""
    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    names = bench_names() if names is None else names
    peak = _peak_fn()
    res = {"update.batch_size": BATCH}
    for task in tasks:
        for name in names:
            for key, val in bench_one(task, name, reps, peak, log).items():
                res[f"update.{task}.{name}.{key}"] = val
    return res


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    kw = dict(a.split("=", 1) for a in argv)
    unknown = set(kw) - {"tasks", "algos", "reps"}
    if unknown:
        raise SystemExit(f"bench_update: unknown options {sorted(unknown)}; use tasks=, "
                         "algos=, reps=")
    tasks = tuple(kw["tasks"].split(",")) if "tasks" in kw else tuple(TASKS)
    for t in tasks:
        if t not in TASKS:
            raise SystemExit(f"bench_update: unknown task {t!r}; use {tuple(TASKS)}")
    names = tuple(kw["algos"].split(",")) if "algos" in kw else None
    for n in names or ():
        if registry_name(n) not in algos.names():
            raise SystemExit(f"bench_update: unknown algo {n!r}; use {bench_names()}")
    print(json.dumps(run(tasks, names, int(kw.get("reps", 5))), sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
