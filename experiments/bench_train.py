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
  train.<task>.<algo>.s_per_episode     every registered baseline (maac, maddpg, mad3pg, iql,
                                        vdn, qmix, mmd_mix), 1 seed, registry defaults
  train.<task>.<algo>.peak_fraction     the same FLOP-based fraction, for learners that
                                        give analytic FLOPs
  train.<task>.<algo>.ratio_vs_K1       s_per_episode / K1's, from 3 timed chunks of each
                                        taken in alternation (best of each)
  train.<task>.K5.devices4.s_per_episode  4 seeds over 4 forced CPU devices (a subprocess
                                        with --xla_force_host_platform_device_count=4)
  train.<task>.K5.seeds4.s_per_episode  the same 4 seeds on 1 device, same subprocess
  train.<task>.K5.devices4.overhead     devices4 / seeds4: the cost of sharding at equal
                                        total work (no speed-up is expected on 2 cores)
  train.peak_gflops                     dense float32 matmul peak measured in this run

The analytic FLOPs come from `experiments.bench_update.update_flops` (matmuls only, backward
= 2x forward); rollouts are not counted, so peak_fraction is a lower bound on the
update's own efficiency. The replay capacity is fixed at 200k here (memory; the capacity
only changes the per-cycle reward-statistics scan).

JaxMARL (``run_jaxmarl``, ``tasks=jaxmarl`` alone): ``train.jaxmarl_simple_spread.<v>.
s_per_episode`` for one critic and the value-based methods through ``env=jaxmarl:
MPE_simple_spread_v3``, ``...jaxmarl_step_s_per_episode`` (JaxMARL's own step alone, the
same env steps) and ``<v>.ratio_vs_env_step``.

Run alone: ``python -m experiments.bench_train [tasks=rover_tower] [variants=K5,K1,maddpg]
[devices=rover_tower|none] [extra key=value for c2e_jax.train ...]``; progress goes to stderr.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import jax

from experiments.bench_update import BASELINES, registry_name

TASKS = ("co_comm", "rover_tower", "co_tc")
# JaxMARL scenarios through the adapter: bench name -> env=, and the variants timed there
JAXMARL_TASKS = {"jaxmarl_simple_spread": "jaxmarl:MPE_simple_spread_v3"}
JAXMARL_VARIANTS = ("K1", "iql", "vdn", "qmix", "mmd_mix")
VARIANTS = {
    "K5": ["algo=c2e", "seeds=1"],
    "K1": ["algo=c2e_no_en_cl", "seeds=1"],
    "K5.seeds5": ["algo=c2e", "seeds=5"],
    **{b: [f"algo={b}", "seeds=1"] for b in BASELINES},
    # pymarl's recurrent value learners (agent=rnn, episode replay); not in the default set
    **{p: [f"algo={p}", "seeds=1"] for p in ("iql_pymarl", "vdn_pymarl", "qmix_pymarl")},
    "K5.seeds4": ["algo=c2e", "seeds=4", "devices=1"],
    "K5.devices4": ["algo=c2e", "seeds=4", "devices=4"],
}
DEVICE_VARIANTS = ("K5.seeds4", "K5.devices4")  # need forced devices: run in a subprocess


def default_variants() -> tuple[str, ...]:
    from c2e_jax import algos

    return ("K5", "K1", "K5.seeds5") + tuple(b for b in BASELINES if b in algos.names())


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


class _Prepared:
    """A compiled trainer of one (task, variant), warmed until every cycle of a chunk runs."""

    def __init__(self, task: str, variant: str, extra=()):
        from c2e_jax.train.cli import parse_args
        from c2e_jax.train.trainer import make_train

        self.task, self.variant = task, variant
        self.cfg = cfg = parse_args([f"env={JAXMARL_TASKS.get(task, task)}", "episodes=50000",
                                     "buffer_capacity=200000", "progress=false",
                                     *VARIANTS[variant], *extra])
        T, E = cfg.T, cfg.n_envs
        lcfg = cfg.learner_config()
        self.B = lcfg.batch_size
        # iterations per chunk: T*E*n >= 600 transitions; warm-up chunks (the first compiles)
        # run until the buffer holds a batch, then chunks are timed
        self.n = max(1, -(-600 // (T * E)))
        # transitions after which every cycle runs: B of them, or B whole episodes (+1 iteration)
        warm_t = (-(-self.B // E) + 1) * E * T if cfg.learner.takes_episodes(lcfg) else self.B
        self.tr = make_train(cfg)
        self.state = self.tr.init()
        t0 = time.perf_counter()
        while True:
            self.state, _ = self.tr.run_chunk(self.state, self.n)
            jax.block_until_ready(self.state)
            if int(self.state.t) >= warm_t:  # every cycle of the next chunk runs
                break
        self.warmup_s = time.perf_counter() - t0
        self.walls: list[float] = []
        self.updates = 0

    def time_chunk(self) -> float:
        """Wall seconds of one more chunk (appended to ``walls``)."""
        u0 = int(self.state.updates)
        t1 = time.perf_counter()
        self.state, _ = self.tr.run_chunk(self.state, self.n)
        jax.block_until_ready(self.state)
        self.walls.append(time.perf_counter() - t1)
        self.updates = int(self.state.updates) - u0
        return self.walls[-1]

    @property
    def episodes(self) -> int:
        """Episodes per chunk (all envs)."""
        return self.n * self.cfg.n_envs

    def result(self) -> dict:
        """s_per_episode from the best timed chunk (other load only adds time)."""
        cfg, tr = self.cfg, self.tr
        wall, episodes = min(self.walls), self.episodes
        out = {"s_per_episode": wall / episodes, "updates_per_episode": self.updates / episodes,
               "warmup_s": self.warmup_s}
        if tr.learner.update_flops is not None:
            samples = self.B * cfg.T if tr.learner.takes_episodes(tr.lcfg) else self.B
            flops = (tr.learner.update_flops(tr.lcfg, tr.spec, samples)["total"]
                     * self.updates * cfg.num_runs)
            out["achieved_gflops"] = flops / wall / 1e9
        _log(f"{self.task} {self.variant}: {out['s_per_episode']:.3f} s/episode "
             f"({self.updates} updates, {episodes} episodes, {cfg.num_runs} seeds, best of "
             f"{len(self.walls)} chunks of {wall:.1f} s; warm-up {self.warmup_s:.0f} s)")
        return out


def bench_variant(task: str, variant: str, extra=(), reps: int = 2) -> dict:
    """s_per_episode (best of ``reps`` timed chunks) of one variant on one task."""
    prep = _Prepared(task, variant, extra)
    for _ in range(reps):
        prep.time_chunk()
    return prep.result()


def bench_against(task: str, variant: str, peer: _Prepared, extra=(), reps: int = 3) -> dict:
    """A variant timed in alternation with an already prepared peer (K1): ``reps`` chunks
    each, interleaved, so that load from other processes, which drifts on a shared machine,
    biases both alike. Returns the variant's result plus ``ratio_vs_peer``: its best chunk
    over the peer's best chunk of the same rounds (per episode)."""
    prep = _Prepared(task, variant, extra)
    peer_walls = []
    for _ in range(reps):
        peer_walls.append(peer.time_chunk())
        prep.time_chunk()
    out = prep.result()
    peer_s = min(peer_walls) / peer.episodes
    out["ratio_vs_peer"] = out["s_per_episode"] / peer_s
    return out


def devices_subprocess(task: str, extra=()) -> dict:
    """The K5.seeds4 / K5.devices4 pair in a process with 4 forced CPU devices."""
    flags = os.environ.get("XLA_FLAGS", "")
    env = {**os.environ, "XLA_FLAGS": f"{flags} --xla_force_host_platform_device_count=4"}
    cmd = [sys.executable, "-m", "experiments.bench_train", f"tasks={task}", "devices=none",
           f"variants={','.join(DEVICE_VARIANTS)}", *extra]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=7200)
    if p.returncode:
        raise RuntimeError(f"devices subprocess failed: {p.stderr[-2000:]}")
    sys.stderr.write(p.stderr)
    res = json.loads(p.stdout.strip().splitlines()[-1])
    one = res[f"train.{task}.K5.seeds4.s_per_episode"]
    four = res[f"train.{task}.K5.devices4.s_per_episode"]
    res[f"train.{task}.K5.devices4.overhead"] = four / one
    return {k: v for k, v in res.items() if k != "train.peak_gflops"}


def _record_fraction(res: dict, task: str, v: str, out: dict, peak: float) -> None:
    """train.<task>.<v>.peak_fraction for K5, K1 and the baselines with analytic FLOPs."""
    if "achieved_gflops" in out and v in ("K5", "K1", *BASELINES):
        res[f"train.{task}.{v}.peak_fraction"] = out["achieved_gflops"] * 1e9 / peak


def run(tasks=TASKS, variants=None, extra=(), devices_task: str | None = "rover_tower",
        jaxmarl: bool = True) -> dict:
    variants = default_variants() if variants is None else variants
    res: dict = {}
    peak = peak_flops()
    res["train.peak_gflops"] = peak / 1e9
    for task in tasks:
        # the baselines are timed in alternation with K1 (their ratio_vs_K1 comes from the
        # same rounds); the other variants alone
        k1 = _Prepared(task, "K1", extra) if any(
            registry_name(v) in BASELINES for v in variants) else None
        for v in variants:
            if k1 is not None and registry_name(v) in BASELINES:
                out = bench_against(task, v, k1, extra)
                res[f"train.{task}.{v}.ratio_vs_K1"] = out["ratio_vs_peer"]
            elif v == "K1" and k1 is not None:
                for _ in range(2):
                    k1.time_chunk()
                continue  # recorded after the pairings, from all its chunks
            else:
                out = bench_variant(task, v, extra,
                                    reps=1 if "seeds" in v or "devices" in v else 2)
            res[f"train.{task}.{v}.s_per_episode"] = out["s_per_episode"]
            if v == "K5":
                p2 = peak_flops()  # re-measure next to the run, keep the best
                peak = max(peak, p2)
                res["train.peak_gflops"] = peak / 1e9
                res[f"train.{task}.K5.updates_per_episode"] = out["updates_per_episode"]
            _record_fraction(res, task, v, out, peak)
        if k1 is not None:  # K1's best over all its chunks, the pairings' included
            out = k1.result()
            res[f"train.{task}.K1.s_per_episode"] = out["s_per_episode"]
            _record_fraction(res, task, "K1", out, peak)
    if devices_task:
        res.update(devices_subprocess(devices_task, extra))
    if jaxmarl:
        res.update(run_jaxmarl(extra=extra))
    return res


def jaxmarl_step_s_per_episode(env_name: str, n_envs: int = 12, reps: int = 3) -> float:
    """Seconds per episode of JaxMARL's own step alone (random actions, n_envs envs, one
    episode each, in one jitted scan, best of ``reps``): the env-step cost a training
    episode through the adapter contains."""
    from experiments.bench_env import _compile, _time, jaxmarl_runner

    name = env_name.split(":", 1)[1]
    fn = jaxmarl_runner(n_envs, 25, name)
    compiled, _ = _compile(fn, jax.random.PRNGKey(0))
    best = min(_time(compiled, jax.random.PRNGKey(0)) for _ in range(reps))
    return best / n_envs


def run_jaxmarl(variants=JAXMARL_VARIANTS, extra=()) -> dict:
    """``train.<jaxmarl task>.<variant>.s_per_episode`` through the adapter, beside
    ``train.<jaxmarl task>.jaxmarl_step_s_per_episode`` (JaxMARL's step alone for the same
    env steps) and their ratio ``<variant>.ratio_vs_env_step``."""
    res: dict = {}
    for task, env_name in JAXMARL_TASKS.items():
        alone = jaxmarl_step_s_per_episode(env_name)
        res[f"train.{task}.jaxmarl_step_s_per_episode"] = alone
        for v in variants:
            out = bench_variant(task, v, extra)
            res[f"train.{task}.{v}.s_per_episode"] = out["s_per_episode"]
            res[f"train.{task}.{v}.ratio_vs_env_step"] = out["s_per_episode"] / alone
    return res


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    tasks, variants, extra, dev = TASKS, None, [], "rover_tower"
    for a in argv:
        if a == "tasks=jaxmarl":  # only the JaxMARL scenarios
            print(json.dumps(run_jaxmarl(), sort_keys=True))
            return 0
        if a.startswith("tasks="):
            tasks = tuple(x for x in a.split("=", 1)[1].split(",") if x)
        elif a.startswith("variants="):
            variants = tuple(x for x in a.split("=", 1)[1].split(",") if x)
        elif a.startswith("devices="):
            dev = None if a.split("=", 1)[1] in ("none", "") else a.split("=", 1)[1]
        else:
            extra.append(a)
    for v in variants or ():
        if v not in VARIANTS:
            raise SystemExit(f"bench_train: unknown variant {v!r}; use {tuple(VARIANTS)}")
    print(json.dumps(run(tasks, variants, extra, dev, jaxmarl=False), sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
