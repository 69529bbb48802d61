"""Per-task and per-algorithm presets of the trainer.

Task presets follow the paper and MAAC (spec §5.1): episode lengths 25 / 25 / 100, 12
parallel envs, 4 updates of batch 1024 per 100 transitions. The replay capacity defaults to
MAAC's 1e6 joint transitions except on Co-TC, whose transitions are ~5.6 kB each (see
`docs/training.md` and `docs/decisions.md`).

Algorithm presets are overrides of the learner config (`c2e_jax.config.C2EConfig` field
names); `algo=c2e` is the learner's defaults.
"""

from __future__ import annotations

from c2e_jax.config import VARIANTS

TASKS: dict[str, dict] = {
    "co_comm": {"episode_length": 25, "episodes": 10_000, "buffer_capacity": 1_000_000},
    "rover_tower": {"episode_length": 25, "episodes": 50_000, "buffer_capacity": 1_000_000},
    "co_tc": {"episode_length": 100, "episodes": 50_000, "buffer_capacity": 250_000},
}

ALGOS: dict[str, dict] = {
    "c2e": VARIANTS["c2e"],
    "c2e_no_en": VARIANTS["wo_en"],
    "c2e_no_cl": VARIANTS["wo_cl"],
    "c2e_no_en_cl": VARIANTS["wo_en_cl"],
    "c2e_maxmin": VARIANTS["maxmin"],
    "c2e_average": VARIANTS["average"],
}

ALGO_HELP: dict[str, str] = {
    "c2e": "C2E-MARL: K critics, random-min target, contrastive loss (paper defaults)",
    "c2e_no_en": "C2E-MARL w/o En: one critic, contrastive loss kept",
    "c2e_no_cl": "C2E-MARL w/o CL: K critics, no contrastive loss",
    "c2e_no_en_cl": "C2E-MARL w/o En&CL: one critic, no contrastive loss (MAAC's work)",
    "c2e_maxmin": "C2E-MARL w/ Maxmin: min over all K target critics",
    "c2e_average": "C2E-MARL w/ Average: mean over all K target critics",
}


def task_names() -> tuple[str, ...]:
    return tuple(TASKS)


def algo_names() -> tuple[str, ...]:
    return tuple(ALGOS)
