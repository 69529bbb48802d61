"""Thin alias of `c2e_jax.algos.c2e.learner` (the C2E-MARL learner), kept for code that
imports ``c2e_jax.learner``; new code should import from `c2e_jax.algos.c2e`."""

from c2e_jax.algos.c2e.learner import *  # noqa: F401,F403
from c2e_jax.algos.c2e.learner import (  # noqa: F401  (names used by older callers)
    LEARNER,
    SHARED_CRITIC_PARAMS,
    SWEEPABLE_FIELDS,
    HParams,
    LearnerState,
    UpdateDraws,
    act,
    contrastive_term,
    critic_objective,
    default_hparams,
    init,
    make_actor,
    make_critic_member,
    sample_draws,
    update_step,
    update_with_draws,
)
