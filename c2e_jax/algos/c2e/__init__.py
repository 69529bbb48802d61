"""C2E-MARL: K MAAC attention critics per agent with random-min targets (Eq. 8), bootstrap
masks, InfoNCE on the joint-information encoders (Eq. 9) and SAC actors on the ensemble
mean (Eq. 6). `config` (C2EConfig and the named variants), `losses` (one function per
equation), `learner` (init / update_step / act and the protocol object `LEARNER`).

Registry entries (``algo=``): the paper's method, its Section 5.5 ablations and its Table 3
target variants, each a preset of the same learner."""

from c2e_jax.algos.c2e.config import VARIANTS, C2EConfig
from c2e_jax.algos.c2e.learner import LEARNER


def _algos() -> dict:
    from c2e_jax.algos import Algo

    entries = [
        ("c2e", "c2e", "C2E-MARL: K critics, random-min target, contrastive loss (paper "
         "defaults)"),
        ("c2e_no_en", "wo_en", "C2E-MARL w/o En: one critic, contrastive loss kept"),
        ("c2e_no_cl", "wo_cl", "C2E-MARL w/o CL: K critics, no contrastive loss"),
        ("c2e_no_en_cl", "wo_en_cl", "C2E-MARL w/o En&CL: one critic, no contrastive loss "
         "(the paper's ablation: tau 0.995, dropout and Eq. 8's target kept; see algo=maac)"),
        ("c2e_maxmin", "maxmin", "C2E-MARL w/ Maxmin: min over all K target critics"),
        ("c2e_average", "average", "C2E-MARL w/ Average: mean over all K target critics"),
    ]
    return {name: Algo(name, LEARNER, VARIANTS[v], help_) for name, v, help_ in entries}


ALGOS = _algos()

__all__ = ["ALGOS", "LEARNER", "VARIANTS", "C2EConfig"]
