"""The value-based baselines IQL, VDN, QMIX and MMD-MIX (baselines spec §4-§7) as learners
of the shared protocol: `config` (one config class per method, profile H defaults),
`losses` (one function per equation), `learner` (the shared init / update_step / act and
`LEARNERS`), `flops` (analytic FLOPs of one update).

Registry entries (``algo=``): ``iql``, ``vdn``, ``qmix``, ``mmd_mix``; every choice the spec
leaves open is a field of the method's config (``algo.<field>=value``).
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
    return {name: Algo(name, LEARNERS[name], {}, h) for name, h in helps.items()}


ALGOS = _algos()

__all__ = ["ALGOS", "LEARNERS", "IQLConfig", "MMDMIXConfig", "QMIXConfig", "VDNConfig",
           "ValueConfig", "update_flops"]
