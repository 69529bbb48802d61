"""MAAC's update schedule in the compiled program, and the replay buffer.

Uses the tiny contract learner of `train_fakes` (the schedule is the trainer's job).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import train_fakes

from c2e_jax.train import replay
from c2e_jax.train.cli import parse_args
from c2e_jax.train.trainer import make_train, schedule


def test_reference_schedule_matches_spec():
    ts = schedule(50_000, n_envs=12, batch_size=1024, steps_per_update=100, num_updates=4)
    assert ts[0] == 1104
    # exactly one cycle per 100 new transitions once the buffer holds a batch
    assert all(t % 100 < 12 for t in ts)
    assert len([t for t in ts if 1100 <= t < 11100]) == 100
    assert all(len([t for t in ts if h <= t < h + 100]) == 1 for h in range(1100, 49_900, 100))


def test_compiled_schedule_one_step_iterations():
    # episode_length=1: one outer iteration = one env step of the 12 envs, so the logs show
    # the update counter after every t = 12, 24, ...
    cfg = parse_args(["env=co_comm", "episode_length=1", "episodes=1320", "seeds=2",
                      "chunk_episodes=1320", "progress=false"])
    tr = make_train(cfg, learner=train_fakes.LEARNER)
    state = tr.init()
    state, logs = tr.run_chunk(state, cfg.num_iterations)
    t = np.asarray(logs["t"])
    upd = np.asarray(logs["updates"])
    assert t.tolist() == list(range(12, 1321, 12))
    ref = schedule(1320, 12, 1024, 100, 4)
    assert ref == [1104, 1200, 1308]
    expect = np.array([4 * sum(1 for r in ref if r <= x) for x in t])
    np.testing.assert_array_equal(upd, expect)
    assert t[np.argmax(upd > 0)] == 1104
    # every run really did those updates (the fake learner counts its own steps)
    np.testing.assert_array_equal(np.asarray(state.runs.learner.steps), [12, 12])
    # metrics are NaN in iterations without an update, finite otherwise
    m = np.asarray(logs["metrics"])[:, 0, 0]
    assert np.isnan(m[upd == np.concatenate([[0], upd[:-1]])]).all()
    assert np.isfinite(m[upd != np.concatenate([[0], upd[:-1]])]).all()


def test_schedule_over_episodes_and_per_step_reward():
    cfg = parse_args(["env=co_comm", "episodes=120", "algo.batch_size=256", "n_envs=6",
                      "progress=false"])
    tr = make_train(cfg, learner=train_fakes.LEARNER)
    state, logs = tr.run_chunk(tr.init(), cfg.num_iterations)
    ref = schedule(cfg.num_iterations * 25 * 6, 6, 256, 100, 4)
    t = np.asarray(logs["t"])
    np.testing.assert_array_equal(np.asarray(logs["updates"]),
                                  [4 * sum(1 for r in ref if r <= x) for x in t])
    assert int(state.t) == 20 * 25 * 6 and int(state.iteration) == 20
    # per-step reward of the logged episodes = mean of the rewards stored in the buffer
    buf = state.runs.buffer
    rew = np.asarray(buf.rewards[0])                                     # [C, N]
    per_iter = rew.reshape(20, 25 * 6, -1).mean(axis=1)                    # [I, N]
    np.testing.assert_allclose(np.asarray(logs["agent_reward"])[:, 0], per_iter, rtol=1e-5)


def test_replay_fifo_and_reward_stats():
    rng = np.random.default_rng(0)
    buf = replay.init(10, 2, 3)
    allr = []
    for i in range(4):  # 4 x 4 = 16 transitions into a capacity of 10: wraps
        o = rng.normal(size=(4, 2, 3)).astype(np.float32)
        r = rng.normal(size=(4, 2)).astype(np.float32)
        a = rng.integers(0, 5, size=(4, 2)).astype(np.int32)
        buf = replay.add(buf, o, a, r, o + 1)
        allr.append(r)
        if i == 1:  # 8 filled: stats over the filled part only
            st = replay.reward_stats(buf)
            mean, std = st.mean, st.std
            both = np.concatenate(allr)
            np.testing.assert_allclose(mean, both.mean(0), rtol=1e-5)
            np.testing.assert_allclose(std, both.std(0), rtol=1e-5)
    assert int(buf.size) == 10 and int(buf.ptr) == 6
    last10 = np.concatenate(allr)[-10:]
    # positions 6..9 hold transitions 6..9, positions 0..5 transitions 10..15
    np.testing.assert_allclose(np.asarray(buf.rewards), np.concatenate([last10[4:],
                                                                         last10[:4]]))
    st = replay.reward_stats(buf)
    mean, std = st.mean, st.std
    np.testing.assert_allclose(mean, last10.mean(0), rtol=1e-5)
    np.testing.assert_allclose(std, last10.std(0), rtol=1e-5)
    import jax

    b = replay.sample(buf, jax.random.PRNGKey(0), 64)
    assert b.obs.shape == (64, 2, 3) and b.dones.shape == (64, 2) and float(b.dones.sum()) == 0
    np.testing.assert_allclose(np.asarray(b.next_obs), np.asarray(b.obs) + 1, rtol=1e-6)
    assert replay.bytes_per_transition(2, 11) == 4 * (2 * 2 * 11 + 2 * 2)


@pytest.mark.parametrize("n_envs", [12])
def test_capacity_is_capped_to_the_run(n_envs):
    cfg = parse_args(["env=co_comm", "episodes=600", f"n_envs={n_envs}"])
    assert cfg.capacity == 600 * 25
    cfg = parse_args(["env=co_comm", "episodes=600", "buffer_capacity=2000"])
    assert cfg.capacity == 2000


def test_ctrl_c_writes_checkpoint_and_same_command_resumes(tmp_path, monkeypatch):
    import os
    import signal

    from c2e_jax.train import checkpoint as ck
    from c2e_jax.train import driver as train_mod

    argv = ["env=co_comm", "episodes=48", "chunk_episodes=12", "algo.batch_size=256",
            f"out={tmp_path}", "progress=false"]
    calls = {"n": 0}

    def fake_update(self, episode, reward, note=""):
        calls["n"] += 1
        if calls["n"] == 1:  # Ctrl-C during the run: handled after the chunk
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(train_mod.Progress, "update", fake_update)
    # Python's own handler, whatever the test process inherited (a shell starting it in the
    # background with `&` or nohup ignores SIGINT, and Python then installs none)
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        cfg, resume = train_mod.resolve(argv)
        assert not resume
        s = train_mod.train(cfg, learner=train_fakes.LEARNER, quiet=True)
        # the trainer restores the handler it found
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, inherited)
    assert s["interrupted"] and s["episodes_done"] == 12 and ck.steps(str(tmp_path)) == [1]
    # the same command again continues the run; a different one is refused
    cfg2, resume2 = train_mod.resolve(argv)
    assert resume2 and cfg2 == dataclasses.replace(cfg, resume=str(tmp_path))
    s2 = train_mod.train(cfg2, resume=True, learner=train_fakes.LEARNER, quiet=True)
    assert not s2["interrupted"] and s2["episodes_done"] == 48
    assert ck.steps(str(tmp_path)) == [1, 4]
    with pytest.raises(train_mod.ConfigError, match="another config"):
        train_mod.resolve(argv[:-1] + ["seeds=2"])


def _numbered_buffer(capacity: int, n: int):
    """A buffer that received transitions 0..n-1 (obs[..., 0] = its number, reward = n*2)."""
    buf = replay.init(capacity, 2, 3)
    for start in range(0, n, 4):
        ids = np.arange(start, min(start + 4, n), dtype=np.float32)
        o = np.zeros((len(ids), 2, 3), np.float32)
        o[..., 0] = ids[:, None]
        r = np.stack([ids, 2 * ids], 1).astype(np.float32)
        buf = replay.add(buf, o, np.zeros((len(ids), 2), np.int32), r, o + 0.5)
    return buf


@pytest.mark.parametrize("n, kept", [(12, range(0, 12)), (23, range(3, 23))])
def test_sample_draws_only_stored_transitions(n, kept):
    """Partly filled (12 of 20 slots) and wrapped (23 into 20: transitions 0-2 overwritten):
    samples come only from the transitions the buffer holds, each of them, about uniformly;
    the reward statistics are those of the held transitions (numpy recomputation)."""
    import jax
    from scipy import stats

    buf = _numbered_buffer(20, n)
    b = replay.sample(buf, jax.random.PRNGKey(1), 4000)
    ids = np.asarray(b.obs[:, 0, 0]).astype(int)
    assert set(ids) == set(kept)                      # nothing else, nothing missing
    np.testing.assert_array_equal(np.asarray(b.next_obs[:, 0, 0]), ids + 0.5)
    counts = np.bincount(ids - kept[0], minlength=len(kept))
    assert stats.chisquare(counts).pvalue > 1e-3
    held = np.stack([np.array(kept), 2 * np.array(kept)], 1).astype(np.float64)
    st = replay.reward_stats(buf)
    np.testing.assert_allclose(st.mean, held.mean(0), rtol=1e-6)
    np.testing.assert_allclose(st.std, held.std(0), rtol=1e-5)
    np.testing.assert_allclose(st.team_mean, held.sum(1).mean(), rtol=1e-6)
    np.testing.assert_allclose(st.team_std, held.sum(1).std(), rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(b.reward_mean), np.asarray(st.mean))


def test_reward_statistics_do_not_depend_on_the_capacity():
    """Bitwise: the same transitions in a buffer of 20 slots, of 5000 and grown from 20 to 5000
    give the same statistics (what makes extending a run on resume exact)."""
    import jax

    small, big = _numbered_buffer(20, 17), _numbered_buffer(5000, 17)
    grown = replay.grow(small, 5000, 17)
    ref = jax.tree.leaves(replay.reward_stats(big))
    for buf in (small, grown):
        for a, b in zip(jax.tree.leaves(replay.reward_stats(buf)), ref, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(grown.ptr) == int(big.ptr) == 17 and int(grown.size) == 17
    for name in ("obs", "actions", "rewards", "next_obs"):
        np.testing.assert_array_equal(np.asarray(getattr(grown, name)),
                                      np.asarray(getattr(big, name)))
    with pytest.raises(ValueError, match="wrapped"):
        replay.grow(_numbered_buffer(20, 23), 5000, 23)
