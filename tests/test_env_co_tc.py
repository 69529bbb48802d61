"""Co-TC edge cases of spec §4 / §8.2 (4): pick-up timeline, -999 treasure, double counting,
pick-up-and-deliver, collector penalty, deposit shaping, stable sorting ties."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_jax

NOOP = jnp.zeros((8,), jnp.int32)


pytestmark = pytest.mark.usefixtures("x64")  # float64 in this module (tests/conftest.py)


@pytest.fixture(scope="module")
def env():
    return envs_jax.make("co_tc")


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


def _far_layout():
    """Agents and treasures well apart (> 0.3 between any two)."""
    pos = np.zeros((14, 2))
    grid = [(x, y) for y in (-0.9, -0.45, 0.0, 0.45, 0.9) for x in (-0.9, -0.45, 0.0, 0.45, 0.9)]
    for i in range(14):
        pos[i] = grid[i]
    return pos


def test_pickup_timeline_and_dead_treasure(env, step):
    pos = _far_layout()
    pos[0] = pos[8] + [0.03, 0.0]  # collector 0 next to treasure 0
    types = np.array([1, 0, 0, 1, 0, 1])
    s = env.state_from_arrays(pos=pos, treasure_type=types)
    key = jax.random.PRNGKey(3)
    obs1, s1, r1, _, _ = step(key, s, NOOP)
    # +5 to everyone at the pick-up step: G = 5
    d0 = np.linalg.norm(np.asarray(s1.pos[0]) - pos[8:], axis=1).min()
    np.testing.assert_allclose(float(r1[0]), -0.1 * d0 + 5.0, atol=1e-12)
    # observation of the pick-up step still shows holding None and the treasure in place
    assert np.all(np.asarray(obs1[0, 4:6]) == 0)
    assert int(s1.holding[0]) == 1 and not bool(s1.treasure_alive[0])
    np.testing.assert_array_equal(np.asarray(s1.pos[8]), [-999.0, -999.0])
    # next step: holding visible, treasure at -999 sorted last with its old type
    obs2, s2, r2, _, _ = step(key, s1, NOOP)
    o = np.asarray(obs2)
    np.testing.assert_array_equal(o[0, 4:6], [0, 1])
    p_agents = np.asarray(s2.pos[:8])
    for a in range(8):
        base = 62 if a < 6 else 60
        last = o[a, base + 20: base + 24]
        np.testing.assert_allclose(last[:2], -999.0 - p_agents[a], atol=1e-9)
        np.testing.assert_array_equal(last[2:], [0, 1])
    # holding collector is shaped towards deposit 1, no pick-up reward any more
    d_dep = np.linalg.norm(p_agents[0] - p_agents[7])
    np.testing.assert_allclose(float(r2[0]), -0.1 * d_dep, atol=1e-12)
    # deposit 1 is shaped towards its holder, deposit 0 towards the collector centroid
    np.testing.assert_allclose(float(r2[7]), -0.1 * d_dep, atol=1e-12)
    cen = p_agents[:6].mean(0)
    np.testing.assert_allclose(float(r2[6]), -0.1 * np.linalg.norm(cen - p_agents[6]),
                               atol=1e-12)
    # after step 2 it has respawned inside [-0.95, 0.95]^2, and the obs of step 3 shows it
    assert bool(s2.treasure_alive[0])
    assert np.all(np.abs(np.asarray(s2.pos[8])) <= 0.95)
    obs3, *_ = step(key, s2, NOOP)
    assert np.all(np.abs(np.asarray(obs3)) < 10)


def test_two_collectors_on_one_treasure_count_twice(env, step):
    pos = _far_layout()
    pos[0] = pos[9] + [0.0, 0.045]
    pos[3] = pos[9] - [0.0, 0.045]
    s = env.state_from_arrays(pos=pos, treasure_type=np.array([0, 1, 0, 0, 0, 0]))
    _, s1, r1, _, _ = step(jax.random.PRNGKey(0), s, NOOP)
    p = np.asarray(s1.pos)
    assert np.linalg.norm(p[0] - pos[9]) < 0.075 and np.linalg.norm(p[3] - pos[9]) < 0.075
    assert np.linalg.norm(p[0] - p[3]) >= 0.1  # no collector penalty here
    d3 = np.linalg.norm(p[3] - pos[8:], axis=1).min()
    np.testing.assert_allclose(float(r1[3]), -0.1 * d3 + 10.0, atol=1e-12)  # G = 2 x 5
    np.testing.assert_allclose(float(r1[7]) - float(r1[6]),
                               -0.1 * (np.linalg.norm(p[:6].mean(0) - p[7])
                                       - np.linalg.norm(p[:6].mean(0) - p[6])), atol=1e-12)
    # only the lower-index collector takes it
    np.testing.assert_array_equal(np.asarray(s1.holding), [1, -1, -1, -1, -1, -1])


def _acts(**kw):
    a = np.zeros(8, np.int32)
    for k, v in kw.items():
        a[int(k[1:])] = v
    return jnp.asarray(a)


def test_pickup_and_deliver_in_one_step(env, step):
    pos = _far_layout()
    pos[0] = pos[10] + [0.03, 0.0]
    pos[7] = pos[10] + [0.03, 0.15]  # deposit 1; both move 0.0225 towards each other
    s = env.state_from_arrays(pos=pos, treasure_type=np.array([0, 0, 1, 0, 0, 0]))
    _, s1, r1, _, _ = step(jax.random.PRNGKey(0), s, _acts(a0=3, a7=4))
    p = np.asarray(s1.pos)
    assert np.linalg.norm(p[0] - p[7]) < 0.125 and np.linalg.norm(p[0] - pos[10]) < 0.075
    # only the pick-up reward (holding was None when rewards were computed)
    d5 = np.linalg.norm(p[5] - pos[8:], axis=1).min()
    np.testing.assert_allclose(float(r1[5]), -0.1 * d5 + 5.0, atol=1e-12)
    assert int(s1.holding[0]) == -1 and not bool(s1.treasure_alive[2])
    # a holding collector at its deposit pays +5 to everyone, then delivers
    pos = _far_layout()
    pos[2] = pos[6] + [0.15, 0.0]
    s = env.state_from_arrays(pos=pos, treasure_type=np.zeros(6, int),
                              holding=np.array([-1, -1, 0, -1, -1, -1]))
    _, s1, r1, _, _ = step(jax.random.PRNGKey(0), s, _acts(a2=2, a6=1))
    p = np.asarray(s1.pos)
    d = np.linalg.norm(p[2] - p[6])
    assert d < 0.125
    np.testing.assert_allclose(float(r1[2]), -0.1 * d + 5.0, atol=1e-12)
    np.testing.assert_allclose(float(r1[6]), -0.1 * d + 5.0, atol=1e-12)
    d0 = np.linalg.norm(p[0] - pos[8:], axis=1).min()
    np.testing.assert_allclose(float(r1[0]), -0.1 * d0 + 5.0, atol=1e-12)
    assert int(s1.holding[2]) == -1


def test_collector_penalty_counted_by_both(env, step):
    pos = _far_layout()
    pos[1] = pos[4] - [0.12, 0.0]
    s = env.state_from_arrays(pos=pos, treasure_type=np.zeros(6, int))
    _, s1, r1, _, _ = step(jax.random.PRNGKey(0), s, _acts(a1=1, a4=2))
    p = np.asarray(s1.pos)
    assert np.linalg.norm(p[1] - p[4]) < 0.1
    for c in (1, 4):
        dmin = np.linalg.norm(p[c] - p[8:], axis=1).min()
        np.testing.assert_allclose(float(r1[c]), -5.0 - 0.1 * dmin, atol=1e-12)
    dmin = np.linalg.norm(p[0] - p[8:], axis=1).min()
    np.testing.assert_allclose(float(r1[0]), -0.1 * dmin, atol=1e-12)


def test_sorting_ties_fall_back_to_entity_index(env):
    pos = _far_layout()
    pos[8 + 2] = [0.5, 0.5]
    pos[8 + 4] = [0.5, 0.5]  # treasures 2 and 4 coincide
    pos[8 + 1] = [-999.0, -999.0]
    pos[8 + 5] = [-999.0, -999.0]  # two dead treasures tie at -999
    pos[0] = [0.0, 0.0]
    pos[3] = [0.3, 0.0]
    pos[5] = [-0.3, 0.0]  # collectors 3 and 5 at equal distance from collector 0
    types = np.array([0, 1, 1, 0, 0, 0])
    s = env.state_from_arrays(pos=pos, treasure_type=types,
                              treasure_alive=np.array([1, 0, 1, 1, 1, 0]),
                              holding=np.array([-1, -1, -1, 0, -1, 1]))
    o_all = np.asarray(jax.jit(env.observe)(s))
    o = o_all[0]
    others = o[6:62].reshape(7, 8)
    # nearest two others: collector 3 (holding 0) then collector 5 (holding 1)
    np.testing.assert_allclose(others[0, :2], [0.3, 0.0], atol=1e-12)
    np.testing.assert_array_equal(others[0, 4:8], [0, 0, 1, 0])
    np.testing.assert_allclose(others[1, :2], [-0.3, 0.0], atol=1e-12)
    np.testing.assert_array_equal(others[1, 4:8], [0, 0, 0, 1])
    d_o = np.linalg.norm(others[:, :2], axis=1)
    assert np.all(np.diff(d_o) >= 0)
    tr = o[62:86].reshape(6, 4)
    d_t = np.linalg.norm(tr[:, :2], axis=1)
    assert np.all(np.diff(d_t) >= 0)
    k = int(np.argmax(np.all(np.isclose(tr[:, :2], [0.5, 0.5]), axis=1)))
    np.testing.assert_array_equal(tr[k, 2:], [0, 1])  # treasure 2 (type 1) before 4 (type 0)
    np.testing.assert_array_equal(tr[k + 1, 2:], [1, 0])
    np.testing.assert_array_equal(tr[4, 2:], [0, 1])  # dead treasure 1 (type 1) then 5 (type 0)
    np.testing.assert_array_equal(tr[5, 2:], [1, 0])
    np.testing.assert_allclose(tr[4:, :2], -999.0, atol=1e-12)
    # deposits: [onehot2(d), 0, 0] as seen by others; deposit rows padded with two zeros
    assert np.all(o_all[6:, 84:] == 0)


def test_contact_worked_example_in_env(env, step):
    pos = _far_layout()
    pos[0] = [0.8, 0.0]
    pos[6] = [0.8, 0.1]
    s = env.state_from_arrays(pos=pos, treasure_type=np.zeros(6, int))
    _, s1, _, _, _ = step(jax.random.PRNGKey(0), s, NOOP)
    np.testing.assert_allclose(np.asarray(s1.vel[0]), [0.0, -0.5625], atol=1e-6)
    np.testing.assert_allclose(np.asarray(s1.vel[6]), [0.0, 0.049383], atol=1e-6)
