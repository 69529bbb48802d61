"""Child process of tests/test_train_sharding.py (needs its own XLA_FLAGS, set by the parent:
``--xla_force_host_platform_device_count=4``).

    python tests/shard_child.py same OUT       sharded 4-device run vs the 1-device program
    python tests/shard_child.py resume OUT     a run saved on 4 devices resumes on 1 and on 2
    python tests/shard_child.py worker OUT PORT PROCESS_ID   one of 2 distributed processes

Assertions fail the process (exit status 1, the traceback on stderr). The runs use the tiny
contract learner of `train_fakes` (what is checked is the trainer's placement of the runs,
the checkpoints and the gathering of logs; its programs compile in seconds).
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

ARGV = ["env=co_comm", "episode_length=10", "n_envs=4", "chunk_episodes=8", "episodes=32",
        "progress=false", "algo.batch_size=64", "seeds=4", "ckpt_every=1",
        "keep_checkpoints=10"]


def fake():
    import train_fakes

    return train_fakes.LEARNER


def compare_first_update(logs_a, logs_b, first, i0=0):
    """Rollouts up to the first update (rtol 1e-5) and that iteration's metrics (2e-3)."""
    import numpy as np
    import trainer_checks as tc

    np.testing.assert_allclose(logs_a["agent_reward"][i0:first + 1],
                               logs_b["agent_reward"][i0:first + 1],
                               rtol=tc.ROLLOUT_RTOL, atol=tc.ROLLOUT_ATOL)
    np.testing.assert_allclose(logs_a["metrics"][first], logs_b["metrics"][first],
                               rtol=tc.FIRST_UPDATE_RTOL, atol=tc.FIRST_UPDATE_ATOL)


def same(out: str) -> None:
    import jax
    import trainer_checks as tc

    from c2e_jax.train.cli import parse_args
    from c2e_jax.train.sharding import gather
    from c2e_jax.train.trainer import make_train

    assert len(jax.devices()) == 4, jax.devices()
    cfg = parse_args(ARGV)
    first = tc.first_update_iteration(cfg)
    results = {}
    for n in (4, 1):
        tr = make_train(cfg, devices=jax.devices()[:n], learner=fake())
        state = tr.init()
        leaf = jax.tree.leaves(state.runs.buffer)[0]
        assert len(leaf.sharding.device_set) == n  # each device holds its runs' buffers
        state, logs = tr.run_chunk(state, first + 2)
        results[n] = gather(logs)
    compare_first_update(results[4], results[1], first)
    print("ok same", first)


def resume(out: str) -> None:
    import dataclasses

    import jax
    import numpy as np
    import trainer_checks as tc

    from c2e_jax.train import checkpoint as ck
    from c2e_jax.train.cli import parse_args
    from c2e_jax.train.driver import train
    from c2e_jax.train.sharding import gather
    from c2e_jax.train.trainer import make_train

    cfg = parse_args([*ARGV, f"out={out}", "devices=4"])
    train(cfg, quiet=True, max_chunks=3, learner=fake())  # saved on 4 devices, 2 cycles
    assert ck.steps(out)[-1] == 6
    restored = {}
    for n in (4, 2, 1):
        c = dataclasses.replace(cfg, devices=str(n))
        tr = make_train(c, learner=fake())
        state = tc.restore_final(c, fake())[0]
        assert len(jax.tree.leaves(state.runs.buffer)[0].sharding.device_set) == n
        restored[n] = (tr, state, gather(state))
    for n in (2, 1):  # the state right after the restore: bitwise, whatever the device count
        bad = tc.unequal_leaves(restored[4][2], restored[n][2])
        assert not bad, (n, bad[:5])
    # the chunk after the resume: different programs, compared within the tolerances
    nxt = {n: gather(restored[n][0].run_chunk(restored[n][1], 2)[1]) for n in (4, 2, 1)}
    upd = np.isfinite(nxt[4]["metrics"][:, 0, 0])
    first = int(np.argmax(upd)) if upd.any() else 0
    for n in (2, 1):
        compare_first_update(nxt[4], nxt[n], first)
    print("ok resume")


def worker(out: str, port: str, pid: str) -> None:
    """What `python -m c2e_jax.train ... distributed=true` does (`driver.main`), with the
    fake learner."""
    from c2e_jax.train import driver

    argv = [*ARGV, f"out={out}", "distributed=true", f"coordinator=127.0.0.1:{port}",
            "num_processes=2", f"process_id={pid}"]
    driver.init_distributed_from_argv(argv)
    import jax

    assert jax.process_count() == 2 and len(jax.devices()) == 4, jax.devices()
    cfg, resume = driver.resolve(argv)
    driver.train(cfg, resume=resume, learner=fake(), quiet=True)


if __name__ == "__main__":
    {"same": same, "resume": resume, "worker": worker}[sys.argv[1]](*sys.argv[2:])
