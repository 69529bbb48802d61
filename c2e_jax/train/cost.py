"""A rough cost model: wall seconds of a training run on the 2-core reference CPU.

`estimate_seconds(cfg)` is what `c2e_jax.train` prints before it compiles and what the
campaign planner (`experiments.run ... plan=true`) sums. It is an estimate, good to about a
factor of two: per task and learner family, the seconds per episode of one run at MAAC's
schedule (4 updates of batch 1,024 per 100 transitions), measured with `make bench` and from
committed 5-seed cells run alone on the 2-core machine (docs/benchmarks.md,
docs/experiments.md), then scaled by

* the number of runs (seeds x sweep points; vmapped runs cost about linearly on a CPU),
* the update rate (updates per episode against MAAC's), for the update's share of the cost,
* the batch size (the update's share scales about linearly),
* K for the C2E family (between the K = 1 and K = 5 figures), plus InfoNCE per member and
  linear in its share of the batch,

plus about a minute of compilation. It has no figures for accelerators: on a GPU it returns
None and the trainer says so.
"""

from __future__ import annotations

# seconds per episode of ONE run at the default schedule and sizes, by task and family;
# rollouts and replay are `ROLLOUT_SHARE` of it, the rest is the update
S_PER_EPISODE: dict[str, dict[str, float]] = {
    # co_comm: K5 bench 1.53 s/episode at 5 seeds; K5 w/o CL 0.25 and K1 (maac) 0.05 from
    # the campaign_cpu_co_comm cells; baselines from the same campaign (alone)
    "co_comm": {"c2e_k5": 0.31, "c2e_k5_no_cl": 0.25, "attention_k1": 0.05,
                "maddpg": 0.016, "mad3pg": 0.022, "value": 0.010, "mmd_mix": 0.023},
    # rover_tower: K5 bench 7.74 s/episode at 5 seeds, one-seed shards 1.3-1.8; w/o CL
    # one-seed shard 0.55 (1,652 s alone); maac 5 seeds ~55 min per 3,000 episodes;
    # value-based cells from campaign_cpu_rover_tower
    "rover_tower": {"c2e_k5": 1.55, "c2e_k5_no_cl": 0.55, "attention_k1": 0.22,
                    "maddpg": 0.17, "mad3pg": 0.22, "value": 0.023, "mmd_mix": 0.05},
    # co_tc: K5 one-seed shard 3.7 s/episode alone (its first 240 episodes); K1 0.57;
    # w/o CL one-seed shard 1.72 (1,736 s alone for 1,008 episodes); maddpg 0.88x and
    # mad3pg 1.12x of K1 at 1 seed after the split critic (bench_train,
    # docs/benchmarks.md); value-based scaled from rover_tower by the K1 ratio
    "co_tc": {"c2e_k5": 3.7, "c2e_k5_no_cl": 1.72, "attention_k1": 0.57,
              "maddpg": 0.50, "mad3pg": 0.64, "value": 0.06, "mmd_mix": 0.13},
}
ROLLOUT_SHARE = 0.1
COMPILE_S = 60.0
REFERENCE = "the 2-core reference CPU"
DEFAULT_BATCH = 1024
DEFAULT_UPDATES_PER_100 = 4


def _family_seconds(costs: dict, learner_name: str, lcfg) -> float:
    """Seconds per episode of one run at MAAC's schedule for this learner and config."""
    if learner_name == "c2e":
        k = int(getattr(lcfg, "ensemble_size", 5))
        cw = float(getattr(lcfg, "contrastive_weight", 0.0))
        full = costs["c2e_k5"]
        no_cl = costs["c2e_k5_no_cl"]
        k1 = costs["attention_k1"]
        # the ensemble without InfoNCE, between the K = 1 and K = 5 figures
        ensemble = k1 + (no_cl - k1) * (k - 1) / 4.0
        if cw <= 0:
            return ensemble
        # InfoNCE: (full - no_cl) for five members at the whole batch, per member and
        # linear in the share of the batch it uses (w/o En pays one member's)
        cb = getattr(lcfg, "contrastive_batch", None)
        frac = 1.0 if cb is None else min(1.0, int(cb) / max(int(lcfg.batch_size), 1))
        return ensemble + (full - no_cl) * frac * k / 5.0
    if learner_name in ("iql", "vdn", "qmix"):
        return costs["value"]
    return costs.get(learner_name, costs["attention_k1"])


def estimate_seconds(cfg, platform: str = "cpu") -> float | None:
    """Estimated wall seconds of ``cfg`` (a `TrainConfig`) from scratch on the reference
    CPU, or None (no figures for this task or platform)."""
    if platform != "cpu" or cfg.env not in S_PER_EPISODE:
        return None
    lcfg = cfg.learner_config()
    base = _family_seconds(S_PER_EPISODE[cfg.env], cfg.learner.name, lcfg)
    # updates per 100 transitions against MAAC's 4 per 100
    rate = (cfg.num_updates * 100.0 / cfg.steps_per_update) / DEFAULT_UPDATES_PER_100
    batch = int(getattr(lcfg, "batch_size", DEFAULT_BATCH)) / DEFAULT_BATCH
    length = cfg.T / {"co_tc": 100}.get(cfg.env, 25)
    per_episode = base * length * (ROLLOUT_SHARE + (1.0 - ROLLOUT_SHARE) * rate * batch)
    episodes = cfg.num_iterations * cfg.n_envs
    return COMPILE_S + per_episode * episodes * cfg.num_runs


def human(seconds: float) -> str:
    """``45 s``, ``12 min``, ``3.4 h``, ``4.1 days``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"
