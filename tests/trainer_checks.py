"""Trainer-level checks shared by every learner's tests (tiny configs, real compiled programs).

Which comparisons are bitwise and which use a tolerance (docs/testing.md):

* the *same* compiled program run twice (same seed), and a resumed run against an
  uninterrupted one, are compared bitwise (every leaf of the final `TrainState`);
* a vmapped multi-seed program against the single-seed program is a *different* program, so
  it is compared with tolerances derived from float32 rounding, and only where rounding
  differences cannot have been amplified: the rollouts before the first update (rtol 1e-5)
  and the metrics of the first iteration that updates (rtol 2e-3: the first of its updates
  sees identical inputs up to rounding, the later ones see parameters after Adam steps, where
  an elementwise ``g / (|g| + eps)`` turns a rounding-level gradient into a step of up to lr).
  After that, two RL runs whose rounding differs drift apart by design, so a longer
  comparison would test chaos, not the code.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from c2e_jax import algos
from c2e_jax.train import checkpoint as ck
from c2e_jax.train.cli import parse_args
from c2e_jax.train.driver import train
from c2e_jax.train.trainer import make_train, schedule

ROLLOUT_RTOL, ROLLOUT_ATOL = 1e-5, 1e-6
FIRST_UPDATE_RTOL, FIRST_UPDATE_ATOL = 2e-3, 1e-5


def leaves_equal(a, b) -> bool:
    """Bitwise equality of two pytrees (same structure, NaNs equal)."""
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.asarray(x).shape == np.asarray(y).shape
        and np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(la, lb, strict=True))


def unequal_leaves(a, b) -> list[str]:
    """Paths of the leaves that differ (for assertion messages)."""
    pa = jax.tree_util.tree_flatten_with_path(a)[0]
    pb = jax.tree_util.tree_flatten_with_path(b)[0]
    return [jax.tree_util.keystr(p) for (p, x), (_, y) in zip(pa, pb, strict=True)
            if not np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)]


def first_update_iteration(cfg) -> int:
    """0-based index of the first outer iteration in which an update cycle runs."""
    lcfg = cfg.learner_config()
    episodes = cfg.learner.takes_episodes(lcfg)  # then batch_size counts whole episodes
    ts = schedule(cfg.num_iterations * cfg.T * cfg.n_envs, cfg.n_envs, lcfg.batch_size,
                  cfg.steps_per_update, cfg.num_updates, cfg.capacity,
                  episode_length=cfg.T if episodes else None)
    assert ts, "the config never updates"
    return (ts[0] - 1) // (cfg.T * cfg.n_envs)


def check_vmapped_matches_single(argv: list[str], learner=None, n_iters: int | None = None):
    """The seeds=S program equals the seeds=1 program of each seed (tolerances above), and the
    seeds=1 program run twice is bitwise identical. ``argv`` must set seeds >= 2 and reach at
    least one update within ``n_iters`` iterations (default: the whole run)."""
    cfg = parse_args(list(argv))
    assert cfg.seeds >= 2
    n_iters = n_iters or cfg.num_iterations
    first = first_update_iteration(cfg)
    assert first < n_iters, "no update within the compared iterations"
    tr = make_train(cfg, learner=learner)
    _, logs = tr.run_chunk(tr.init(), n_iters)
    logs = jax.device_get(logs)
    tr1 = make_train(dataclasses.replace(cfg, seeds=1), learner=learner)
    for i in range(cfg.seeds):
        _, l1 = tr1.run_chunk(tr1.init([cfg.seed + i]), n_iters)
        l1 = jax.device_get(l1)
        np.testing.assert_allclose(l1["agent_reward"][:first + 1, 0],
                                   logs["agent_reward"][:first + 1, i],
                                   rtol=ROLLOUT_RTOL, atol=ROLLOUT_ATOL)
        np.testing.assert_allclose(l1["metrics"][first, 0], logs["metrics"][first, i],
                                   rtol=FIRST_UPDATE_RTOL, atol=FIRST_UPDATE_ATOL)
        assert np.isnan(l1["metrics"][:first, 0]).all()  # no update before `first`
    # seeds differ from each other
    assert not np.allclose(logs["agent_reward"][:, 0], logs["agent_reward"][:, 1])
    # the same program, the same seed, twice: bitwise
    s_a, l_a = tr1.run_chunk(tr1.init([cfg.seed]), n_iters)
    s_b, l_b = tr1.run_chunk(tr1.init([cfg.seed]), n_iters)
    assert leaves_equal(l_a, l_b) and leaves_equal(s_a, s_b)
    return logs


def restore_final(cfg, learner=None):
    """(TrainState, meta) of the newest checkpoint of ``cfg.out_dir``."""
    tr = make_train(cfg, learner=learner)
    fp = ck.fingerprint(cfg.to_dict(), json.loads(json.dumps(dataclasses.asdict(tr.lcfg))),
                        tr.spec)
    state, meta, _ = ck.restore(cfg.out_dir, tr.abstract_state(), fp)
    return state, meta


def csv_rows(path) -> list[dict]:
    with open(path) as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def check_resume_exact(argv: list[str], tmp_path, stop_after: int = 3, learner=None):
    """A run stopped after ``stop_after`` chunks (after >= 2 update cycles) and resumed ends in
    a `TrainState` bitwise equal, leaf by leaf (learner parameters, targets, optimiser
    states, buffer, keys, counters), to the uninterrupted run's, with the same metrics.csv
    (wall_s aside). ``argv`` must not set ``out``; ckpt_every is forced to 1."""
    full = parse_args([*argv, f"out={tmp_path / 'full'}", "ckpt_every=1"])
    part = parse_args([*argv, f"out={tmp_path / 'part'}", "ckpt_every=1"])
    train(full, quiet=True, learner=learner)
    s = train(part, quiet=True, max_chunks=stop_after, learner=learner)
    assert s["interrupted"]
    stopped, _ = restore_final(part, learner)
    assert int(stopped.updates) >= 2 * part.num_updates, (
        "the checkpoint must come after at least two update cycles")
    train(dataclasses.replace(part, resume=part.out_dir), resume=True, quiet=True,
          learner=learner)
    s_full, m_full = restore_final(full, learner)
    s_res, m_res = restore_final(part, learner)
    assert int(s_full.iteration) == full.num_iterations
    bad = unequal_leaves(s_full, s_res)
    assert not bad, f"resumed state differs from the uninterrupted one in {bad[:5]}"
    assert csv_rows(tmp_path / "full" / "metrics.csv") == csv_rows(
        tmp_path / "part" / "metrics.csv")
    return s_full


def random_policy_reward(env, episodes: int = 240, seed: int = 123) -> float:
    """Mean per-step reward (over agents, steps, episodes) of uniform random actions."""
    T = env.episode_length
    n_actions = jnp.asarray(env.action_dims)

    def one(key):
        kr, ks = jax.random.split(key)
        _, st = env.reset(kr)

        def step(st, k):
            ka, ke = jax.random.split(k)
            a = jnp.floor(jax.random.uniform(ka, n_actions.shape) * n_actions).astype(jnp.int32)
            _, st, r, _, _ = env.step(ke, st, a)
            return st, r

        _, rs = jax.lax.scan(step, st, jax.random.split(ks, T))
        return rs.mean()

    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    return float(jax.jit(jax.vmap(one))(keys).mean())


def check_beats_random(argv: list[str], tmp_path, margin: float, learner=None) -> dict:
    """Train ``argv`` (seeds >= 2) and require the mean over seeds of the final-10% r_avg to be
    at least ``margin`` above uniform random play measured here, and every seed above it."""
    import envs_jax

    cfg = parse_args([*argv, f"out={tmp_path}", "progress=false"])
    summary = train(cfg, quiet=True, learner=learner)
    rand = random_policy_reward(envs_jax.make(cfg.env, episode_length=cfg.T))
    per_seed = [v["r_avg"] for v in summary["points"][0]["per_seed"].values()]
    assert summary["r_avg"] >= rand + margin, (summary["r_avg"], rand, per_seed)
    assert all(r > rand for r in per_seed), (per_seed, rand)
    summary["random_reward_per_step"] = rand
    return summary


def check_evaluates(run_dir, episodes: int = 3) -> dict:
    """`c2e_jax.evaluate` of a finished run directory (the checkpoint restored through the
    registry, as a user does): the greedy and the exploring returns are finite."""
    from c2e_jax import evaluate

    res = evaluate.evaluate(str(run_dir), episodes=episodes)
    for mode in ("greedy", "stochastic"):
        assert np.isfinite(res[f"{mode}_reward_per_step"]), res
    return res


def run_dir_files_ok(out_dir) -> None:
    for name in ("config.json", "summary.json", "curves.png", "metrics.csv"):
        assert os.path.getsize(os.path.join(out_dir, name)) > 0, name


def change_preset_default(monkeypatch, name: str, **fields) -> None:
    """Make registry entry ``name`` resolve to other learner defaults, as a later release
    might (undone by ``monkeypatch`` at the end of the test)."""
    e = algos.get(name)
    monkeypatch.setitem(algos.registry(), name, algos.Algo(
        e.name, e.learner, {**e.overrides, **fields}, e.help, dict(e.train_overrides)))
