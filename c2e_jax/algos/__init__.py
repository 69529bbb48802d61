"""The algorithm registry: ``algo=`` name -> (learner, preset overrides, help).

Each algorithm module (or package) under `c2e_jax.algos` defines a `Learner`
(`c2e_jax.algos.base`) and an ``ALGOS`` dict of `Algo` entries: named presets of that learner
(config-field overrides). This module merges them. The trainer, the CLI, `evaluate`, the
sweep and the benchmarks look algorithms up here and import none by name.

    from c2e_jax import algos
    entry = algos.get("maddpg")
    cfg = entry.config(batch_size=256)          # the learner's config class, preset applied
    state = entry.learner.init(key, cfg, spec)
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
from types import MappingProxyType

from c2e_jax.algos.base import Learner

# modules that define ALGOS entries, in the order `--help` lists them
MODULES = ("c2e", "maac", "value", "maddpg", "maddpg_mpt", "mad3pg")


@dataclasses.dataclass(frozen=True)
class Algo:
    """A named preset of a learner: ``config(**extra)`` = learner config with `overrides`
    and then `extra` applied. `train_overrides` are trainer fields (`TrainConfig`, e.g. the
    update schedule) the preset changes unless the command line sets them; `task_overrides`
    are learner fields it sets for one task (e.g. MAD3PG's support) unless the command line
    sets them."""

    name: str
    learner: Learner
    overrides: MappingProxyType
    help: str
    train_overrides: MappingProxyType
    task_overrides: MappingProxyType  # {task: {field: value}}: per-task learner presets

    def __init__(self, name: str, learner: Learner, overrides: dict | None = None,
                 help: str = "", train_overrides: dict | None = None,
                 task_overrides: dict | None = None):
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "learner", learner)
        object.__setattr__(self, "overrides", MappingProxyType(dict(overrides or {})))
        object.__setattr__(self, "help", help)
        object.__setattr__(self, "train_overrides",
                           MappingProxyType(dict(train_overrides or {})))
        object.__setattr__(self, "task_overrides", MappingProxyType(
            {t: MappingProxyType(dict(v)) for t, v in (task_overrides or {}).items()}))

    @property
    def config_cls(self) -> type:
        return self.learner.config_cls

    def config(self, **extra):
        return self.learner.make_config(**{**self.overrides, **extra})


_REGISTRY: dict[str, Algo] | None = None


def registry() -> dict[str, Algo]:
    """{name: Algo} of every algorithm (imported on first use)."""
    global _REGISTRY
    if _REGISTRY is None:
        reg: dict[str, Algo] = {}
        for mod in MODULES:
            for name, entry in importlib.import_module(f"c2e_jax.algos.{mod}").ALGOS.items():
                if name in reg:
                    raise RuntimeError(f"algorithm {name!r} registered twice")
                reg[name] = entry
        _REGISTRY = reg
    return _REGISTRY


def names() -> tuple[str, ...]:
    return tuple(registry())


def get(name: str) -> Algo:
    """The registry entry of ``name``; ValueError with the accepted names otherwise."""
    reg = registry()
    if name not in reg:
        close = difflib.get_close_matches(name, list(reg), n=1, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown algo {name!r}{hint}; accepted: {', '.join(reg)}")
    return reg[name]


def learners() -> tuple[Learner, ...]:
    """The distinct learners behind the registry (one per algorithm module)."""
    seen: dict[int, Learner] = {}
    for entry in registry().values():
        seen.setdefault(id(entry.learner), entry.learner)
    return tuple(seen.values())
