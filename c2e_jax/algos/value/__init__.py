"""The value-based baselines IQL, VDN, QMIX and MMD-MIX (baselines spec §4-§7) as learners
of the shared protocol: `config` (one config class per method, profile H defaults),
`losses` (one function per equation), `learner` (the shared init / update_step / act and
`LEARNERS`), `flops` (analytic FLOPs of one update).

Registry entries (``algo=``): ``iql``, ``vdn``, ``qmix``, ``mmd_mix`` (feed-forward agents on
transitions, profile H), and ``iql_pymarl``, ``vdn_pymarl``, ``qmix_pymarl`` (pymarl's GRU
agent on whole episodes, spec §9.2); every choice the spec leaves open is a field of the
method's config (``algo.<field>=value``).
"""

from c2e_jax.algos.value.config import IQLConfig, MMDMIXConfig, QMIXConfig, ValueConfig, VDNConfig
from c2e_jax.algos.value.flops import update_flops
from c2e_jax.algos.value.learner import LEARNERS


def _algos() -> dict:
    from c2e_jax.algos import Algo

    helps = {
        "iql": "IQL: independent double-Q learners (shared net + agent ID), own rewards, "
               "epsilon-greedy",
        "vdn": "VDN: Q_tot = sum_i Q_i, team reward, epsilon-greedy",
        "qmix": "QMIX: monotonic hypernetwork mixer on the state, team reward",
        "mmd_mix": "MMD-MIX: particle utilities, per-particle mixer, MMD loss, REM (R1)",
    }
    out = {name: Algo(name, LEARNERS[name], {}, h) for name, h in helps.items()}
    for name in ("iql", "vdn", "qmix"):  # the same methods as pymarl runs them (spec §9.2)
        out[f"{name}_pymarl"] = Algo(
            f"{name}_pymarl", LEARNERS[name], PYMARL, f"{name.upper()} as pymarl runs it: GRU-64 "
            "agent with the last action, batches of 32 whole episodes, RMSprop 5e-4, hard "
            "target copy every 200 updates, a 5,000-episode buffer",
            train_overrides={"buffer_episodes": 5000})
    return out


# pymarl's agent and learner (src/config/default.yaml, algs/qmix.yaml): rnn_hidden_dim 64,
# obs_last_action, batch_size 32 episodes, RMSprop lr 5e-4 (alpha 0.99, eps 1e-5),
# target_update_interval 200, grad_norm_clip 10, double_q; epsilon 1 -> 0.05 over 50k
# steps and gamma 0.99 are already the defaults
PYMARL = {"agent": "rnn", "rnn_hidden": 64, "last_action": True, "batch_size": 32,
          "optimizer": "rmsprop", "lr": 5e-4, "target_update_interval": 200}


ALGOS = _algos()

__all__ = ["ALGOS", "LEARNERS", "IQLConfig", "MMDMIXConfig", "QMIXConfig", "VDNConfig",
           "ValueConfig", "update_flops"]
