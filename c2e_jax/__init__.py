"""c2e-jax: C2E-MARL (contrastive-enhanced ensemble critics) in JAX."""

from c2e_jax.config import C2EConfig
from c2e_jax.types import Batch, EnvSpec

__version__ = "0.1.0"

__all__ = ["Batch", "C2EConfig", "EnvSpec", "__version__"]
