"""`make bench` section "train": end-to-end training throughput with MAAC's schedule.

For each task: seconds per episode of the compiled trainer (rollouts of 12 envs, replay
writes, 4 updates of batch 1024 per 100 transitions), measured over one chunk after
compilation and after the buffer holds a batch (so every timed iteration runs its full
share of update cycles: 3 per iteration at T = 25, 12 at T = 100). Keys:

  train.<task>.K5.s_per_episode         full C2E-MARL (K = 5, InfoNCE), 1 seed
  train.<task>.K1.s_per_episode         algo=c2e_no_en_cl (MAAC's work), 1 seed
  train.<task>.K5.seeds5.s_per_episode  K = 5 with 5 seeds vmapped: wall seconds per episode
                                        in which all 5 seeds play (/5 = per seed-episode)
  train.<task>.K5.peak_fraction         analytic update FLOPs x updates / wall / matmul peak
  train.<task>.K5.updates_per_episode   gradient updates per episode in the timed chunk
  train.peak_gflops                     dense float32 matmul peak measured in this run

The analytic FLOPs come from `experiments.bench_update.update_flops` (matmuls only, backward
= 2x forward); rollouts are not counted, so peak_fraction is a lower bound on the
update's own efficiency. The replay capacity is fixed at 200k here (memory; the capacity
only changes the per-cycle reward-statistics scan).

Run alone: ``python -m experiments.bench_train [tasks=rover_tower] [variants=K5,K1,K5.seeds5]
[extra key=value for c2e_jax.train ...]``; progress goes to stderr.
"""

from __future__ import annotations

import json
import sys
import time

import jax

TASKS = ("co_comm", "rover_tower", "co_tc")
VARIANTS = {
    "K5": ["algo=c2e", "seeds=1"],
    "K1": ["algo=c2e_no_en_cl", "seeds=1"],
    "K5.seeds5": ["algo=c2e", "seeds=5"],
}


def _log(msg: str) -> None:
    print(f"[bench_train] {msg}", file=sys.stderr, flush=True)


def peak_flops() -> float:
    """Dense float32 matmul FLOP/s (best of 3) of a jitted 2048^3 product."""
    from experiments.bench_update import _peak_fn

    fn, flops = _peak_fn()
    best = min(_timed(fn) for _ in range(3))
    return flops / best


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def bench_variant(task: str, variant: str, extra=(), reps: int = 2) -> dict:
    from c2e_jax.train.cli import parse_args
    from c2e_jax.train.trainer import make_train
    from experiments.bench_update import update_flops

    cfg = parse_args([f"env={task}", "episodes=50000", "buffer_capacity=200000",
                      "progress=false", *VARIANTS[variant], *extra])
    T, E = cfg.T, cfg.n_envs
    B = cfg.learner_config().batch_size
    # iterations per chunk: T*E*n >= 600 transitions; warm-up chunks (the first compiles)
    # run until the buffer holds a batch, then one chunk is timed
    n = max(1, -(-600 // (T * E)))
    tr = make_train(cfg)
    state = tr.init()
    t0 = time.perf_counter()
    warm = 0
    while True:
        state, logs = tr.run_chunk(state, n)
        jax.block_until_ready(state)
        warm += 1
        if int(state.t) >= B:  # every cycle of the next chunk runs
            break
    compile_s = time.perf_counter() - t0
    walls = []
    for _ in range(reps):  # best of `reps` timed chunks (other load only adds time)
        u0 = int(state.updates)
        t1 = time.perf_counter()
        state, logs = tr.run_chunk(state, n)
        jax.block_until_ready(state)
        walls.append(time.perf_counter() - t1)
    wall = min(walls)
    episodes = n * E
    updates = int(state.updates) - u0
    flops = update_flops(tr.lcfg, tr.spec, B)["total"] * updates * cfg.num_runs
    out = {"s_per_episode": wall / episodes, "updates_per_episode": updates / episodes,
           "achieved_gflops": flops / wall / 1e9, "warmup_s": compile_s}
    _log(f"{task} {variant}: {out['s_per_episode']:.3f} s/episode ({updates} updates, "
         f"{episodes} episodes, {cfg.num_runs} seeds, {wall:.1f} s; warm-up {compile_s:.0f} s)")
    return out


def run(tasks=TASKS, variants=tuple(VARIANTS), extra=()) -> dict:
    res: dict = {}
    peak = peak_flops()
    res["train.peak_gflops"] = peak / 1e9
    for task in tasks:
        for v in variants:
            out = bench_variant(task, v, extra, reps=1 if "seeds5" in v else 2)
            res[f"train.{task}.{v}.s_per_episode"] = out["s_per_episode"]
            if v == "K5":
                p2 = peak_flops()  # re-measure next to the run, keep the best
                peak = max(peak, p2)
                res["train.peak_gflops"] = peak / 1e9
                res[f"train.{task}.K5.peak_fraction"] = out["achieved_gflops"] * 1e9 / peak
                res[f"train.{task}.K5.updates_per_episode"] = out["updates_per_episode"]
    return res


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    tasks, variants, extra = TASKS, tuple(VARIANTS), []
    for a in argv:
        if a.startswith("tasks="):
            tasks = tuple(x for x in a.split("=", 1)[1].split(",") if x)
        elif a.startswith("variants="):
            variants = tuple(x for x in a.split("=", 1)[1].split(",") if x)
        else:
            extra.append(a)
    print(json.dumps(run(tasks, variants, extra), sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
