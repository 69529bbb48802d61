"""c2e-jax: C2E-MARL (contrastive-enhanced ensemble critics) and its baselines in JAX.

    from c2e_jax import C2EConfig, update_step      # the C2E-MARL learner's pure functions
    from c2e_jax import algos                       # every algorithm: algos.get("qmix"), ...
"""

from c2e_jax.algos.c2e.config import C2EConfig
from c2e_jax.algos.c2e.learner import act, default_hparams, init, update_step
from c2e_jax.types import Batch, EnvSpec

__version__ = "0.2.0"

__all__ = ["Batch", "C2EConfig", "EnvSpec", "__version__", "act", "default_hparams", "init",
           "update_step"]
