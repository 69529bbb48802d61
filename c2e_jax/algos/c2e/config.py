"""Static configuration of the C2E-MARL learner.

`C2EConfig` is a frozen dataclass: structural choices (sizes, ensemble size, target mode)
are compile-time constants, while the continuous hyperparameters in it only provide the
*defaults* of `c2e_jax.algos.c2e.learner.HParams`, the traced pytree that lives in the learner state
(so one compiled program can sweep e.g. the learning rate or the dropout with `jax.vmap`).

Defaults follow the paper's Table 1 (actor [128, 128], encoder [128], critic linear 128,
lr 1e-3 with Adam, K = 5, dropout 0.01, gamma 0.99, tau 0.995) and MAAC for the rest
(batch 1024, alpha = 1 / reward_scale = 0.01, 4 attention heads, weight decay 1e-3 on the
critic, gradient clips 10 N and 0.5, regularisers 1e-3). Choices the paper leaves open are
recorded in ``docs/decisions.md``; one of them is the weight of the InfoNCE loss (Eq. 9
gives none): 0.1, the best-measured reading (docs/results/reproduction.md sections 1d, 4).

Ablations (paper Section 5.5) are config values, see `C2EConfig.variant`:

- ``ensemble_size=1, num_candidates=1``: "w/o En";
- ``contrastive_weight=0``: "w/o CL" (the InfoNCE computation is skipped entirely);
- both: "w/o En&CL" (MAAC with dropout in the encoder; with ``dropout=0``,
  ``bootstrap_prob=1`` and ``entropy_in_discount=False`` it is MAAC's update, up to
  tau and the target-mode bookkeeping);
- ``target_mode="min"``: "w/ Maxmin"; ``target_mode="mean"``: "w/ Average".
"""

from __future__ import annotations

import dataclasses
import math

from c2e_jax.algos import base

TARGET_MODES = ("random_min", "min", "mean")
TARGET_POLICIES = ("target", "online")
BOOTSTRAP_MODES = ("mask", "resample")
CONTRASTIVE_KEYS = ("online", "momentum")


# Named paper variants (Section 5.5 ablations, Table 3 targets, and MAAC's own update) as
# overrides of the defaults; `C2EConfig.variant` and the trainer's `algo=` presets use these.
VARIANTS: dict[str, dict] = {
    "c2e": {},
    "wo_en": {"ensemble_size": 1, "num_candidates": 1},
    "wo_cl": {"contrastive_weight": 0.0},
    "wo_en_cl": {"ensemble_size": 1, "num_candidates": 1, "contrastive_weight": 0.0},
    "maxmin": {"target_mode": "min"},
    "average": {"target_mode": "mean"},
    "maac": {"ensemble_size": 1, "num_candidates": 1, "contrastive_weight": 0.0,
             "dropout": 0.0, "bootstrap_prob": 1.0, "bootstrap_masks": False,
             "entropy_in_discount": False},
    # readings of the paper (the update schedule of paper_literal is a trainer preset)
    "paper_literal": {"nested_updates": True, "target_policy": "target",
                      "contrastive_key": "momentum", "bootstrap_mode": "mask"},
    "paper_text": {"target_policy": "online", "bootstrap_mode": "resample", "dropout": 0.1},
    # the InfoNCE weight, explicitly: 1 is Eq. 9 simply added to the TD loss (the default
    # before 2026-12-14), 0.1 today's default (Eq. 9 gives none; reproduction.md 1d, 4)
    "cw1": {"contrastive_weight": 1.0},
    "cw01": {"contrastive_weight": 0.1},
    # single knobs of the "InfoNCE task too easy" question (reproduction.md sections 1d-1f)
    "do01": {"dropout": 0.1},
    "momentum_key": {"contrastive_key": "momentum"},
    # 4x MAAC's update rate (a trainer preset) with Table 3's mean target and a 256-sample
    # InfoNCE batch: the best reading at equal episodes on Co-Comm (reproduction.md 1t)
    "high_rate": {"target_mode": "mean", "contrastive_batch": 256},
    # InfoNCE over the first 256 samples of each batch: the CPU way to run C2E-MARL
    "fast": {"contrastive_batch": 256},
}




@dataclasses.dataclass(frozen=True)
class C2EConfig:
    """Static learner configuration (hashable; stored as a non-pytree field of the state).

    Structural fields (compile-time):
      actor_hidden: hidden units of every actor MLP (leaky ReLU).
      encoder_hidden: width H of the state / state-action encoders and of the attention
        embedding (MAAC's critic hidden dim); the Q head input is ``2 * encoder_hidden``.
      critic_hidden: width of the Q head's hidden linear layer.
      attention_heads: number of attention heads; must divide ``encoder_hidden``.
      ensemble_size: K critic members.
      num_candidates: |C_i|, members drawn per agent and update for the random min (Eq. 8).
      target_mode: "random_min" (C2E-MARL), "min" (w/ Maxmin) or "mean" (w/ Average).
      batch_size: replay batch size B the trainer samples (the learner accepts any B).
      contrastive_batch: if set, only the first ``contrastive_batch`` samples of the batch
        are used as anchors/positives/negatives of InfoNCE (saves the B^2 cost); a value of
        at least B means the whole batch (so a preset's 256 also fits a smaller batch).
      entropy_in_discount: True = paper Eq. 8 ``y = r + g (Q - a log pi)``;
        False = MAAC ``y = r + g Q - a log pi``.
      bootstrap_masks: False skips drawing masks (equivalent to bootstrap_prob=1).
    Readings of the paper where it can be read more than one way (docs/decisions.md):
      target_policy: "target" = a' ~ the target policy pi_bar (Algorithm 1 line 12, MAAC);
        "online" = a' ~ the current policy pi (Eq. 8 as written).
      bootstrap_mode: "mask" = Bernoulli(bootstrap_prob) masks m_kb on the shared batch
        (Algorithm 1 line 14); "resample" = each member's batch resampled with replacement
        (the text of Section 4.2), as multinomial counts over the shared batch.
      nested_updates: True = Algorithm 1 lines 13-18 read literally: the actor step and the
        target update sit inside the loop over the K members, so each update makes K actor
        steps and K Polyak steps (effective target rate 1 - tau^K).
      contrastive_key: "online" = both InfoNCE views from the online encoder (two dropout
        masks, SimCSE); "momentum" = the positive (key) view from a momentum copy psi_bar of
        the encoder (Algorithm 1 line 1, MoCo/CURL), updated with keep factor ``key_tau``.
      key_tau: keep factor of the momentum key encoder.
    Continuous defaults (copied into `HParams`, which is what the update uses):
      actor_lr, critic_lr, dropout, gamma, tau, alpha (= 1 / reward_scale),
      contrastive_weight, contrastive_temperature, bootstrap_prob.
    Fixed MAAC constants: critic_weight_decay, critic_clip_per_agent (clip = value * N),
      policy_clip, attention_reg, logit_reg, leaky_slope, norm_eps, norm_momentum,
      scale_shared_grads (1/N on the shared critic parameters).
    """

    # structure
    actor_hidden: tuple[int, ...] = base.field(
        (128, 128), "hidden units of every actor MLP (leaky ReLU; paper: [128,128])")
    encoder_hidden: int = base.field(
        128, "width H of the state and state-action encoders and of the attention embedding (the "
        "Q head sees 2 H)")
    critic_hidden: int = base.field(128, "width of the Q head's hidden layer (paper: 128)")
    attention_heads: int = base.field(
        4, "number of attention heads (must divide encoder_hidden; MAAC: 4)")
    ensemble_size: int = base.field(5, "K, critic members per agent (paper: 5; 1 = w/o En)")
    num_candidates: int = base.field(
        2, "|C|, target members drawn per agent and update for the random min of Eq. 8 (paper: 2)")
    target_mode: str = base.field(
        "random_min", "target over the K target critics: random_min (Eq. 8) | min (w/ Maxmin) | "
        "mean (w/ Average)")
    batch_size: int = base.field(1024, "replay batch size B the trainer samples (MAAC: 1024)")
    contrastive_batch: int | None = base.field(
        None, "InfoNCE over only the first this many samples of the batch (none, or a value "
        ">= the batch, = the whole batch; the cost is quadratic in it)")
    entropy_in_discount: bool = base.field(
        True, "true = Eq. 8, y = r + gamma (Q - alpha log pi); false = MAAC, y = r + gamma Q - "
        "alpha log pi")
    bootstrap_masks: bool = base.field(
        True, "false skips drawing the bootstrap masks (as bootstrap_prob=1)")
    # readings of the paper
    target_policy: str = base.field(
        "target", "a' of the target: 'target' = pi_bar (Algorithm 1, MAAC) | 'online' = pi (Eq. "
        "8)")
    bootstrap_mode: str = base.field(
        "mask", "'mask' = Bernoulli masks (Alg. 1 line 14) | 'resample' = each member's batch "
        "drawn with replacement (Section 4.2)")
    nested_updates: bool = base.field(
        False, "K actor steps and K Polyak steps per update (Alg. 1 lines 13-18 literally)")
    contrastive_key: str = base.field(
        "online", "InfoNCE positives from the 'online' encoder (2nd dropout mask) | a 'momentum' "
        "copy psi_bar (Alg. 1 line 1)")
    key_tau: float = base.field(
        0.995, "keep factor of the momentum key encoder (contrastive_key=momentum)")
    # continuous defaults of HParams
    actor_lr: float = base.field(1e-3, "Adam learning rate of the actors (paper: 1e-3)")
    critic_lr: float = base.field(
        1e-3, "Adam learning rate of the critics and encoders (paper: 1e-3)")
    dropout: float = base.field(
        0.01, "dropout probability d_p in the encoders (InfoNCE positives; paper 0.01)")
    gamma: float = base.field(0.99, "discount factor")
    tau: float = base.field(
        0.995, "target keep factor: target <- tau target + (1 - tau) online (paper: 0.995)")
    alpha: float = base.field(0.01, "entropy temperature = 1 / MAAC's reward_scale (0.01)")
    # Eq. 9 gives none; docs/decisions.md ("InfoNCE weight")
    contrastive_weight: float = base.field(
        0.1, "weight of the InfoNCE loss (0 = w/o CL: not compiled; the paper gives none, default "
        "0.1)")
    contrastive_temperature: float = base.field(1.0, "InfoNCE temperature of Eq. 9")
    bootstrap_prob: float = base.field(
        0.5, "Bernoulli probability of the per-member bootstrap masks")
    # MAAC constants
    critic_weight_decay: float = base.field(
        1e-3, "L2 weight decay inside the critic's Adam (MAAC: 1e-3)")
    critic_clip_per_agent: float = base.field(
        10.0, "critic gradient-norm clip = this x N (MAAC: 10 N)")
    policy_clip: float = base.field(0.5, "per-agent policy gradient-norm clip (MAAC: 0.5)")
    attention_reg: float = base.field(
        1e-3, "weight of the attention-logit regulariser (MAAC: 1e-3)")
    logit_reg: float = base.field(1e-3, "weight of the policy-logit regulariser (MAAC: 1e-3)")
    leaky_slope: float = base.field(0.01, "LeakyReLU negative slope")
    norm_eps: float = base.field(1e-5, "epsilon of the input normalisation")
    norm_momentum: float = base.field(
        0.1, "momentum of the rollout policies' running input statistics")
    scale_shared_grads: bool = base.field(True, "scale the shared critic gradients by 1/N (MAAC)")

    def __post_init__(self):
        where = "C2EConfig"
        base.check_hidden(self, "actor_hidden", where)
        base.check_positive_ints(self, ("encoder_hidden", "critic_hidden", "attention_heads",
                                        "ensemble_size", "num_candidates", "batch_size"), where)
        if self.encoder_hidden % self.attention_heads:
            raise ValueError(f"{where}.attention_heads ({self.attention_heads}) must divide "
                             f"encoder_hidden ({self.encoder_hidden})")
        base.check_choice(self, "target_mode", TARGET_MODES, where)
        if self.target_mode == "random_min" and self.num_candidates > self.ensemble_size:
            raise ValueError(
                f"{where}.num_candidates ({self.num_candidates}) must be <= ensemble_size "
                f"({self.ensemble_size}); for ensemble_size=1 set num_candidates=1 "
                "(or use C2EConfig.variant('wo_en'))")
        if self.contrastive_batch is not None and (
                not base.is_int(self.contrastive_batch) or self.contrastive_batch < 2):
            raise ValueError(f"{where}.contrastive_batch must be None or an int >= 2, "
                             f"got {self.contrastive_batch!r}")
        base.check_choice(self, "target_policy", TARGET_POLICIES, where)
        base.check_choice(self, "bootstrap_mode", BOOTSTRAP_MODES, where)
        base.check_choice(self, "contrastive_key", CONTRASTIVE_KEYS, where)
        base.check_bools(self, ("entropy_in_discount", "bootstrap_masks", "scale_shared_grads",
                                "nested_updates"), where)
        base.coerce_finite_floats(self, HPARAM_DEFAULT_FIELDS + tuple(CONSTANT_RULES), where)
        check_hparam_ranges({f: getattr(self, f) for f in HPARAM_DEFAULT_FIELDS}, where)
        base.check_ranges({f: getattr(self, f) for f in CONSTANT_RULES}, CONSTANT_RULES, where)

    @property
    def reward_scale(self) -> float:
        """MAAC's reward_scale = 1 / alpha."""
        return 1.0 / self.alpha if self.alpha > 0 else math.inf

    @property
    def use_contrastive(self) -> bool:
        """Whether the InfoNCE branch is compiled at all (static)."""
        return self.contrastive_weight > 0.0

    def replace(self, **changes) -> C2EConfig:
        return dataclasses.replace(self, **changes)

    @classmethod
    def variant(cls, name: str, **overrides) -> C2EConfig:
        """Config of a named paper variant, with extra field overrides.

        Names: "c2e" (default C2E-MARL), "wo_en" (K=1), "wo_cl" (no InfoNCE),
        "wo_en_cl" (both), "maxmin" (min over all K), "average" (mean over K),
        "maac" (K=1, no InfoNCE, no dropout, no bootstrap masks, MAAC target form).
        """
        if name not in VARIANTS:
            raise ValueError(f"C2EConfig.variant: unknown name {name!r}; use one of "
                             f"{tuple(VARIANTS)}")
        return cls(**{**VARIANTS[name], **overrides})


# Continuous fields of C2EConfig that seed HParams (same names).
HPARAM_DEFAULT_FIELDS = ("actor_lr", "critic_lr", "dropout", "gamma", "tau", "alpha",
                         "contrastive_weight", "contrastive_temperature", "bootstrap_prob")


HPARAM_RULES = {
    "actor_lr": (lambda v: v >= 0, ">= 0"),
    "critic_lr": (lambda v: v >= 0, ">= 0"),
    "dropout": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "gamma": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "tau": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "alpha": (lambda v: v >= 0, ">= 0"),
    "contrastive_weight": (lambda v: v >= 0, ">= 0"),
    "contrastive_temperature": (lambda v: v > 0, "> 0"),
    "bootstrap_prob": (lambda v: 0 < v <= 1, "in (0, 1]"),
}
# the fixed (non-swept) numeric fields and their ranges
CONSTANT_RULES = {
    "critic_weight_decay": (lambda v: v >= 0, ">= 0"),
    "attention_reg": (lambda v: v >= 0, ">= 0"),
    "logit_reg": (lambda v: v >= 0, ">= 0"),
    "leaky_slope": (lambda v: v >= 0, ">= 0"),
    "critic_clip_per_agent": (lambda v: v > 0, "> 0"),
    "policy_clip": (lambda v: v > 0, "> 0"),
    "norm_eps": (lambda v: v > 0, "> 0"),
    "key_tau": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "norm_momentum": (lambda v: 0 < v <= 1, "in (0, 1]"),
}


def check_hparam_ranges(values: dict, where: str) -> None:
    """Raise ValueError naming the field if a (concrete) hyperparameter is out of range."""
    base.check_ranges(values, HPARAM_RULES, where)


# `algo.lr=` / `sweep.lr=` set both learning rates
C2EConfig.ALIASES = {"lr": ("actor_lr", "critic_lr")}
