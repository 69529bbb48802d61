"""Unit checks of IQL / VDN / QMIX / MMD-MIX (baselines spec §11) against NumPy references.

Every update test runs the learner's real `update_with_draws` (random draws injected) on a
tiny Co-Comm-shaped batch and compares its loss, target mean and Q mean with
`value_reference.update_reference`, an independent float64 NumPy implementation. The states
are rigged so that the checks bite: the target parameters differ from the online ones (so
double-Q's online argmax and the target value come from different nets), and the output
bias makes the padded actions 3, 4 of the speaker look best (a target max or argmax over
padded actions would change the numbers).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
import value_reference as ref

from c2e_jax import algos
from c2e_jax.algos import base
from c2e_jax.algos.value import LEARNERS, IQLConfig, MMDMIXConfig, QMIXConfig, VDNConfig, losses
from c2e_jax.algos.value import learner as vl
from c2e_jax.algos.value.flops import update_flops
from c2e_jax.nets.mixers import MonotonicMixer
from c2e_jax.train import replay
from c2e_jax.types import Batch, EnvSpec

SPEC = EnvSpec((3, 11), (3, 5))          # Co-Comm: the speaker has 3 of 5 actions
B = 64
NET = {"hidden": (32, 32), "batch_size": B}
MIX = {"mixing_embed": 8, "hypernet_hidden": 16}
# every option of the spec is exercised by one of these (each is one compiled update)
CONFIGS = {
    "iql": IQLConfig(**NET),
    # the shared options ride on VDN: separate nets per agent, plain target max, soft targets
    "vdn_opts": VDNConfig(**NET, share_params=False, double_q=False, target_update="soft",
                          tau=0.9),
    "qmix": QMIXConfig(**NET, **MIX, target_update_interval=3),
    "mmd_r1": MMDMIXConfig(**NET, **MIX),
    # the QMIX options ride on MMD-MIX (a QMIXConfig): 1-layer hypernets on the padded state
    "mmd_opts": MMDMIXConfig(**NET, **MIX, mmd_rem="R2", mmd_particle_bias="shared",
                             mmd_bandwidths="wide", hypernet_layers=1, state_padded=True,
                             optimizer="rmsprop"),
}


def make_batch(seed, spec=SPEC, b=B) -> Batch:
    """A random batch (numpy draws): zero-padded obs, valid actions, some terminal flags,
    per-agent and team statistics that differ from each other."""
    rng = np.random.default_rng(seed)
    n, d = spec.num_agents, spec.max_obs_dim
    m = (np.arange(d)[None] < np.asarray(spec.obs_dims)[:, None]).astype(np.float32)
    f = lambda x: jnp.asarray(x, jnp.float32)
    return Batch(obs=f(rng.normal(size=(b, n, d)) * m),
                 actions=jnp.asarray(rng.integers(0, 1000, (b, n)) % np.asarray(
                     spec.action_dims), jnp.int32),
                 rewards=f(rng.normal(size=(b, n)) - 1.0),
                 next_obs=f(rng.normal(size=(b, n, d)) * m),
                 dones=f(rng.uniform(size=(b, n)) < 0.25),
                 reward_mean=f(np.linspace(-0.8, -1.2, n)),
                 reward_std=f(np.linspace(0.9, 1.3, n)),
                 team_reward_mean=f(-2.1), team_reward_std=f(1.7))


@functools.cache
def rigged_state(name: str):
    """init, then target = online + noise and the padded actions' output bias +5."""
    cfg = CONFIGS[name]
    st = vl.init(jax.random.key(0), cfg, SPEC)
    a, p = SPEC.max_action_dim, cfg.particles
    params = jax.tree.map(np.array, st.params)
    bias = params["agent"]["out"]["bias"]
    bias.reshape(bias.shape[:-1] + (a, p))[..., 3:, :] += 5.0
    rng = np.random.default_rng(1)
    target = jax.tree.map(lambda x: x + 0.3 * rng.normal(size=x.shape).astype(x.dtype), params)
    return st.replace(params=jax.tree.map(jnp.asarray, params),
                      target_params=jax.tree.map(jnp.asarray, target))


@functools.cache
def compiled_update(name: str):
    """(AOT-compiled update_with_draws, state, batch, draws) of a config: one compile serves
    the NumPy comparison, the target-refresh check and XLA's FLOP count."""
    cfg = CONFIGS[name]
    st, batch = rigged_state(name), make_batch(7)
    draws = vl.sample_draws(jax.random.key(9), cfg)
    fn = jax.jit(vl.update_with_draws).lower(st, batch, draws).compile()
    return fn, st, batch, draws


# ----------------------------------------------------------------------------- config


def test_defaults_are_profile_h_and_registry():
    for name, cls in (("iql", IQLConfig), ("vdn", VDNConfig), ("qmix", QMIXConfig),
                      ("mmd_mix", MMDMIXConfig)):
        c = algos.get(name).config()
        assert type(c) is cls and c.method == name and algos.get(name).learner is LEARNERS[name]
        assert (c.hidden, c.lr, c.optimizer, c.gamma, c.batch_size) == ((128, 128), 1e-3,
                                                                          "adam", 0.99, 1024)
        assert (c.grad_clip, c.double_q, c.target_update, c.target_update_interval) == (
            10.0, True, "hard", 200)
        assert (c.epsilon_start, c.epsilon_end, c.epsilon_anneal) == (1.0, 0.05, 50_000)
        assert c.share_params and c.reward_norm == "buffer" and c.team_reward == "sum"
        assert all(base.field_help(cls).values())  # every field has its --help line
        hash(c)
    q, m = QMIXConfig(), MMDMIXConfig()
    assert (q.mixing_embed, q.hypernet_hidden, q.hypernet_layers, q.state_padded) == (
        32, 64, 2, False)
    assert (m.num_particles, m.mmd_bandwidths, m.mmd_rem, m.mmd_particle_bias) == (
        8, "default", "R1", "per_particle")
    assert IQLConfig().reward == "individual" and not IQLConfig().uses_team_reward
    assert IQLConfig().obs_clip is None                      # raw observations, as pymarl
    x = np.asarray([[-999.0, 0.5, 12.0]])
    np.testing.assert_array_equal(vl.network_obs(x, IQLConfig(obs_clip=10)), [[-10, 0.5, 10]])


@pytest.mark.parametrize("cls, kwargs, field", [
    (IQLConfig, {"reward": "shared"}, "IQLConfig.reward"),
    (VDNConfig, {"epsilon_anneal": 0}, "VDNConfig.epsilon_anneal"),
    (VDNConfig, {"epsilon_end": 1.5}, "VDNConfig.epsilon_end"),
    (QMIXConfig, {"hypernet_layers": 3}, "QMIXConfig.hypernet_layers"),
    (QMIXConfig, {"target_update": "polyak"}, "QMIXConfig.target_update"),
    (MMDMIXConfig, {"mmd_rem": "R3"}, "MMDMIXConfig.mmd_rem"),
    (MMDMIXConfig, {"num_particles": 0}, "MMDMIXConfig.num_particles"),
    (MMDMIXConfig, {"hidden": ()}, "MMDMIXConfig.hidden"),
    (IQLConfig, {"gamma": 1.2}, "IQLConfig.gamma"),
    (VDNConfig, {"obs_clip": 0.0}, "VDNConfig.obs_clip"),
])
def test_invalid_values_name_the_field(cls, kwargs, field):
    with pytest.raises(ValueError, match=field):
        cls(**kwargs)


# ----------------------------------------------------------------------------- exploration


def test_epsilon_schedule_at_the_checkpoints():
    """§11.6: eps(0) = 1, eps(25 000) = 0.525, eps(>= 50 000) = 0.05 (t over all envs).

    start - (start - end) * frac is a difference of terms of magnitude 1 in float32, so its
    rounding is a few ulps of 1 (eps_f32 = 1.2e-7), whether or not XLA fuses it into an FMA:
    atol 4 ulps of 1."""
    hp = vl.default_hparams(VDNConfig())
    eps = jax.jit(jax.vmap(lambda t: losses.epsilon(t, hp.epsilon_start, hp.epsilon_end,
                                                    hp.epsilon_anneal)))
    got = eps(jnp.asarray([0, 25_000, 50_000, 200_000, 2**30], jnp.int32))
    np.testing.assert_allclose(got, [1.0, 0.525, 0.05, 0.05, 0.05], rtol=0, atol=4.8e-7)


def test_random_actions_are_uniform_over_valid_actions():
    """At t = 0 (eps = 1) every action is random: the speaker's are uniform over its 3 valid
    actions (chi-square) and never padded; the listener's uniform over 5. At eps = 0.05 the
    greedy action is kept with probability 1 - eps + eps / n_i; explore=False is greedy (and
    never one of the rigged, highest-valued padded actions); another key gives other draws."""
    st = rigged_state("iql")
    obs = make_batch(1, b=6000).obs
    a = np.asarray(vl.act(st, obs, jax.random.key(2), True, 0))
    for i, n_i in enumerate(SPEC.action_dims):
        counts = np.bincount(a[:, i], minlength=5)
        assert counts[n_i:].sum() == 0
        assert scipy.stats.chisquare(counts[:n_i]).pvalue > 1e-3, counts
    other = np.asarray(vl.act(st, obs, jax.random.key(5), True, 0))
    assert np.mean(a == other) < 0.5             # the draws follow the key
    greedy = np.asarray(vl.act(st, obs, jax.random.key(3), False, 0))
    assert greedy[:, 0].max() < 3
    late = np.asarray(vl.act(st, obs, jax.random.key(4), True, 2**30))
    for i, n_i in enumerate(SPEC.action_dims):
        keep = np.mean(late[:, i] == greedy[:, i])
        assert abs(keep - (1 - 0.05 + 0.05 / n_i)) < 0.015, (i, keep)


def test_masked_argmax_ignores_padded_actions():
    v = np.asarray([[0.0, 1.0, 0.5, 9.0, 8.0], [0.0, 1.0, 0.5, 9.0, 8.0]])
    mask = np.asarray([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1]], np.float32)
    np.testing.assert_array_equal(losses.masked_argmax(v, mask), [1, 3])


# ----------------------------------------------------------------------------- updates


@pytest.mark.parametrize("name", ["iql", "vdn_opts", "qmix"])
def test_scalar_update_matches_numpy(name):
    """IQL (own standardised rewards), VDN (sum; with separate nets and the plain target max),
    QMIX (mixer): double-Q targets with the
    masked argmax from the online net and the value from the target net, (1 - d)
    bootstrapping, the team reward standardised with the statistics of r_tot (§11.5, §11.8)."""
    fn, st, batch, draws = compiled_update(name)
    _, m = fn(st, batch, draws)
    loss, tmean, qmean = ref.update_reference(st, batch, CONFIGS[name].METHOD)
    np.testing.assert_allclose([m["td_loss"], m["target_mean"], m["q_mean"]],
                               [loss, tmean, qmean], rtol=2e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["mmd_r1", "mmd_opts"])
def test_mmd_mix_update_matches_numpy(name):
    """MMD-MIX: per-particle mixer, R1's REM weights choose the target's greedy action;
    mmd_opts: R2's matrix recombines both particle sets, shared biases, wide bandwidths,
    1-layer hypernets on the padded state; MMD^2 as an explicit double sum (§7.2-7.5)."""
    fn, st, batch, draws = compiled_update(name)
    _, m = fn(st, batch, draws)
    loss, tmean, qmean = ref.update_reference(st, batch, "mmd_mix", draws.rem_weights,
                                              draws.rem_matrix)
    np.testing.assert_allclose([m["mmd_loss"], m["target_mean"], m["q_mean"]],
                               [loss, tmean, qmean], rtol=2e-4, atol=1e-5)
    x_mean_gap = float(m["mean_gap"])
    assert np.isfinite(x_mean_gap) and x_mean_gap >= 0


def test_double_q_actions_online_argmax_target_value():
    """a* = argmax over valid actions of the online values; the REM-weighted utilities (R1)
    pick a different action from the plain mean when the weights say so."""
    online = np.asarray([[[[1.0, 1.0], [2.0, 0.0], [0.0, 3.1], [9.0, 9.0]]]])  # [1,1,4,2]
    target = -online
    amask = np.asarray([[1, 1, 1, 0]], np.float32)
    assert int(losses.double_q_actions(online, target, amask, True)[0, 0]) == 2   # mean 1.55
    assert int(losses.double_q_actions(online, target, amask, False)[0, 0]) == 0  # target max
    w = np.asarray([0.9, 0.1])
    assert int(losses.double_q_actions(online, target, amask, True, w)[0, 0]) == 1
    np.testing.assert_allclose(losses.take_action(target, np.asarray([[2]])), [[[0.0, -3.1]]])


def test_rem_draws_are_convex():
    for k in jax.random.split(jax.random.key(0), 5):
        w, g = np.asarray(losses.rem_weights(k, 8)), np.asarray(losses.rem_matrix(k, 8))
        assert (w >= 0).all() and np.allclose(w.sum(-1), 1, atol=1e-6)
        assert (g >= 0).all() and np.allclose(g.sum(-1), 1, atol=1e-6)
    assert compiled_update("mmd_r1")[3].rem_weights.shape == (8,)
    assert compiled_update("mmd_r1")[3].rem_matrix is None
    assert compiled_update("mmd_opts")[3].rem_matrix.shape == (8, 8)
    assert vl.sample_draws(jax.random.key(1), QMIXConfig()) == vl.UpdateDraws()


def test_team_reward_statistics_of_r_tot():
    """§11.8: r_tot = sum_i r_i per transition, standardised with the whole-buffer statistics
    of r_tot as the trainer's buffer computes them (not the sum of the per-agent
    standardised rewards)."""
    rng = np.random.default_rng(0)
    r = np.stack([rng.normal(-1, 1, 40), rng.normal(-1, 1, 40) * 0.3 + 0.5], -1)

    @jax.jit
    def standardised(r):
        buf = replay.init(64, 2, 11)
        o = jnp.zeros((40, 2, 11))
        buf = replay.add(buf, o, jnp.zeros((40, 2), jnp.int32), r, o)
        batch = replay.sample(buf, jax.random.key(0), 40).replace(rewards=buf.rewards[:40])
        return (vl.learning_rewards(batch, VDNConfig())[0],
                vl.learning_rewards(batch, IQLConfig())[0],
                vl.learning_rewards(batch, IQLConfig(reward="team"))[0])

    rt, ri, rit = (np.asarray(x) for x in standardised(jnp.asarray(r, jnp.float32)))
    tot = r.sum(-1)
    np.testing.assert_allclose(rt[:, 0], (tot - tot.mean()) / tot.std(), rtol=1e-4, atol=1e-5)
    assert not np.allclose(rt[:, 0], ((r - r.mean(0)) / r.std(0)).sum(-1), atol=0.05)
    np.testing.assert_allclose(ri, (r - r.mean(0)) / r.std(0), rtol=1e-4, atol=1e-5)
    assert rt.shape == (40, 1) and rit.shape == (40, 2)        # IQL's team option: per agent
    np.testing.assert_array_equal(rit, np.repeat(rt, 2, axis=1))


# ----------------------------------------------------------------------------- mixers


def test_mixer_is_monotone():
    """dQ_tot^n / dq_i^n >= 0 by autodiff at random states, values and initialisations, for
    the per-particle mixer (P = 8; QMIX's is its P = 1 case), §11.4; and the mixer's output
    against NumPy for these weights (its other forms are checked through the update tests)."""
    mix = MonotonicMixer(embed=4, hypernet_hidden=8, per_particle_bias=True)
    rng = np.random.default_rng(3)
    q = jnp.asarray(rng.normal(size=(32, 3, 8)) * 3, jnp.float32)
    s = jnp.asarray(rng.normal(size=(32, 6)) * 3, jnp.float32)

    @jax.jit
    def run(key):
        params = mix.init(key, q, s)["params"]
        jac = jax.vmap(jax.jacobian(lambda qq, ss: mix.apply(
            {"params": params}, qq[None], ss[None])[0]))(q, s)          # [B, P, N, P]
        return params, mix.apply({"params": params}, q, s), jac

    for seed in range(3):
        params, got, jac = run(jax.random.key(seed))
        want = ref.mixer(ref.to_np(params), np.asarray(q, np.float64),
                         np.asarray(s, np.float64), 4, 2, True)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
        assert float(jnp.min(jac)) >= 0.0
        diag = jnp.einsum("bpnp->bnp", jac)
        assert float(jnp.mean(diag > 0)) > 0.5       # genuinely increasing, not flat
        cross = jac * (1.0 - jnp.eye(8))[None, :, None, :]
        assert float(jnp.max(jnp.abs(cross))) == 0.0  # Z_tot^n depends on particles n only


# ----------------------------------------------------------------------------- MMD


def test_mmd_matches_double_sum_and_its_properties():
    """§11.7 with N_p = 8: NumPy double sum; MMD^2(X, X) = 0; > 0 for a shifted set; a
    gradient step moves mean X toward mean Y (both bandwidth sets)."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 8))
    y = rng.normal(size=(5, 8)) + 1.5
    for name, bw in losses.BANDWIDTHS.items():
        f = jax.jit(lambda u, v, bw=bw: losses.mmd_squared(u, v, bw))
        got = np.asarray(f(x, y))
        want = [ref.mmd2_double_sum(x[i], y[i], ref.BANDWIDTHS[name]) for i in range(5)]
        np.testing.assert_allclose(got, want, rtol=1e-5)
        assert (got > 0.05).all()
        np.testing.assert_allclose(f(x, x), 0.0, atol=1e-5)
        gx = np.asarray(jax.jit(jax.grad(lambda u, v, bw=bw: jnp.sum(
            losses.mmd_squared(u, v, bw))))(x, y))
        step = x - 0.1 * gx
        assert (np.abs(step.mean(-1) - y.mean(-1)) < np.abs(x.mean(-1) - y.mean(-1))).all()
        assert (gx.sum(-1) < 0).all()


# ----------------------------------------------------------------------------- targets


def test_hard_and_soft_target_refresh_inside_jit():
    """Hard copy exactly at steps k * interval (a select on the learner's own step counter);
    soft: target <- tau target + (1 - tau) online."""
    fn, st, batch, draws = compiled_update("qmix")         # target_update_interval=3
    t0 = st.target_params
    for k in (1, 2, 3, 4):
        st, m = fn(st, batch, draws)
        same_as_old = all(np.array_equal(a, b) for a, b in zip(
            jax.tree.leaves(st.target_params), jax.tree.leaves(t0), strict=True))
        copied = all(np.array_equal(a, b) for a, b in zip(
            jax.tree.leaves(st.target_params), jax.tree.leaves(st.params), strict=True))
        assert (same_as_old, copied, float(m["target_refreshed"])) == (
            (False, True, 1.0) if k == 3 else (k < 3, False, 0.0)), k
    fn, soft, batch, draws = compiled_update("vdn_opts")  # soft, tau=0.9
    new, _ = fn(soft, batch, draws)
    for t, o, t_new in zip(jax.tree.leaves(soft.target_params), jax.tree.leaves(new.params),
                           jax.tree.leaves(new.target_params), strict=True):
        np.testing.assert_allclose(t_new, 0.9 * t + 0.1 * o, rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------- flops

# analytic / XLA lower bounds: XLA also counts the elementwise work (activations, Adam, the
# MMD kernel's exponentials), a visible share at these widths (measured 0.91-0.94 scalar,
# 0.80-0.82 MMD-MIX; 0.98-0.99 for the defaults at batch 1024 on Rover-Tower dims)
FLOPS_LOWER = {"iql": 0.85, "vdn_opts": 0.85, "qmix": 0.85, "mmd_r1": 0.7, "mmd_opts": 0.7}


@pytest.mark.parametrize("name", list(FLOPS_LOWER))
def test_update_flops_vs_xla(name):
    """Analytic matmul FLOPs against XLA's cost analysis of the same compiled update
    (hidden [32, 32], batch 64): lower <= analytic / XLA <= 1."""
    fn = compiled_update(name)[0]
    cost = fn.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    ratio = update_flops(CONFIGS[name], SPEC, B)["total"] / cost["flops"]
    assert FLOPS_LOWER[name] <= ratio <= 1.0, ratio
