"""Reset distributions, checked statistically (spec §2.2, §3.2, §4.2, §8.2 (6))."""

import itertools

import jax
import numpy as np
import pytest
from scipy import stats

import envs_jax

N = 20000


def _resets(name):
    env = envs_jax.make(name)
    keys = jax.random.split(jax.random.PRNGKey(123), N)
    obs, s = jax.jit(jax.vmap(env.reset))(keys)
    return env, np.asarray(obs), s


def _uniform_ok(x, lo, hi):
    x = np.asarray(x).reshape(-1)
    assert x.min() >= lo and x.max() <= hi
    assert x.min() < lo + 0.01 and x.max() > hi - 0.01
    assert stats.kstest(x[:50000], stats.uniform(loc=lo, scale=hi - lo).cdf).pvalue > 1e-4


def _freq_ok(x, k):
    counts = np.bincount(np.asarray(x).reshape(-1), minlength=k)
    assert len(counts) == k
    assert stats.chisquare(counts).pvalue > 1e-4, counts


def test_co_comm_reset():
    env, obs, s = _resets("co_comm")
    _uniform_ok(s.pos, -1.0, 1.0)
    assert np.all(np.asarray(s.vel) == 0) and np.all(np.asarray(s.comm) == 0)
    _freq_ok(s.goal, 3)
    g = np.asarray(s.goal)
    np.testing.assert_allclose(obs[:, 0, :3], 0.15 + 0.5 * np.eye(3)[g], atol=1e-6)
    assert np.all(np.asarray(s.t) == 0)


def test_rover_tower_reset():
    env, obs, s = _resets("rover_tower")
    _uniform_ok(s.pos, -1.0, 1.0)
    perm = np.asarray(s.listener_of_speaker)
    assert np.all(np.sort(perm, axis=1) == np.arange(4))
    index = {p: i for i, p in enumerate(itertools.permutations(range(4)))}
    _freq_ok(np.array([index[tuple(p)] for p in perm]), 24)
    goals = np.asarray(s.goal_of_speaker)
    _freq_ok(goals, 6)
    # with replacement and independent: P(g0 == g1) = 1/6, some pairs share goals
    share = np.mean(goals[:, 0] == goals[:, 1])
    assert abs(share - 1 / 6) < 0.015
    assert np.mean([len(set(g)) < 4 for g in goals]) > 0.6  # 1 - 6*5*4*3/6^4 = 0.72


def test_co_tc_reset():
    env, obs, s = _resets("co_tc")
    pos = np.asarray(s.pos)
    _uniform_ok(pos[:, :8], -1.0, 1.0)
    _uniform_ok(pos[:, 8:], -0.95, 0.95)
    _freq_ok(s.treasure_type, 2)
    assert np.all(np.asarray(s.treasure_alive)) and np.all(np.asarray(s.holding) == -1)
    assert np.all(np.asarray(s.vel) == 0)
    assert obs.shape == (N, 8, 86) and np.all(obs[:, :6, 4:6] == 0)


@pytest.mark.parametrize("name", ["co_comm", "rover_tower", "co_tc"])
def test_reset_depends_on_key(name):
    env = envs_jax.make(name)
    o1, _ = env.reset(jax.random.PRNGKey(0))
    o2, _ = env.reset(jax.random.PRNGKey(1))
    o3, _ = env.reset(jax.random.PRNGKey(0))
    assert not np.allclose(np.asarray(o1), np.asarray(o2))
    np.testing.assert_array_equal(np.asarray(o1), np.asarray(o3))
