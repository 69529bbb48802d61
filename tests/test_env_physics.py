"""Worked physics examples of spec §1.9 and engine edge cases (speed cap, softplus contact)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_jax
from envs_jax import core

pytestmark = pytest.mark.usefixtures("x64")  # float64 in this module (tests/conftest.py)


def test_co_comm_listener_velocity_sequence():
    env = envs_jax.make("co_comm")
    pos = np.zeros((5, 2))
    pos[2:] = [[0.5, 0.5], [-0.5, 0.5], [0.0, -0.5]]
    s = env.state_from_arrays(pos=pos, goal=0)
    vx, px = [], []
    for _ in range(3):
        _, s, _, _, _ = env.step(jax.random.PRNGKey(0), s, jnp.array([0, 1]))
        vx.append(float(s.vel[1, 0]))
        px.append(float(s.pos[1, 0]))
    np.testing.assert_allclose(vx, [0.5, 0.875, 1.15625], atol=1e-12)
    np.testing.assert_allclose(np.diff([0.0] + px), [0.05, 0.0875, 0.115625], atol=1e-12)


def test_accel_counted_twice_mass_independent():
    # scenarios B/C mover at rest, index 1 three times: 0.225, 0.39375, 0.5203125
    pos = jnp.zeros((1, 2))
    vel = jnp.zeros((1, 2))
    out = []
    for _ in range(3):
        f = core.action_force(jnp.array([1]), 1.0, 1.5, jnp.float64)
        pos, vel = core.integrate(pos, vel, f, 1.0, 1.0)
        out.append(float(vel[0, 0]))
    np.testing.assert_allclose(out, [0.225, 0.39375, 0.5203125], atol=1e-12)
    # a deposit (m = 2.25) pushed with index 3 (+y) gains exactly +0.225
    f = core.action_force(jnp.array([3]), 2.25, 1.5, jnp.float64)
    _, v = core.integrate(jnp.zeros((1, 2)), jnp.zeros((1, 2)), f, 2.25, 1.0)
    np.testing.assert_allclose(np.asarray(v[0]), [0.0, 0.225], atol=1e-12)
    # direction convention 2 = -x, 4 = -y
    np.testing.assert_array_equal(
        np.asarray(core.move_direction(jnp.arange(5), jnp.float64)),
        [[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]],
    )


def test_speed_cap_exact():
    vel = jnp.array([[0.9, 0.9]])
    f = core.action_force(jnp.array([1]), 1.0, 1.5, jnp.float64)
    _, v = core.integrate(jnp.zeros((1, 2)), vel, f, 1.0, 1.0)
    np.testing.assert_allclose(float(core.norm2(v)[0]), 1.0, atol=1e-15)
    # below the cap nothing changes
    _, v2 = core.integrate(jnp.zeros((1, 2)), jnp.array([[0.1, 0.0]]), f, 1.0, 1.0)
    np.testing.assert_allclose(np.asarray(v2[0]), [0.075 + 0.225, 0.0], atol=1e-15)


def test_contact_collector_deposit_worked_example():
    pos = jnp.array([[0.8, 0.0], [0.8, 0.1]])
    f = core.contact_forces(pos, np.array([0.05, 0.075]), np.array([1.0, 2.25]))
    # base |F| = 2.5; collector gets (m_b/m_a) F = 2.25 * 2.5 along -y
    np.testing.assert_allclose(np.asarray(f), [[0, -5.625], [0, 2.5 / 2.25]], rtol=1e-9)
    _, v = core.integrate(pos, jnp.zeros((2, 2)), f, jnp.array([1.0, 2.25]), 1.0)
    np.testing.assert_allclose(np.asarray(v), [[0, -0.5625], [0, 0.049383]], atol=1e-6)


def test_contact_two_collectors_and_softplus_limits():
    pos = jnp.array([[0.0, 0.0], [0.08, 0.0]])
    f = core.contact_forces(pos, np.array([0.05, 0.05]), np.ones(2))
    _, v = core.integrate(pos, jnp.zeros((2, 2)), f, 1.0, 1.0)
    np.testing.assert_allclose(np.abs(np.asarray(v[:, 0])), [0.2, 0.2], rtol=1e-6)
    assert float(v[0, 0]) < 0 < float(v[1, 0])
    # at exactly d = d_min: penetration k ln 2 -> |F| = 100 k ln 2
    pos = jnp.array([[0.0, 0.0], [0.1, 0.0]])
    f = core.contact_forces(pos, np.array([0.05, 0.05]), np.ones(2))
    np.testing.assert_allclose(float(f[1, 0]), 100 * 1e-3 * np.log(2), rtol=1e-12)
    # far field: tiny but finite, no overflow (logaddexp)
    pos = jnp.array([[0.0, 0.0], [0.2, 0.0]])
    f = core.contact_forces(pos, np.array([0.05, 0.05]), np.ones(2))
    assert np.all(np.isfinite(np.asarray(f))) and 0 < float(f[1, 0]) < 1e-40
    # coincident bodies: no NaN
    f = core.contact_forces(jnp.zeros((2, 2)), np.array([0.05, 0.05]), np.ones(2))
    assert np.all(np.asarray(f) == 0)


def test_ranks_stable():
    keys = jnp.array([0.3, 0.1, 0.3, -1.0, 0.1])
    np.testing.assert_array_equal(np.asarray(core.ranks(keys)), [3, 1, 4, 0, 2])
    np.testing.assert_array_equal(
        np.argsort(np.asarray(core.ranks(keys))), np.argsort(np.asarray(keys), kind="stable")
    )
