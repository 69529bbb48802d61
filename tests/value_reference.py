"""NumPy (float64) references of the value-based learners' equations, written independently
of `c2e_jax.algos.value` from the spec's formulas (baselines §4-§7): the agent MLP, the
monotonic mixer, the Gaussian-mixture MMD as an explicit double sum, and the loss of one
update given its draws."""

from __future__ import annotations

import numpy as np

# the spec's kernel bandwidth sets (§7.4)
BANDWIDTHS = {"default": list(range(1, 11)), "wide": list(range(1, 11)) + [100, 1000]}


def to_np(tree):
    """Nested dict of arrays -> the same of float64 numpy arrays."""
    if isinstance(tree, dict):
        return {k: to_np(v) for k, v in tree.items()}
    return np.asarray(tree, np.float64)


def relu(x):
    return np.maximum(x, 0.0)


def elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


def qnet(params, obs, action_dims, particles, share_params=True):
    """obs [N, B, D] -> values [N, B, A, P] (A = max action count)."""
    n, b, _ = obs.shape
    a = max(action_dims)
    layers = sorted(k for k in params if k.startswith("dense_")) + ["out"]
    if share_params:
        h = np.concatenate([obs, np.broadcast_to(np.eye(n)[:, None, :], (n, b, n))], -1)
        for i, name in enumerate(layers):
            h = h @ params[name]["kernel"] + params[name]["bias"]
            h = relu(h) if i < len(layers) - 1 else h
    else:
        h = obs
        for i, name in enumerate(layers):
            h = np.einsum("nbf,nfh->nbh", h, params[name]["kernel"]) + params[name]["bias"][:, None]
            h = relu(h) if i < len(layers) - 1 else h
    return h.reshape(n, b, a, particles)


def linear(p, x):
    return x @ p["kernel"] + p["bias"]


def mixer(params, q, s, embed, layers=2, per_particle_bias=False):
    """QMIX / MMD-MIX mixer, q [B, N, P], s [B, S] -> [B, P], spec §6.1 / §7.2."""
    b, n, p = q.shape

    def hyper(name, x):
        if layers == 1:
            return linear(params[f"{name}_0"], x)
        return linear(params[f"{name}_1"], relu(linear(params[f"{name}_0"], x)))

    w1 = np.abs(hyper("hyper_w1", s)).reshape(b, n, embed)
    w2 = np.abs(hyper("hyper_w2", s))
    nb = p if per_particle_bias else 1
    b1 = linear(params["hyper_b1"], s).reshape(b, nb, embed)
    b2 = linear(params["value_1"], relu(linear(params["value_0"], s)))
    out = np.zeros((b, p))
    for k in range(p):
        h = elu(np.einsum("bn,bne->be", q[:, :, k], w1) + b1[:, k if nb > 1 else 0])
        out[:, k] = np.sum(h * w2, -1) + b2[:, k if nb > 1 else 0]
    return out


def mmd2_double_sum(x, y, bandwidths):
    """MMD^2 of two particle sets [P], [Q] by explicit loops (biased V-statistic)."""
    def k(u, v):
        return sum(np.exp(-(u - v) ** 2 / h) for h in bandwidths)

    p, q = len(x), len(y)
    kxx = sum(k(x[i], x[j]) for i in range(p) for j in range(p)) / p**2
    kyy = sum(k(y[i], y[j]) for i in range(q) for j in range(q)) / q**2
    kxy = sum(k(x[i], y[j]) for i in range(p) for j in range(q)) / (p * q)
    return max(kxx + kyy - 2 * kxy, 0.0)


def masked_argmax(values, valid):
    """values [..., A], valid [..., A] bool -> argmax over valid entries."""
    return np.argmax(np.where(valid, values, -np.inf), axis=-1)


def update_reference(state, batch, method, rem_weights=None, rem_matrix=None):
    """(loss, target_mean, q_mean) of one update, as spec §4.2 / §5 / §6.2 / §7.3-7.5 define
    it. ``state``: a value LearnerState; ``batch``: a Batch (numpy-convertible)."""
    cfg, spec = state.cfg, state.spec
    gamma = float(state.hparams.gamma)
    p_on, p_tg = to_np(state.params), to_np(state.target_params)
    obs, nobs = (np.swapaxes(np.asarray(x, np.float64), 0, 1) for x in (batch.obs, batch.next_obs))
    acts = np.asarray(batch.actions).T                                   # [N, B]
    rew = np.asarray(batch.rewards, np.float64)
    done = np.asarray(batch.dones, np.float64)
    n, b = acts.shape
    a_dims = spec.action_dims
    valid = np.arange(max(a_dims))[None, :] < np.asarray(a_dims)[:, None]   # [N, A]
    P = cfg.particles

    def net(params, x):
        return qnet(params["agent"], x, a_dims, P, cfg.share_params)

    z_on_next, z_tg_next = net(p_on, nobs), net(p_tg, nobs)
    sel = z_on_next if cfg.double_q else z_tg_next
    util = sel.mean(-1) if rem_weights is None else sel @ np.asarray(rem_weights, np.float64)
    a_star = masked_argmax(util, valid[:, None, :])                       # [N, B]
    ii, bb = np.meshgrid(np.arange(n), np.arange(b), indexing="ij")
    q_star = np.swapaxes(z_tg_next[ii, bb, a_star], 0, 1)                # [B, N, P]
    q = np.swapaxes(net(p_on, obs)[ii, bb, acts], 0, 1)                  # [B, N, P]

    def state_of(o):
        return np.concatenate([o[i, :, :d] for i, d in enumerate(spec.obs_dims)], -1) \
            if not getattr(cfg, "state_padded", False) else np.swapaxes(o, 0, 1).reshape(b, -1)

    if method == "iql" and cfg.reward == "individual":
        mean, std = np.asarray(batch.reward_mean), np.asarray(batch.reward_std)
        r = (rew - mean) / np.where(std > 0, std, 1)
        v, v_next, d = q[..., 0], q_star[..., 0], done                   # [B, N]
    else:
        r_tot = rew.sum(-1)
        tm, ts = float(batch.team_reward_mean), float(batch.team_reward_std)
        r = ((r_tot - tm) / (ts if ts > 0 else 1.0))[:, None]
        d = done.max(-1, keepdims=True)
        if method == "iql":
            r, d = np.repeat(r, n, 1), np.repeat(d, n, 1)
            v, v_next = q[..., 0], q_star[..., 0]
        elif method == "vdn":
            v, v_next = q[..., 0].sum(-1, keepdims=True), q_star[..., 0].sum(-1, keepdims=True)
        else:
            kw = {"embed": cfg.mixing_embed, "layers": cfg.hypernet_layers,
                  "per_particle_bias": cfg.per_particle_bias}
            x = mixer(p_on["mixer"], q, state_of(obs), **kw)               # [B, P]
            y = mixer(p_tg["mixer"], q_star, state_of(nobs), **kw)
            y = r + gamma * (1 - d) * y
            if method == "qmix":
                return np.mean((x - y) ** 2), y.mean(), x.mean()
            g = np.eye(P) if rem_matrix is None else np.asarray(rem_matrix, np.float64)
            bw = BANDWIDTHS[cfg.mmd_bandwidths]
            loss = np.mean([mmd2_double_sum(g @ x[i], g @ y[i], bw) for i in range(b)])
            return loss, y.mean(), x.mean()
    y = r + gamma * (1 - d) * v_next
    return np.mean((v - y) ** 2), y.mean(), v.mean()
