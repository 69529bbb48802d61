"""Command line of `python -m c2e_jax.train`: `key=value` overrides, presets, `--help`.

Every error is a `ConfigError` with a one-line message that names the key and what is
accepted; `main` functions print it and exit with status 2 *before* anything is compiled.

Keys:
  * trainer fields (`TrainConfig`): `env`, `algo`, `seeds`, `seed`, `episodes`, `out`,
    `resume`, `n_envs`, `buffer_capacity`, ... (see `--help`);
  * `algo.<field>=v`: any field of the learner config `c2e_jax.config.C2EConfig`
    (`algo.lr=v` sets both `actor_lr` and `critic_lr`);
  * `sweep.<field>=[v1,v2,...]`: a grid over a hyperparameter the learner can vmap
    (`c2e_jax.learner.SWEEPABLE_FIELDS`); several sweep keys give their Cartesian product.
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import json
import types
import typing
from typing import Any, Literal

from c2e_jax import presets


class ConfigError(ValueError):
    """A bad command-line key or value (one-line message)."""


def _f(default, help_: str, **kw):
    return dataclasses.field(default=default, metadata={"help": help_, **kw})


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Trainer-level configuration (the learner's own fields live in `algo_overrides`)."""

    env: str = _f("co_comm", "task: " + " | ".join(presets.task_names()))
    algo: str = _f("c2e", "algorithm preset: " + " | ".join(presets.algo_names()))
    seeds: int = _f(1, "number of independent seeds trained in parallel (vmapped)")
    seed: int = _f(0, "first seed; the seeds are seed, seed+1, ..., seed+seeds-1")
    episodes: int = _f(0, "training episodes per seed, counted as MAAC does (0 = task preset)")
    out: str = _f("", "run directory (default runs/<env>_<algo>)")
    resume: str = _f("", "continue the run in this directory from its latest checkpoint")
    resume_step: int = _f(-1, "with resume: the checkpoint (iteration) to use; -1 = latest")
    n_envs: int = _f(12, "parallel environments per seed (MAAC: 12)")
    episode_length: int = _f(0, "steps per episode (0 = task preset: 25 / 25 / 100)")
    buffer_capacity: int = _f(
        0, "replay capacity in joint transitions per seed (0 = task preset; capped at the "
        "number of transitions the run makes)")
    steps_per_update: int = _f(100, "transitions between update cycles (MAAC: 100)")
    num_updates: int = _f(4, "gradient updates per cycle (MAAC: 4)")
    chunk_episodes: int = _f(120, "episodes per compiled chunk between logs/checkpoints")
    ckpt_every: int = _f(10, "write a checkpoint every this many chunks (and at the end)")
    keep_checkpoints: int = _f(3, "how many of the latest checkpoints are kept")
    progress: bool = _f(True, "draw the progress bar on stderr")
    max_memory_fraction: float = _f(
        0.8, "refuse to start when the replay buffers need more than this fraction of RAM")
    algo_overrides: tuple = _f((), "internal: algo.<field> overrides", hidden=True)
    sweep: tuple = _f((), "internal: sweep.<field> grids", hidden=True)

    # ----------------------------------------------------------------- derived values
    @property
    def task(self) -> dict:
        return presets.TASKS[self.env]

    @property
    def out_dir(self) -> str:
        return self.out or f"runs/{self.env}_{self.algo}"

    @property
    def T(self) -> int:
        return self.episode_length or self.task["episode_length"]

    @property
    def total_episodes(self) -> int:
        return self.episodes or self.task["episodes"]

    @property
    def num_iterations(self) -> int:
        """Outer iterations (each plays n_envs episodes); MAAC's loop rounds up."""
        return -(-self.total_episodes // self.n_envs)

    @property
    def capacity(self) -> int:
        """Effective replay capacity: preset/requested, capped at the run's transitions."""
        cap = self.buffer_capacity or self.task["buffer_capacity"]
        return int(min(cap, self.num_iterations * self.T * self.n_envs))

    @property
    def sweep_points(self) -> list[dict]:
        """The grid of sweep points (list of {field: value}); [{}] without a sweep."""
        if not self.sweep:
            return [{}]
        names = [k for k, _ in self.sweep]
        points = []
        for vals in itertools.product(*[v for _, v in self.sweep]):
            point = {}
            for name, v in zip(names, vals, strict=True):
                for field in ALIASES.get(name, (name,)):  # sweep.lr moves both rates
                    point[field] = v
            points.append(point)
        return points

    @property
    def num_runs(self) -> int:
        return len(self.sweep_points) * self.seeds

    def learner_config(self):
        """The learner's `C2EConfig`: algo preset, then `algo.*` overrides."""
        from c2e_jax.config import C2EConfig

        kw = dict(presets.ALGOS[self.algo])
        kw.update(dict(self.algo_overrides))
        try:
            return C2EConfig(**kw)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"algo: {_one_line(e)}") from None

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["algo_overrides"] = dict(self.algo_overrides)
        d["sweep"] = {k: list(v) for k, v in self.sweep}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        d["algo_overrides"] = tuple(sorted(d.get("algo_overrides", {}).items()))
        d["algo_overrides"] = tuple((k, tuple(v) if isinstance(v, list) else v)
                                    for k, v in d["algo_overrides"])
        d["sweep"] = tuple((k, tuple(v)) for k, v in d.get("sweep", {}).items())
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


STRUCTURAL_HINT = (
    "structural fields (ensemble size, batch size, network sizes, ...) change array shapes "
    "and cannot be vmapped; run one process per value instead"
)


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


# ------------------------------------------------------------------------ value parsing
def _strip_optional(tp):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _describe(tp) -> str:
    tp = _strip_optional(tp)
    if typing.get_origin(tp) is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if typing.get_origin(tp) in (tuple, list):
        return "list like [128,128]"
    return getattr(tp, "__name__", str(tp))


def parse_value(key: str, raw: str, tp) -> Any:
    """Convert the string `raw` of `key` to the type `tp` or raise a one-line ConfigError."""
    tp = _strip_optional(tp)
    origin = typing.get_origin(tp)
    s = raw.strip()
    try:
        if tp is bool:
            low = s.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if tp is int:
            v = float(s) if any(c in s for c in ".eE") else int(s)
            if float(v) != int(v):
                raise ValueError
            return int(v)
        if tp is float:
            return float(s)
        if tp is str:
            return s
        if origin is Literal:
            allowed = typing.get_args(tp)
            for a in allowed:
                if str(a) == s:
                    return a
            raise ConfigError(f"{key}={raw!r}: expected one of {', '.join(map(str, allowed))}")
        if origin in (tuple, list):
            args = typing.get_args(tp)
            elem = args[0] if args else float
            items = [x for x in s.strip("[]()").split(",") if x.strip()]
            vals = [parse_value(key, x, elem) for x in items]
            return tuple(vals) if origin is tuple else vals
    except ConfigError:
        raise
    except ValueError:
        raise ConfigError(f"{key}={raw!r}: expected {_describe(tp)}") from None
    return s  # unknown annotation: keep the string, the config's own validation decides


def parse_list(key: str, raw: str, tp) -> tuple:
    s = raw.strip()
    if not (s.startswith("[") and s.endswith("]")):
        raise ConfigError(f"{key}={raw!r}: expected a list like [1e-3,5e-4]")
    items = [x for x in s[1:-1].split(",") if x.strip()]
    if not items:
        raise ConfigError(f"{key}={raw!r}: the list is empty")
    return tuple(parse_value(key, x, tp) for x in items)


# ------------------------------------------------------------------- learner introspection
def learner_fields() -> dict[str, tuple[Any, Any, str]]:
    """{name: (type, default, help)} of `C2EConfig`."""
    from c2e_jax.config import C2EConfig

    hints = typing.get_type_hints(C2EConfig)
    default = C2EConfig()
    doc = _doc_lines(C2EConfig.__doc__ or "")
    out = {}
    for f in dataclasses.fields(C2EConfig):
        help_ = f.metadata.get("help") or f.metadata.get("doc") or doc.get(f.name, "")
        help_ = help_ or LEARNER_HELP.get(f.name, "")
        out[f.name] = (hints.get(f.name, str), getattr(default, f.name), help_)
    return out


def _doc_lines(doc: str) -> dict[str, str]:
    """Parse `name: description` lines of a docstring (Google style attribute lists)."""
    res: dict[str, str] = {}
    for line in doc.splitlines():
        line = line.strip()
        if ":" in line:
            name, rest = line.split(":", 1)
            name = name.strip().split(" ")[0]
            if name.isidentifier() and rest.strip():
                res.setdefault(name, rest.strip())
    return res


def sweepable_fields() -> tuple[str, ...]:
    from c2e_jax.learner import SWEEPABLE_FIELDS

    return tuple(SWEEPABLE_FIELDS)


ALIASES = {"lr": ("actor_lr", "critic_lr")}

# one-line descriptions for learner fields whose docstring gives none (help text only)
LEARNER_HELP = {
    "actor_lr": "Adam learning rate of the actors (paper: 1e-3)",
    "critic_lr": "Adam learning rate of the critics and encoders (paper: 1e-3)",
    "dropout": "dropout probability d_p in the encoders (InfoNCE positives; paper 0.01)",
    "gamma": "discount factor",
    "tau": "target keep factor: target <- tau target + (1 - tau) online (paper: 0.995)",
    "alpha": "entropy temperature = 1 / MAAC's reward_scale (0.01)",
    "contrastive_weight": "weight of the InfoNCE loss (0 = w/o CL: not compiled)",
    "contrastive_temperature": "InfoNCE temperature of Eq. 9",
    "bootstrap_prob": "Bernoulli probability of the per-member bootstrap masks",
    "critic_weight_decay": "L2 weight decay inside the critic's Adam (MAAC: 1e-3)",
    "critic_clip_per_agent": "critic gradient-norm clip = this x N (MAAC: 10 N)",
    "policy_clip": "per-agent policy gradient-norm clip (MAAC: 0.5)",
    "attention_reg": "weight of the attention-logit regulariser (MAAC: 1e-3)",
    "logit_reg": "weight of the policy-logit regulariser (MAAC: 1e-3)",
    "leaky_slope": "LeakyReLU negative slope",
    "norm_eps": "epsilon of the input normalisation",
    "norm_momentum": "momentum of the rollout policies' running input statistics",
    "scale_shared_grads": "scale the shared critic gradients by 1/N (MAAC)",
}


# ------------------------------------------------------------------------------ parsing
def _suggest(key: str, options) -> str:
    close = difflib.get_close_matches(key, list(options), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _split(argv: list[str]) -> dict[str, str]:
    kv: dict[str, str] = {}
    for a in argv:
        if "=" not in a:
            raise ConfigError(f"argument {a!r}: expected key=value (see --help)")
        k, v = a.split("=", 1)
        k = k.strip().removeprefix("--")
        if not k:
            raise ConfigError(f"argument {a!r}: empty key")
        if k in kv:
            raise ConfigError(f"{k}: given twice")
        kv[k] = v
    return kv


TOP_FIELDS = {f.name: f for f in dataclasses.fields(TrainConfig) if not f.metadata.get("hidden")}
RESUME_OVERRIDABLE = ("episodes", "progress", "ckpt_every", "keep_checkpoints",
                      "max_memory_fraction", "resume_step")


def parse_args(argv: list[str], base: TrainConfig | None = None) -> TrainConfig:
    """Parse `key=value` arguments into a validated TrainConfig (no JAX work is done).

    With `base` (the config of a run being resumed) only `RESUME_OVERRIDABLE` keys may change.
    """
    kv = _split(argv)
    hints = typing.get_type_hints(TrainConfig)
    top: dict[str, Any] = {}
    algo_over: dict[str, Any] = {}
    sweep: dict[str, tuple] = {}
    lfields = None
    for k, raw in kv.items():
        if k.startswith("algo."):
            lfields = lfields or learner_fields()
            name = k[5:]
            targets = ALIASES.get(name, (name,))
            for t in targets:
                if t not in lfields:
                    raise ConfigError(
                        f"{k}: unknown learner field{_suggest(name, lfields)}; accepted: "
                        + ", ".join(sorted(lfields)))
                algo_over[t] = parse_value(k, raw, lfields[t][0])
        elif k.startswith("sweep."):
            lfields = lfields or learner_fields()
            name = k[6:]
            sw = sweepable_fields()
            for t in ALIASES.get(name, (name,)):
                if t not in sw:
                    if t in lfields:
                        raise ConfigError(f"{k}: {t!r} cannot be swept in one program: "
                                          f"{STRUCTURAL_HINT}; sweepable: {', '.join(sw)}")
                    raise ConfigError(f"{k}: unknown sweep field{_suggest(name, sw)}; "
                                      f"sweepable: {', '.join(sw)}")
            sweep[name] = parse_list(k, raw, lfields[ALIASES.get(name, (name,))[0]][0])
        elif k in TOP_FIELDS:
            top[k] = parse_value(k, raw, hints[k])
        else:
            opts = list(TOP_FIELDS) + ["algo.<field>", "sweep.<field>"]
            raise ConfigError(f"unknown key {k!r}{_suggest(k, TOP_FIELDS)}; accepted: "
                              + ", ".join(opts))
    if base is not None:
        bad = [k for k in kv if k not in RESUME_OVERRIDABLE and k != "resume"]
        if bad:
            raise ConfigError(f"{bad[0]}: cannot be changed when resuming; only "
                              + ", ".join(RESUME_OVERRIDABLE) + " can")
        cfg = dataclasses.replace(base, **{k: v for k, v in top.items() if k != "resume"})
    else:
        top["algo_overrides"] = tuple(sorted(algo_over.items()))
        top["sweep"] = tuple(sweep.items())
        cfg = TrainConfig(**top)
    validate(cfg)
    return cfg


def validate(cfg: TrainConfig) -> None:
    """Check every value that can be checked without compiling; raise ConfigError."""
    if cfg.env not in presets.TASKS:
        raise ConfigError(f"env={cfg.env!r}: unknown env{_suggest(cfg.env, presets.TASKS)}; "
                          f"accepted: {', '.join(presets.TASKS)}")
    if cfg.algo not in presets.ALGOS:
        raise ConfigError(f"algo={cfg.algo!r}: unknown algo{_suggest(cfg.algo, presets.ALGOS)};"
                          f" accepted: {', '.join(presets.ALGOS)}")
    positive = ("seeds", "n_envs", "steps_per_update", "num_updates", "chunk_episodes",
                "ckpt_every", "keep_checkpoints")
    for name in positive:
        if getattr(cfg, name) < 1:
            raise ConfigError(f"{name}={getattr(cfg, name)}: must be >= 1")
    for name in ("episodes", "episode_length", "buffer_capacity"):
        if getattr(cfg, name) < 0:
            raise ConfigError(f"{name}={getattr(cfg, name)}: must be >= 1 (or 0 for the preset)")
    if cfg.seed < 0:
        raise ConfigError(f"seed={cfg.seed}: must be >= 0")
    if not 0.0 < cfg.max_memory_fraction <= 1.0:
        raise ConfigError(f"max_memory_fraction={cfg.max_memory_fraction}: must be in (0, 1]")
    lcfg = cfg.learner_config()
    bs = int(getattr(lcfg, "batch_size", 1024))
    if cfg.capacity < bs:
        raise ConfigError(
            f"buffer_capacity: the effective capacity {cfg.capacity} (requested or capped at "
            f"the run's {cfg.num_iterations * cfg.T * cfg.n_envs} transitions) is below "
            f"algo.batch_size={bs}, so no update would ever run; raise episodes or capacity")
    for name, vals in cfg.sweep:
        for v in vals:
            try:
                dataclasses.replace(lcfg, **{f: v for f in ALIASES.get(name, (name,))})
            except (TypeError, ValueError) as e:
                raise ConfigError(f"sweep.{name}={v!r}: {_one_line(e)}") from None


# ------------------------------------------------------------------------------- help
def help_text() -> str:
    lines = ["usage: python -m c2e_jax.train [key=value ...]", "",
             "Trainer fields (key=value):"]
    default = TrainConfig()
    for name, f in TOP_FIELDS.items():
        lines.append(f"  {name:<30} = {getattr(default, name)!r:<14} {f.metadata['help']}")
    lines += ["", "Learner fields (algo.<field>=value; algo.lr sets actor_lr and critic_lr):"]
    try:
        for name, (tp, dflt, h) in learner_fields().items():
            lines.append(f"  {'algo.' + name:<30} = {dflt!r:<14} {h or _describe(tp)}")
        sw = ", ".join(sweepable_fields())
    except ImportError as e:  # learner not importable: still show the trainer help
        lines.append(f"  (learner config unavailable: {e})")
        sw = "?"
    lines += ["", f"Sweeps (sweep.<field>=[v1,v2,...], grid x seeds in one program): {sw}",
              f"  {STRUCTURAL_HINT}.", "", "Algorithms (algo=):"]
    for name in presets.ALGOS:
        lines.append(f"  {name:<14} {presets.ALGO_HELP[name]}  {json.dumps(presets.ALGOS[name])}")
    lines += ["", "Tasks (env=):"]
    for name, t in presets.TASKS.items():
        lines.append(f"  {name:<12} {json.dumps(t)}")
    return "\n".join(lines)
