"""Rover-Tower specifics: squared-distance bonus threshold, pairing routes obs and rewards."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_jax

pytestmark = pytest.mark.usefixtures("x64")  # float64 in this module (tests/conftest.py)


def _state(env, q_pair0, perm=(2, 0, 3, 1), goals=(5, 5, 0, 1)):
    pos = np.zeros((14, 2))
    pos[8:] = np.linspace(-0.9, 0.9, 12).reshape(6, 2)
    rng = np.random.default_rng(0)
    pos[:8] = rng.uniform(-1, 1, (8, 2))
    # rover of tower 0 at squared distance q_pair0 (along x) from the goal of tower 0
    pos[perm[0]] = pos[8 + goals[0]] + [np.sqrt(q_pair0), 0.0]
    return env.state_from_arrays(pos=pos, listener_of_speaker=np.array(perm),
                                 goal_of_speaker=np.array(goals)), pos


@pytest.mark.parametrize("q, bonus", [(0.1725 - 1e-9, True), (0.1725 + 1e-9, False),
                                      (0.3, False), (0.05, True)])
def test_bonus_threshold_on_squared_distance(q, bonus):
    env = envs_jax.make("rover_tower")
    s, _ = _state(env, q)
    r = np.asarray(env.rewards(s))
    expect = -q + (10.0 if bonus else 0.0)
    np.testing.assert_allclose(r[4], expect, atol=1e-9)  # tower 0
    np.testing.assert_allclose(r[2], expect, atol=1e-9)  # its rover L(0) = 2


@pytest.mark.parametrize("dist, bonus", [(0.4153, True), (0.4154, False)])
def test_bonus_radius_is_euclidean_in_both_coordinates(dist, bonus):
    """The bonus radius is sqrt(0.1725) = 0.41533: a rover on the diagonal at Euclidean
    distance 0.4153 gets it, at 0.4154 not (an x-only, L1 or L-inf distance would differ)."""
    env = envs_jax.make("rover_tower")
    s, pos = _state(env, 0.2)
    pos = pos.copy()
    pos[2] = pos[8 + 5] + dist / np.sqrt(2.0)  # rover of tower 0 (perm[0] = 2), goal 5
    s = env.state_from_arrays(pos=pos, listener_of_speaker=np.array((2, 0, 3, 1)),
                              goal_of_speaker=np.array((5, 5, 0, 1)))
    r = np.asarray(env.rewards(s))
    np.testing.assert_allclose(r[4], -dist**2 + (10.0 if bonus else 0.0), atol=1e-9)


def test_pairing_routes_observations_and_rewards():
    env = envs_jax.make("rover_tower")
    perm, goals = (2, 0, 3, 1), (5, 5, 0, 1)
    s, pos = _state(env, 0.2, perm, goals)
    acts = jnp.array([1, 2, 3, 4, 0, 1, 2, 4])  # towers send symbols 0, 1, 2, 4
    obs, s2, rew, _, _ = env.step(jax.random.PRNGKey(0), s, acts)
    obs, rew = np.asarray(obs), np.asarray(rew)
    p2 = np.asarray(s2.pos)
    for i, l in enumerate(perm):
        # rover l sees tower i's one-hot and symbol, own position and velocity
        np.testing.assert_array_equal(obs[l, :4], np.eye(4)[i])
        np.testing.assert_array_equal(obs[l, 4:9], np.eye(5)[int(acts[4 + i])])
        np.testing.assert_allclose(obs[l, 9:11], p2[l], atol=1e-12)
        np.testing.assert_allclose(obs[l, 11:13], np.asarray(s2.vel[l]), atol=1e-12)
        # tower i sees its rover's one-hot, its position and the goal position
        np.testing.assert_array_equal(obs[4 + i, :4], np.eye(4)[l])
        np.testing.assert_allclose(obs[4 + i, 4:6], p2[l], atol=1e-12)
        np.testing.assert_allclose(obs[4 + i, 6:8], pos[8 + goals[i]], atol=1e-12)
        assert np.all(obs[4 + i, 8:] == 0)
        q = np.sum((p2[l] - pos[8 + goals[i]]) ** 2)
        r = -q + (10.0 if q < 0.1725 else 0.0)
        np.testing.assert_allclose([rew[4 + i], rew[l]], [r, r], atol=1e-12)
    # towers never move, rovers moved with dv = 0.225 in the chosen direction
    np.testing.assert_array_equal(p2[4:], pos[4:])
    np.testing.assert_allclose(np.asarray(s2.vel[:4]),
                               0.225 * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]]), atol=1e-12)
