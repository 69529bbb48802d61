"""End-to-end runs with the real learner at a tiny size: vmapped seeds, determinism,
exact resume, sweeps, checkpoint errors and evaluation.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os

import jax
import numpy as np
import pytest

from c2e_jax import evaluate
from c2e_jax.train import checkpoint as ck
from c2e_jax.train import train
from c2e_jax.train.cli import parse_args
from c2e_jax.train.trainer import make_train

TINY = ["env=co_comm", "episode_length=10", "n_envs=4", "episodes=24", "chunk_episodes=8",
        "progress=false", "algo.actor_hidden=[16,16]", "algo.encoder_hidden=16",
        "algo.critic_hidden=16", "algo.attention_heads=2", "algo.ensemble_size=2",
        "algo.num_candidates=2", "algo.batch_size=64"]


def tiny(*extra):
    return parse_args(TINY + list(extra))


def leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def take(tree, i):
    return jax.tree.map(lambda x: x[i:i + 1], tree)


@pytest.fixture(scope="module")
def three_seeds():
    cfg = tiny("seeds=3", "seed=5")
    tr = make_train(cfg)
    state, logs = tr.run_chunk(tr.init(), cfg.num_iterations)
    return cfg, jax.device_get(state), jax.device_get(logs)


def test_vmapped_seed_equals_seed_alone_and_is_deterministic(three_seeds):
    cfg, state3, logs3 = three_seeds
    assert int(state3.updates) > 0
    tr1 = make_train(dataclasses.replace(cfg, seeds=1))
    for i in range(3):
        s1, l1 = tr1.run_chunk(tr1.init([cfg.seed + i]), cfg.num_iterations)
        for k in ("agent_reward", "metrics"):
            np.testing.assert_allclose(np.asarray(l1[k])[:, 0], logs3[k][:, i],
                                       rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.asarray(s1.runs.buffer.obs),
                                   state3.runs.buffer.obs[i:i + 1], rtol=1e-5, atol=1e-6)
    # the same seed twice: bit-identical
    s_a, l_a = tr1.run_chunk(tr1.init([cfg.seed]), cfg.num_iterations)
    s_b, l_b = tr1.run_chunk(tr1.init([cfg.seed]), cfg.num_iterations)
    assert leaves_equal(l_a, l_b) and leaves_equal(s_a, s_b)
    # seeds differ from each other
    assert not np.allclose(logs3["agent_reward"][:, 0], logs3["agent_reward"][:, 1])


def _rows(path):
    with open(path) as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def test_resume_equals_uninterrupted_and_checkpoint_errors(tmp_path):
    full = tiny("seeds=2", f"out={tmp_path / 'full'}")
    s_full = train(full, quiet=True)
    part = tiny("seeds=2", f"out={tmp_path / 'part'}", "keep_checkpoints=5")
    s_part = train(part, quiet=True, max_chunks=1)
    assert s_part["interrupted"] and s_part["episodes_done"] == 8
    assert ck.steps(part.out_dir) == [2]
    s_res = train(dataclasses.replace(part, resume=part.out_dir), resume=True, quiet=True)
    assert not s_res["interrupted"] and s_res["episodes_done"] == 24
    a, b = _rows(tmp_path / "full" / "metrics.csv"), _rows(tmp_path / "part" / "metrics.csv")
    assert len(a) == 2 * 6 and a == b
    assert s_full["r_avg"] == s_res["r_avg"]
    assert ck.steps(part.out_dir) == [2, 6]
    for name in ("config.json", "summary.json", "curves.png", "metrics.csv"):
        assert os.path.getsize(tmp_path / "full" / name) > 0
    cfgj = json.load(open(tmp_path / "full" / "config.json"))
    assert cfgj["versions"]["jax"] == jax.__version__ and cfgj["learner"]["ensemble_size"] == 2

    # corrupt the newest checkpoint: clear error, the older one untouched and still usable
    d = ck.ckpt_dir(part.out_dir)
    before = {p: os.path.getsize(os.path.join(r, p)) for r, _, fs in os.walk(
        os.path.join(d, "2")) for p in fs}
    for root, _, files in os.walk(os.path.join(d, "6", "state")):
        for fn in files:
            with open(os.path.join(root, fn), "wb") as f:
                f.write(b"garbage")
    tr = make_train(dataclasses.replace(part, resume=part.out_dir))
    fp = ck.fingerprint(part.to_dict(), json.loads(json.dumps(dataclasses.asdict(tr.lcfg))),
                        tr.spec)
    abstract = jax.eval_shape(tr.init)
    with pytest.raises(ck.CheckpointError, match=r"corrupt.*\[2\] are untouched"):
        ck.restore(part.out_dir, abstract, fp)
    after = {p: os.path.getsize(os.path.join(r, p)) for r, _, fs in os.walk(
        os.path.join(d, "2")) for p in fs}
    assert before == after and ck.steps(part.out_dir) == [2, 6]
    state2, meta2, step = ck.restore(part.out_dir, abstract, fp, 2)
    assert step == 2 and int(state2.iteration) == 2 and len(meta2["rows"]) == 2 * 2
    # incompatible: another K
    other = parse_args([a for a in TINY if "ensemble_size" not in a]
                       + ["seeds=2", "algo.ensemble_size=3"])
    tr3 = make_train(other)
    fp3 = ck.fingerprint(other.to_dict(), json.loads(json.dumps(
        dataclasses.asdict(tr3.lcfg))), tr3.spec)
    with pytest.raises(ck.CheckpointError, match="incompatible.*ensemble_size"):
        ck.restore(part.out_dir, jax.eval_shape(tr3.init), fp3, 2)
    # missing
    with pytest.raises(ck.CheckpointError, match="no checkpoint"):
        ck.restore(str(tmp_path / "nothing"), abstract, fp)

    # evaluation of the finished run (greedy and stochastic) with a GIF
    res = evaluate.evaluate(full.out_dir, episodes=3, gif=str(tmp_path / "ep.gif"))
    assert np.isfinite(res["greedy_reward_per_step"]) and res["checkpoint"] == 6
    assert np.isfinite(res["stochastic_reward_per_step"])
    assert os.path.getsize(tmp_path / "ep.gif") > 0


def test_sweep_points_run_in_one_program(three_seeds):
    cfg3, _, logs3 = three_seeds
    cfg = tiny("seeds=1", "seed=5", "sweep.lr=[1e-3,0.0]")
    tr = make_train(cfg)
    state, logs = tr.run_chunk(tr.init(), cfg.num_iterations)
    hp = state.runs.learner.hparams
    np.testing.assert_allclose(np.asarray(hp.actor_lr), [1e-3, 0.0])
    np.testing.assert_allclose(np.asarray(hp.critic_lr), [1e-3, 0.0])
    ar = np.asarray(logs["agent_reward"])
    # point 0 (the default lr) reproduces the non-sweep run of seed 5
    np.testing.assert_allclose(ar[:, 0], logs3["agent_reward"][:, 0], rtol=1e-5, atol=1e-6)
    # lr = 0 leaves the actor parameters where they started
    p0 = jax.tree.leaves(state.runs.learner.actor_params)[0]
    init = jax.tree.leaves(tr.init().runs.learner.actor_params)[0]
    np.testing.assert_array_equal(np.asarray(p0[1]), np.asarray(init[1]))
    assert not np.array_equal(np.asarray(p0[0]), np.asarray(init[0]))
