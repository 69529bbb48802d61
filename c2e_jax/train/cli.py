"""Command line of `python -m c2e_jax.train`: `key=value` overrides, presets, `--help`.

Every error is a `ConfigError` with a one-line message that names the key and what is
accepted; `main` functions print it and exit with status 2 *before* anything is compiled.

Keys:
  * trainer fields (`TrainConfig`): `env`, `algo`, `seeds`, `seed`, `episodes`, `out`,
    `resume`, `n_envs`, `buffer_capacity`, ... (see `--help`);
  * `algo.<field>=v`: any field of the chosen algorithm's config class (the registry entry
    of `algo=`, `c2e_jax.algos`); C2E's `algo.lr=v` sets both `actor_lr` and `critic_lr`;
  * `sweep.<field>=[v1,v2,...]`: a grid over a hyperparameter that algorithm can vmap
    (its `Learner.sweepable_fields`); several sweep keys give their Cartesian product.

When resuming (`resume=DIR`), the keys of `RESUME_OVERRIDABLE` may change; any other key is
accepted only when it repeats the run's saved value (so the original command with `resume=`
added works), and refused with a one-line error otherwise.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import os
import types
import typing
from typing import Any, Literal

from c2e_jax import algos
from c2e_jax.train.config import (
    JAXMARL_PREFIX,
    RESUME_OVERRIDABLE,
    TASKS,
    ConfigError,
    TrainConfig,
    _one_line,
    aliases,
)

__all__ = ["ConfigError", "RESUME_OVERRIDABLE", "TrainConfig", "help_text", "learner_fields",
           "parse_args", "parse_value", "validate"]

STRUCTURAL_HINT = (
    "structural fields (ensemble size, batch size, network sizes, ...) change array shapes "
    "and cannot be vmapped; run one process per value instead"
)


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
    """Convert the string `raw` of `key` to the type `tp` or raise a one-line ConfigError.
    An optional field (``X | None``) also takes ``none`` / ``null``."""
    if _strip_optional(tp) is not tp and raw.strip().lower() in ("none", "null"):
        return None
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
def learner_fields(config_cls) -> dict[str, tuple[Any, Any, str]]:
    """{name: (type, default, help)} of a learner config class (help from the fields'
    metadata, `c2e_jax.algos.base.field`)."""
    hints = typing.get_type_hints(config_cls)
    default = config_cls()
    return {f.name: (hints.get(f.name, str), getattr(default, f.name), f.metadata.get("help", ""))
            for f in dataclasses.fields(config_cls)}


# ------------------------------------------------------------------------------ parsing
def _suggest(key: str, options) -> str:
    close = difflib.get_close_matches(key, list(options), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def parse_fields(argv: list[str], fields: dict) -> dict:
    """{key: value} of a small tool's `key=value` arguments (`c2e_jax.evaluate`,
    `experiments.report`, `experiments.comm_code`): every key of ``fields`` ({key: (type,
    default, help)}) at its default unless given; an unknown key or a value of the wrong type
    is a ConfigError naming it and the accepted keys."""
    out = {k: v[1] for k, v in fields.items()}
    for a in argv:
        if "=" not in a:
            raise ConfigError(f"argument {a!r}: expected key=value")
        k, v = a.split("=", 1)
        if k not in fields:
            raise ConfigError(f"unknown key {k!r}{_suggest(k, fields)}; accepted: "
                              + ", ".join(fields))
        out[k] = parse_value(k, v, fields[k][0])
    return out


def wants_help(argv: list[str], usage: str, fields: dict) -> bool:
    """Print ``usage`` and one line per field (default, help) if ``argv`` asks for help."""
    if not any(a in ("-h", "--help", "help") for a in argv):
        return False
    print(f"usage: {usage}")
    for k, (_tp, d, h) in fields.items():
        print(f"  {k:<10} = {d!r:<8} {h}")
    return True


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


# names a Polyak *rate* might go by; the configs have one meaning of tau, the keep factor
RATE_NAMES = ("target_rate", "polyak_rate", "tau_rate", "soft_update_rate", "polyak",
              "target_update_rate", "rate")

TOP_FIELDS = {f.name: f for f in dataclasses.fields(TrainConfig) if not f.metadata.get("hidden")}


def _entry(name: str) -> algos.Algo:
    try:
        return algos.get(name)
    except ValueError as e:
        raise ConfigError(f"algo={name!r}: {_one_line(e)}") from None


def _parse_learner_keys(kv: dict, entry: algos.Algo):
    """(algo overrides {field: value}, sweep grids {name: values}) of the algo./sweep. keys."""
    cls = entry.config_cls
    lfields = learner_fields(cls)
    alias = aliases(cls)
    sw = entry.learner.sweepable_fields
    algo_over: dict[str, Any] = {}
    sweep: dict[str, tuple] = {}
    for k, raw in kv.items():
        if k.startswith(("algo.", "sweep.")) and k.split(".", 1)[1] in RATE_NAMES:
            raise ConfigError(f"{k}: the target update is set by {k.split('.')[0]}.tau, a "
                              "keep factor as in the paper (target <- tau target + (1 - tau) "
                              "online); a Polyak rate r is tau=1-r (the paper's 0.995 is rate "
                              "0.005, MAAC's rate 0.001 is tau=0.999)")
        if k.startswith("algo."):
            name = k[5:]
            for t in alias.get(name, (name,)):
                if t not in lfields:
                    raise ConfigError(
                        f"{k}: unknown field of algo={entry.name}{_suggest(name, lfields)}; "
                        "accepted: " + ", ".join(sorted(lfields)))
                algo_over[t] = parse_value(k, raw, lfields[t][0])
        elif k.startswith("sweep."):
            name = k[6:]
            targets = alias.get(name, (name,))
            for t in targets:
                if t not in sw:
                    if t in lfields:
                        raise ConfigError(f"{k}: {t!r} cannot be swept in one program: "
                                          f"{STRUCTURAL_HINT}; sweepable: {', '.join(sw)}")
                    raise ConfigError(f"{k}: unknown sweep field of algo={entry.name}"
                                      f"{_suggest(name, sw)}; sweepable: {', '.join(sw)}")
            sweep[name] = parse_list(k, raw, lfields[targets[0]][0])
    return algo_over, sweep


def _same(a, b) -> bool:
    """Equal as config values (ints vs floats and lists vs tuples compare equal)."""
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _check_resume_keys(kv: dict, top: dict, base: TrainConfig) -> None:
    """Keys that may not change on resume must repeat the saved value."""
    entry = _entry(base.algo)
    algo_over, sweep = _parse_learner_keys(
        {k: v for k, v in kv.items() if k.startswith(("algo.", "sweep."))}, entry)
    saved_l = base.learner_config()
    saved_sweep = dict(base.sweep)
    only = ", ".join(RESUME_OVERRIDABLE)
    for k in kv:
        if k in RESUME_OVERRIDABLE or k == "resume":
            continue
        if k.startswith("algo."):
            for t in aliases(entry.config_cls).get(k[5:], (k[5:],)):
                if not _same(algo_over[t], getattr(saved_l, t)):
                    raise ConfigError(f"{k}: cannot be changed when resuming (the run has "
                                      f"{getattr(saved_l, t)!r}); only {only} can")
        elif k.startswith("sweep."):
            if not _same(sweep[k[6:]], saved_sweep.get(k[6:])):
                raise ConfigError(f"{k}: cannot be changed when resuming (the run has "
                                  f"{list(saved_sweep.get(k[6:], ()))!r}); only {only} can")
        elif k == "out":
            if os.path.normpath(top[k]) != os.path.normpath(base.out_dir):
                raise ConfigError(f"out={top[k]!r}: the run resumed lives in "
                                  f"{base.out_dir!r}; drop out= or give that directory")
        elif not _same(top[k], getattr(base, k)):
            raise ConfigError(f"{k}: cannot be changed when resuming (the run has "
                              f"{getattr(base, k)!r}); only {only} can")


def parse_args(argv: list[str], base: TrainConfig | None = None) -> TrainConfig:
    """Parse `key=value` arguments into a validated TrainConfig (no JAX work is done).

    With `base` (the config of a run being resumed) only `RESUME_OVERRIDABLE` keys may change;
    other keys must repeat the saved values.
    """
    kv = _split(argv)
    hints = typing.get_type_hints(TrainConfig)
    top: dict[str, Any] = {}
    for k, raw in kv.items():
        if k.startswith(("algo.", "sweep.", "env.")):
            continue
        if k in TOP_FIELDS:
            top[k] = parse_value(k, raw, hints[k])
        else:
            opts = list(TOP_FIELDS) + ["algo.<field>", "sweep.<field>", "env.<key>"]
            raise ConfigError(f"unknown key {k!r}{_suggest(k, TOP_FIELDS)}; accepted: "
                              + ", ".join(opts))
    if base is not None:
        _check_resume_keys(kv, top, base)
        keep = {k: v for k, v in top.items() if k in RESUME_OVERRIDABLE}
        cfg = dataclasses.replace(base, **keep)
    else:
        entry = _entry(top.get("algo", TrainConfig.algo))
        for k, v in entry.train_overrides.items():  # the preset's schedule, unless given
            top.setdefault(k, v)
        algo_over, sweep = _parse_learner_keys(kv, entry)
        task = top.get("env", TrainConfig.env)
        for k, v in entry.task_overrides.get(task, {}).items():  # per-task preset values
            if k not in sweep:
                algo_over.setdefault(k, v)
        top["algo_overrides"] = tuple(sorted(algo_over.items()))
        top["sweep"] = tuple(sweep.items())
        top["env_args"] = tuple(sorted((k[len("env."):], v) for k, v in kv.items()
                                       if k.startswith("env.")))
        cfg = TrainConfig(**top)
    validate(cfg)
    return cfg


def validate(cfg: TrainConfig) -> None:
    """Check every value that can be checked without compiling; raise ConfigError."""
    if cfg.env.startswith(JAXMARL_PREFIX):
        from envs_jax import jaxmarl

        try:
            jaxmarl.check_name(cfg.env)
        except ValueError as e:
            raise ConfigError(f"env={cfg.env!r}: {e}") from None
    elif cfg.env not in TASKS:
        raise ConfigError(f"env={cfg.env!r}: unknown env{_suggest(cfg.env, TASKS)}; "
                          f"accepted: {', '.join(TASKS)}, jaxmarl:NAME")
    elif cfg.env_args:
        raise ConfigError(f"env.{cfg.env_args[0][0]}: env.* arguments are for jaxmarl:NAME envs; "
                          f"{cfg.env} takes episode_length= only")
    _entry(cfg.algo)
    positive = ("seeds", "n_envs", "steps_per_update", "num_updates", "chunk_episodes",
                "ckpt_every", "keep_checkpoints")
    for name in positive:
        if getattr(cfg, name) < 1:
            raise ConfigError(f"{name}={getattr(cfg, name)}: must be >= 1")
    for name in ("episodes", "episode_length", "buffer_capacity", "buffer_episodes"):
        if getattr(cfg, name) < 0:
            raise ConfigError(f"{name}={getattr(cfg, name)}: must be >= 1 (or 0 for the preset)")
    if cfg.seed < 0:
        raise ConfigError(f"seed={cfg.seed}: must be >= 0")
    if cfg.capacity == 0:  # episode replay keeps whole iterations only
        raise ConfigError(f"buffer_capacity: algo={cfg.algo} replays whole episodes and needs "
                          f"room for at least one iteration, n_envs x episode_length = "
                          f"{cfg.n_envs * cfg.T} transitions (buffer_episodes >= {cfg.n_envs})")
    if not 0.0 < cfg.max_memory_fraction <= 1.0:
        raise ConfigError(f"max_memory_fraction={cfg.max_memory_fraction}: must be in (0, 1]")
    if cfg.log not in ("csv", "tensorboard"):
        raise ConfigError(f"log={cfg.log!r}: expected csv or tensorboard")
    if cfg.log == "tensorboard":
        from c2e_jax.train.tblog import require_tensorboardx

        try:
            require_tensorboardx()
        except ImportError as e:
            raise ConfigError(str(e)) from None
    if cfg.devices != "all" and not (cfg.devices.isdigit() and int(cfg.devices) >= 1):
        raise ConfigError(f"devices={cfg.devices!r}: expected 'all' or a positive int")
    if cfg.coordinator and cfg.coordinator.rpartition(":")[2].isdigit() is False:
        raise ConfigError(f"coordinator={cfg.coordinator!r}: expected HOST:PORT")
    if cfg.num_processes < 0 or cfg.process_id < -1:
        raise ConfigError("num_processes must be >= 0 (0 = auto) and process_id >= -1 (-1 = auto)")
    lcfg = cfg.learner_config()  # a run too short for one batch is allowed (driver.run_notes)
    for name, vals in cfg.sweep:
        for v in vals:
            try:
                dataclasses.replace(lcfg, **{f: v for f in cfg.field_aliases.get(name, (name,))})
            except (TypeError, ValueError) as e:
                raise ConfigError(f"sweep.{name}={v!r}: {_one_line(e)}") from None


# ------------------------------------------------------------------------------- help
EXAMPLES = (
    ("env=co_comm episodes=120 out=runs/smoke", "a first run: about a minute on 2 cores"),
    ("env=co_comm episodes=3000 seeds=5 out=runs/cc", "the Table 2 budget on Co-Comm"),
    ("env=rover_tower algo=maddpg episodes=3000", "a baseline (any name below)"),
    ("env=co_comm algo.ensemble_size=3 algo.lr=5e-4", "change a learner field"),
    ("env=co_comm sweep.lr=[1e-3,5e-4] seeds=3", "a grid x seeds in one program"),
    ("resume=runs/cc", "continue a stopped run exactly"),
    ("resume=runs/cc episodes=6000", "extend a finished run"),
    ("--help algo=qmix", "only the fields of that algorithm's learner"),
)


def _wrap(text: str, indent: int, width: int = 100) -> list[str]:
    """``text`` wrapped at word boundaries into lines of ``width``, continuation lines
    indented by ``indent`` (nothing is cut)."""
    import textwrap

    return textwrap.wrap(text, width=width, initial_indent="",
                         subsequent_indent=" " * indent, break_on_hyphens=False) or [""]


def _field_line(name: str, default, text: str) -> list[str]:
    head = f"  {name:<28} = {default!r:<13} "
    return _wrap(head + text, indent=len(head))


def _families(learners: list) -> list[list]:
    """Learners grouped into families: a learner joins the first one whose head shares at
    least half of its fields (same name, default and help)."""
    fams: list[list] = []
    for lr in learners:
        mine = set(learner_fields(lr.config_cls).items())
        for fam in fams:
            head = set(learner_fields(fam[0].config_cls).items())
            if len(mine & head) * 2 >= len(mine):
                fam.append(lr)
                break
        else:
            fams.append([lr])
    return fams


def _learner_groups(only: algos.Learner | None):
    """[(title, [(field, default, help)], sweepable)]: the fields of each learner; within a
    family of learners the fields they all share are printed once, under all their names."""
    reg = algos.registry()
    learners = [only] if only is not None else list(algos.learners())
    users = {lr.name: [n for n, e in reg.items() if e.learner is lr] for lr in learners}

    def rows(items):
        return [(f, d, h or _describe(tp)) for f, (tp, d, h) in items]

    groups = []
    for fam in _families(learners):
        per = {lr.name: learner_fields(lr.config_cls) for lr in fam}
        sweeps = {lr.name: ", ".join(lr.sweepable_fields) for lr in fam}
        if len(fam) > 1:
            first = per[fam[0].name]
            shared = [f for f, v in first.items()
                      if all(f in per[o.name] and per[o.name][f][1:] == v[1:] for o in fam)]
            same_sweep = len(set(sweeps.values())) == 1
            groups.append((f"Fields shared by the {', '.join(o.name for o in fam)} learners "
                           f"(algo={', '.join(n for o in fam for n in users[o.name])})",
                           rows((f, first[f]) for f in shared),
                           sweeps[fam[0].name] if same_sweep else ""))
            for o in fam:
                for f in shared:
                    per[o.name].pop(f)
                if same_sweep:
                    sweeps[o.name] = ""
        for lr in fam:
            alias = aliases(lr.config_cls)
            note = "".join(f"; algo.{a} sets {' and '.join(ts)}" for a, ts in alias.items())
            own = rows(per[lr.name].items())
            if own or sweeps[lr.name]:
                word = "Other fields" if len(fam) > 1 else "Fields"
                groups.append((f"{word} of the {lr.name} learner (algo="
                               f"{', '.join(users[lr.name])}{note})", own, sweeps[lr.name]))
    return groups


def help_text(algo: str | None = None) -> str:
    """``--help`` (every learner) or ``--help algo=NAME`` (that algorithm's learner only):
    examples first, then the trainer's fields, the algorithms, the learner fields."""
    only = _entry(algo).learner if algo else None
    lines = ["usage: python -m c2e_jax.train [key=value ...]", "",
             *_wrap("Train one algorithm on one task, seeds (and sweep points) vmapped in "
                    "one compiled program. Each run writes config.json, metrics.csv, "
                    "summary.json, curves.png and checkpoints/ into out= (docs/training.md).",
                    indent=0), "", "Examples:"]
    for cmd, what in EXAMPLES:
        lines.append(f"  python -m c2e_jax.train {cmd:<48} # {what}")
    lines += ["", "Trainer fields (key=value):"]
    default = TrainConfig()
    for name, f in TOP_FIELDS.items():
        lines += _field_line(name, getattr(default, name), f.metadata["help"])
    reg = algos.registry()
    shown = {n: e for n, e in reg.items() if only is None or e.learner is only}
    lines += ["", "Algorithms (algo=NAME: a learner and its preset overrides):"]
    for name, entry in shown.items():
        over = dict(entry.overrides)
        extra = (f" Preset: {json.dumps(over)}." if over else "") + (
            f" Trainer: {json.dumps(dict(entry.train_overrides))}."
            if entry.train_overrides else "")
        head = f"  {name:<18} "
        lines += _wrap(f"{head}[{entry.learner.name}] {entry.help}.{extra}", indent=len(head))
    for title, rows, sweepable in _learner_groups(only):
        lines += [""] + _wrap(title + ":", indent=2)
        for f, d, h in rows:
            lines += _field_line("algo." + f, d, h)
        if sweepable:
            head = "  sweep.<field>=[v1,v2,...] (vmapped x seeds in one program): "
            lines += _wrap(head + sweepable, indent=4)
    lines += ["", *_wrap(f"Sweeps: {STRUCTURAL_HINT}.", indent=0), "", "Tasks (env=):"]
    for name, t in TASKS.items():
        lines.append(f"  {name:<12} episode_length {t['episode_length']}, preset episodes "
                     f"{t['episodes']:,}, replay capacity {t['buffer_capacity']:,}")
    if only is None:
        lines += ["", *_wrap("Exit status: 0 done, 2 bad arguments or checkpoint, 3 a run "
                             "went non-finite, 130 / 143 / 129 stopped by SIGINT / SIGTERM / "
                             "SIGHUP with a checkpoint (resume=OUT continues).", indent=0)]
    return "\n".join(lines)
