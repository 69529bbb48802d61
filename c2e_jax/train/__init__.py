"""The trainer: `python -m c2e_jax.train key=value ...`.

Modules: `config` (task presets, `TrainConfig`), `cli` (parsing, `--help`), `trainer`
(`make_train`: the jitted rollout + replay + update program), `replay` (the buffer),
`checkpoint` (orbax), `outputs` (metrics.csv, summary.json, curves.png), `driver` (the
`train` loop between compiled chunks, `main`).
"""

from c2e_jax.train.config import ConfigError, TrainConfig
from c2e_jax.train.driver import load_run_config, main, resolve, train

__all__ = ["ConfigError", "TrainConfig", "load_run_config", "main", "resolve", "train"]
