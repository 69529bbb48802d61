"""Thin alias of `c2e_jax.algos.c2e.config` (`C2EConfig` and the named variants), kept for
code that imports ``c2e_jax.config``."""

from c2e_jax.algos.c2e.config import *  # noqa: F401,F403
from c2e_jax.algos.c2e.config import (  # noqa: F401
    HPARAM_DEFAULT_FIELDS,
    TARGET_MODES,
    VARIANTS,
    C2EConfig,
    check_hparam_ranges,
)
