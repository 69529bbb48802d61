"""MAAC (Iqbal & Sha, 2019) as run by its own code (spec §5 and baselines §8): one attention
critic per agent, SAC actors, no ensemble, no contrastive loss, no dropout, no bootstrap
masks, the entropy term outside the discount and MAAC's own Polyak rate 0.001 (keep factor
tau = 0.999).

It is the C2E learner with those settings, so it shares every line of the update. It
differs from ``algo=c2e_no_en_cl`` (the paper's "w/o En&CL" ablation), which keeps the
paper's tau = 0.995, the encoder dropout and Eq. 8's entropy-inside-gamma target.
"""

from __future__ import annotations

from c2e_jax.algos import Algo
from c2e_jax.algos.c2e import LEARNER, VARIANTS

OVERRIDES = {**VARIANTS["maac"], "tau": 0.999}

ALGOS = {
    "maac": Algo("maac", LEARNER, OVERRIDES,
                 "MAAC's own update: one attention critic, keep factor tau 0.999 (MAAC's rate "
                 "0.001), no "
                 "dropout, entropy outside gamma (differs from c2e_no_en_cl in exactly these)"),
}
