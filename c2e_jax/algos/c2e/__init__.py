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
        ("c2e", "c2e", "C2E-MARL: K critics, random-min target, contrastive loss at weight 0.1 "
         "(paper defaults; the weight is ours, see algo=c2e_cw1)"),
        ("c2e_no_en", "wo_en", "C2E-MARL w/o En: one critic, contrastive loss kept"),
        ("c2e_no_cl", "wo_cl", "C2E-MARL w/o CL: K critics, no contrastive loss"),
        ("c2e_no_en_cl", "wo_en_cl", "C2E-MARL w/o En&CL: one critic, no contrastive loss "
         "(the paper's ablation: keep factor tau 0.995, dropout and Eq. 8's target kept; see "
         "algo=maac)"),
        ("c2e_maxmin", "maxmin", "C2E-MARL w/ Maxmin: min over all K target critics"),
        ("c2e_average", "average", "C2E-MARL w/ Average: mean over all K target critics"),
    ]
    algos = {name: Algo(name, LEARNER, VARIANTS[v], help_) for name, v, help_ in entries}
    # coherent readings of the paper (docs/decisions.md, "Learner: readings of the paper")
    algos["c2e_maac_schedule"] = Algo(
        "c2e_maac_schedule", LEARNER, {},
        "C2E-MARL on MAAC's schedule (4 updates per 100 transitions); the same as algo=c2e")
    algos["c2e_paper_literal"] = Algo(
        "c2e_paper_literal", LEARNER, VARIANTS["paper_literal"],
        "C2E-MARL as Algorithm 1 is written: one update per environment step (lines 5-10), "
        "K actor and target steps per update (13-18), target policy in y (12), momentum "
        "key encoder psi_bar (1), Bernoulli masks (14)",
        train_overrides={"steps_per_update": 1, "num_updates": 1})
    algos["c2e_paper_text"] = Algo(
        "c2e_paper_text", LEARNER, VARIANTS["paper_text"],
        "C2E-MARL as the text reads: a' ~ pi in y (Eq. 8), each member's batch resampled "
        "with replacement (Section 4.2), dropout 0.1 (Section 5.6); MAAC's schedule")
    algos["c2e_high_rate"] = Algo(
        "c2e_high_rate", LEARNER, VARIANTS["high_rate"],
        "C2E-MARL at 4x MAAC's update rate (4 updates per 25 transitions) with the mean of "
        "the K target critics (Table 3's w/ Average) and InfoNCE over 256 samples",
        train_overrides={"steps_per_update": 25})
    # single knobs of the "InfoNCE task too easy" question (reproduction.md sections 1d-1f)
    knobs = [
        ("c2e_cw1", "cw1", "C2E-MARL with the InfoNCE loss at weight 1 (Eq. 9 simply added "
         "to the TD loss)"),
        ("c2e_cw01", "cw01", "C2E-MARL with the InfoNCE loss at weight 0.1 explicitly (the "
         "same as algo=c2e; older commands run unchanged)"),
        ("c2e_do01", "do01", "C2E-MARL with dropout 0.1 (Section 5.6) instead of Table 1's "
         "0.01, nothing else changed"),
        ("c2e_momentum_key", "momentum_key", "C2E-MARL with the InfoNCE positives from a "
         "momentum key encoder psi_bar (Algorithm 1 line 1, keep factor algo.key_tau), "
         "nothing else changed"),
    ]
    algos.update({name: Algo(name, LEARNER, VARIANTS[v], help_) for name, v, help_ in knobs})
    algos["c2e_fast"] = Algo(
        "c2e_fast", LEARNER, VARIANTS["fast"],
        "C2E-MARL with InfoNCE over the first 256 samples of each batch instead of all 1,024 "
        "(the in-batch negatives are quadratic in it): 2.3x faster per episode on a CPU; level "
        "with algo=c2e on Co-Comm over 5 seeds, behind it on Rover-Tower over 3 (+1.22 against "
        "+1.55), so a quick look, not a substitute for it")
    return algos


ALGOS = _algos()

__all__ = ["ALGOS", "LEARNER", "VARIANTS", "C2EConfig"]
