"""API contract of envs_jax: make, metadata, reset/step shapes, jit/vmap, auto-reset, errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_jax

EXPECTED = {
    "co_comm": dict(n=2, obs=(3, 11), act=(3, 5), T=25),
    "rover_tower": dict(n=8, obs=(13,) * 4 + (8,) * 4, act=(5,) * 8, T=25),
    "co_tc": dict(n=8, obs=(86,) * 6 + (84,) * 2, act=(5,) * 8, T=100),
}
TASKS = [t for t in EXPECTED if t in envs_jax.TASKS]


@pytest.mark.parametrize("name", TASKS)
def test_metadata(name):
    env = envs_jax.make(name)
    exp = EXPECTED[name]
    assert env.name == name
    assert env.num_agents == exp["n"] == len(env.agent_names)
    assert env.obs_dims == exp["obs"]
    assert env.action_dims == exp["act"]
    assert env.max_obs_dim == max(exp["obs"])
    assert env.max_action_dim == max(exp["act"])
    assert env.episode_length == exp["T"]
    assert envs_jax.make(name, episode_length=7).episode_length == 7
    hash(env)  # usable as a static jit argument


@pytest.mark.parametrize("name", TASKS)
def test_reset_step_shapes_vmap_and_padding(name):
    env = envs_jax.make(name, episode_length=3)
    n_env = 4
    keys = jax.random.split(jax.random.PRNGKey(0), n_env)
    obs, state = jax.jit(jax.vmap(env.reset))(keys)
    assert obs.shape == (n_env, env.num_agents, env.max_obs_dim)
    assert obs.dtype == jnp.float32
    for i, d in enumerate(env.obs_dims):
        assert np.all(np.asarray(obs[:, i, d:]) == 0.0)
    step = jax.jit(jax.vmap(env.step))
    acts = jnp.ones((n_env, env.num_agents), jnp.int32)
    for t in range(1, 4):
        obs, state, rew, done, info = step(keys, state, acts)
        assert obs.shape == (n_env, env.num_agents, env.max_obs_dim)
        assert rew.shape == (n_env, env.num_agents) and rew.dtype == jnp.float32
        assert done.shape == (n_env,) and done.dtype == jnp.bool_
        assert bool(np.all(np.asarray(done) == (t >= 3)))
        assert info["terminated"].dtype == jnp.bool_ and not bool(np.any(info["terminated"]))
        np.testing.assert_array_equal(np.asarray(state.t), t)
        assert np.all(np.isfinite(np.asarray(obs)))


@pytest.mark.parametrize("name", TASKS)
def test_step_autoreset_keeps_true_next_obs(name):
    env = envs_jax.make(name, episode_length=2)
    key = jax.random.PRNGKey(1)
    obs, state = jax.jit(env.reset)(key)
    f = jax.jit(lambda k, s, a: envs_jax.step_autoreset(env, k, s, a))
    acts = jnp.full((env.num_agents,), 1, jnp.int32)
    k1, k2 = jax.random.split(key)
    o1, s1, _, d1, i1 = f(k1, state, acts)
    assert not bool(d1) and int(s1.t) == 1
    np.testing.assert_array_equal(np.asarray(o1), np.asarray(i1["next_obs"]))
    o2, s2, _, d2, i2 = f(k2, s1, acts)
    assert bool(d2) and int(s2.t) == 0
    # the true next obs equals a plain step; the returned obs is the reset's
    o_plain, *_ = jax.jit(env.step)(k2, s1, acts)
    np.testing.assert_allclose(np.asarray(i2["next_obs"]), np.asarray(o_plain), atol=1e-5)
    o_reset, s_reset = jax.jit(env.reset)(k2)
    np.testing.assert_allclose(np.asarray(o2), np.asarray(o_reset), atol=1e-5)
    np.testing.assert_allclose(np.asarray(s2.pos), np.asarray(s_reset.pos), atol=1e-6)
    assert not np.allclose(np.asarray(o2), np.asarray(i2["next_obs"]))


def test_bad_input_errors():
    with pytest.raises(ValueError, match="unknown task"):
        envs_jax.make("simple_spread")
    with pytest.raises(TypeError, match="episode_length"):
        envs_jax.make("co_comm", episode_length=2.5)
    with pytest.raises(TypeError, match="episode_length"):
        envs_jax.make("co_comm", episode_length=True)
    with pytest.raises(ValueError, match="episode_length"):
        envs_jax.make("co_comm", episode_length=0)
    with pytest.raises(ValueError, match="unknown override"):
        envs_jax.make("co_comm", horizon=3)
    env = envs_jax.make("co_comm")
    _, state = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="shape"):
        jax.jit(env.step)(jax.random.PRNGKey(0), state, jnp.zeros((3,), jnp.int32))
    with pytest.raises(TypeError, match="integer"):
        env.step(jax.random.PRNGKey(0), state, jnp.zeros((2,), jnp.float32))
    with pytest.raises(ValueError, match="pos must have shape"):
        env.state_from_arrays(pos=np.zeros((4, 2)), goal=0)


def test_state_from_arrays_roundtrip_co_comm():
    env = envs_jax.make("co_comm")
    pos = np.array([[0.0, 0.0], [0.1, 0.2], [0.5, 0.5], [-0.5, 0.3], [0.9, -0.9]])
    s = env.state_from_arrays(pos=pos, goal=2)
    obs = np.asarray(env.observe(s))
    np.testing.assert_allclose(obs[0, :3], [0.15, 0.15, 0.65], rtol=1e-6)
    np.testing.assert_allclose(obs[1, 2:8], (pos[2:] - pos[1]).reshape(-1), rtol=1e-6)
    _, s2, rew, _, _ = env.step(jax.random.PRNGKey(0), s, jnp.array([1, 0]))
    np.testing.assert_allclose(np.asarray(s2.comm[0]), [0, 1, 0])
    d2 = np.sum((pos[1] - pos[4]) ** 2)
    np.testing.assert_allclose(np.asarray(rew), [-d2, -d2], rtol=1e-6)


@pytest.mark.parametrize("name", ["co_comm"])
def test_vmapped_autoreset_matches_per_env_semantics(name):
    # envs at different times: some reach the limit this step, some do not
    env = envs_jax.make(name, episode_length=3)
    n_env = 6
    keys = jax.random.split(jax.random.PRNGKey(4), n_env)
    _, states = jax.vmap(env.reset)(keys)
    states = states.replace(t=jnp.array([0, 1, 2, 2, 1, 2], jnp.int32))
    acts = jnp.full((n_env, env.num_agents), 3, jnp.int32)
    auto = jax.jit(jax.vmap(lambda k, s, a: envs_jax.step_autoreset(env, k, s, a)))
    obs, st, rew, done, info = auto(keys, states, acts)
    np.testing.assert_array_equal(np.asarray(done), [False, False, True, True, False, True])
    for e in range(n_env):
        s_e = jax.tree.map(lambda x, e=e: x[e], states)
        o1, s1, r1, d1, _ = jax.jit(env.step)(keys[e], s_e, acts[e])
        o0, s0 = jax.jit(env.reset)(keys[e])
        np.testing.assert_allclose(np.asarray(info["next_obs"][e]), np.asarray(o1), atol=1e-6)
        np.testing.assert_allclose(np.asarray(rew[e]), np.asarray(r1), atol=1e-6)
        want_obs, want_pos = (o0, s0.pos) if bool(d1) else (o1, s1.pos)
        np.testing.assert_allclose(np.asarray(obs[e]), np.asarray(want_obs), atol=1e-6)
        np.testing.assert_allclose(np.asarray(st.pos[e]), np.asarray(want_pos), atol=1e-6)
        assert int(st.t[e]) == (0 if bool(d1) else int(s1.t))
    # no env done: the reset branch is skipped, the result is the plain step
    states2 = states.replace(t=jnp.zeros((n_env,), jnp.int32))
    obs2, st2, _, done2, info2 = auto(keys, states2, acts)
    assert not np.any(np.asarray(done2))
    np.testing.assert_array_equal(np.asarray(obs2), np.asarray(info2["next_obs"]))
    # unbatched actions (in_axes None) and a nested vmap give the same results
    auto_b = jax.vmap(lambda k, s: envs_jax.step_autoreset(env, k, s, acts[0]))
    o_b, *_ = jax.jit(auto_b)(keys, states)
    np.testing.assert_allclose(np.asarray(o_b), np.asarray(obs), atol=1e-6)
    nested = jax.jit(jax.vmap(jax.vmap(lambda k, s, a: envs_jax.step_autoreset(env, k, s, a))))
    resh = lambda x: x.reshape((2, 3) + x.shape[1:])
    o_n, *_ = nested(resh(keys), jax.tree.map(resh, states), resh(acts))
    np.testing.assert_allclose(np.asarray(o_n).reshape(obs.shape), np.asarray(obs), atol=1e-6)
