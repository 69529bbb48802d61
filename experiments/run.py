"""The paper's experiments as resumable campaigns of `c2e_jax.train` runs.

    python -m experiments.run EXPERIMENT [budget=cpu] [tasks=[co_comm,...]] [algos=[c2e,...]]
        [seeds=5] [out=runs/campaign_cpu] [plan=true] [shards=true] [fig7.K=[1,3,5]]
        [fig7.lr=[...]] [fig7.dropout=[...]] [any other c2e_jax.train key=value, passed to
        every cell]

EXPERIMENT (see `EXPERIMENTS`): ``table2`` (every method of the paper's Table 2 that is
registered, incl. the three ablations, on the three tasks; also Fig. 3 and Fig. 4),
``table3`` (c2e vs c2e_maxmin vs c2e_average), ``fig6`` (c2e and its ablations), ``fig7``
(sensitivity to K, lr and dropout: lr and dropout each one vmapped sweep program, K one
program per value), ``fig5`` (trains/reuses the C2E cells, then writes the ensemble
diagnostics ``fig5.json`` next to each checkpoint). ``budget`` picks episodes, seeds and
sizes from `BUDGETS` (smoke | cpu | paper).

A *cell* is one run directory ``OUT/<task>/<name>`` of today's trainer (seeds vmapped,
exactly resumable). Experiments share cells (the C2E cell of a task serves table2, table3,
fig5, fig6 and fig7's K = 5), so several experiments into one ``out=`` train each cell once.
Re-running a command skips finished cells (summary.json present, not interrupted, same
config), resumes unfinished ones from their checkpoints and extends finished ones planned
with more episodes (`cell_status`); cells get ``ckpt_every=1``
unless the command says otherwise, so a kill loses at most the current chunk of one cell.
Ctrl-C finishes the current chunk, writes its checkpoint and stops the campaign (exit 130).
Every cell is validated (config, memory) before the first one trains. The progress line on
stderr shows cells done / total and an ETA from the finished cells' wall seconds per
(episode step x run). ``OUT/campaign.json`` records the experiments and their cells for
`experiments.report`. Exit codes: 0 done, 2 bad arguments, 3 a cell diverged, 130
interrupted.

``shards=true`` trains each new cell of several seeds as one-seed shards, one after the
other, in ``OUT/shards/<task>/<name>/s<S>`` (``seed=S seeds=1``, each resumable on its own),
and merges them into the cell with `experiments.merge` once the last one has finished: a
cell that runs longer than a session or a cluster job's time limit then loses at most one
chunk of one shard. A cell already started whole continues whole. The shards keep their
checkpoints, where `experiments.report` finds them for Fig. 5 and the GIF.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time

from c2e_jax import algos
from c2e_jax.train import outputs
from c2e_jax.train.config import TASKS, ConfigError, TrainConfig
from experiments import paper_values

# ------------------------------------------------------------------------------ budgets
# One place for every budget. `episodes` per task (counted as MAAC does, docs/metrics.md);
# `seeds` the default number of vmapped seeds; `train` extra c2e_jax.train keys; `learner`
# learner-config fields applied to every cell whose algorithm's config has that field
# (others are left at their defaults); `fig7` the default sensitivity grids.
BUDGETS: dict[str, dict] = {
    # seconds per cell, for tests: 10-step episodes, 4 envs, tiny networks and batch
    "smoke": {
        "episodes": {"co_comm": 16, "rover_tower": 16, "co_tc": 16},
        "seeds": 2,
        "train": {"episode_length": "10", "n_envs": "4", "chunk_episodes": "8",
                  "progress": "false"},
        "learner": {"actor_hidden": "[16,16]", "encoder_hidden": "16", "critic_hidden": "16",
                    "attention_heads": "2", "batch_size": "64", "hidden": "[16,16]",
                    "mixing_embed": "8", "hypernet_hidden": "16"},
        "fig7": {"K": (1, 2), "lr": (1e-3, 5e-4), "dropout": (0.01, 0.1)},
    },
    # a few hours per K = 5 cell on the 2-core CPU (docs/benchmarks.md: 5 seeds vmapped,
    # K5 = 1.53 / 7.74 / 30.8 s per episode on co_comm / rover_tower / co_tc; K1 about a
    # tenth): co_comm 3,000 ep ~ 1.3 h (the paper's C2E converges at ~3K), rover_tower
    # 3,000 ep ~ 6.5 h; K = 1 cells 5-10 min on co_comm, ~55 min measured on rover_tower
    # (docs/experiments.md). Co-TC: 1,000 episodes x 3 seeds, the least that says anything
    # (issue 39); its 500 x 5 of before left Co-TC's whole row at 12 h for half the
    # episodes. At 1,000 x 3 the row costs ~14 h by the cost model (c2e 5.2 h: the
    # full-batch InfoNCE, since c2e_fast's 256 negatives cost reward on Rover-Tower,
    # docs/results/cb256_rover_tower/). Well short of the paper (25K episodes).
    "cpu": {
        "episodes": {"co_comm": 3_000, "rover_tower": 3_000, "co_tc": 1_000},
        "seeds": {"co_comm": 5, "rover_tower": 5, "co_tc": 3},
        "train": {},
        "learner": {},
        "fig7": None,
    },
    # the paper's horizons: Table 2's #Ep goes to 22.5K; Fig. 3's x-axes end at about
    # 10K (Co-Comm) and 25K (Rover-Tower, Co-TC). Days to weeks on 2 CPU cores.
    "paper": {
        "episodes": {"co_comm": 10_000, "rover_tower": 25_000, "co_tc": 25_000},
        "seeds": 5,
        "train": {},
        "learner": {},
        "fig7": None,
    },
}

# ---------------------------------------------------------------------------- experiments
ALL_TASKS = ("rover_tower", "co_comm", "co_tc")
EXPERIMENTS: dict[str, dict] = {
    "table2": {"help": "Table 2 (+ Fig. 3 curves, Fig. 4 r_std bands): every method of the "
                       "paper that is registered, and the three ablations",
               "tasks": ALL_TASKS, "algos": paper_values.TABLE2_METHODS},
    "table3": {"help": "Table 3: C2E-MARL random-min target vs w/ Maxmin vs w/ Average",
               "tasks": ALL_TASKS, "algos": paper_values.TABLE3_METHODS},
    "fig6": {"help": "Fig. 6: C2E-MARL and its ablations (w/o En, w/o CL, w/o En&CL)",
             "tasks": ALL_TASKS, "algos": paper_values.ABLATIONS},
    "fig7": {"help": "Fig. 7: sensitivity to K (one program per value), lr and dropout "
                     "(one vmapped sweep program each)",
             "tasks": ("rover_tower", "co_comm"), "algos": ("c2e",),
             "grid": {"K": (1, 3, 5, 7), "lr": (1e-4, 5e-4, 1e-3, 5e-3),
                      "dropout": (0.01, 0.05, 0.1, 0.2)}},
    "fig5": {"help": "Fig. 5: ensemble diagnostics (member Q heat map, member correlation, "
                     "ensemble std over training) of trained C2E cells",
             "tasks": ALL_TASKS, "algos": ("c2e",)},
}

# keys the runner sets itself for every cell
RESERVED = ("env", "algo", "resume", "resume_step")
RUNNER_KEYS = ("budget", "tasks", "algos", "out", "plan", "quiet", "shards", "fig7.K",
               "fig7.lr", "fig7.dropout")


@dataclasses.dataclass(frozen=True)
class Cell:
    """One run directory of a campaign: ``OUT/<task>/<name>`` trained with ``argv``."""

    task: str
    name: str
    algo: str
    kind: str          # "algo" | "K" | "sweep"
    value: object      # K for kind "K", the swept field for kind "sweep", else None
    argv: tuple        # c2e_jax.train key=value arguments, out= included

    @property
    def key(self) -> str:
        return f"{self.task}/{self.name}"


@dataclasses.dataclass(frozen=True)
class Options:
    experiment: str
    budget: str
    tasks: tuple
    algos: tuple
    out: str
    plan_only: bool
    quiet: bool
    shards: bool       # train new multi-seed cells as one-seed shards, then merge them
    grid: dict
    train: dict        # c2e_jax.train keys from the command line (passed to every cell)
    skipped: tuple     # default algos of the experiment that are not registered


# ----------------------------------------------------------------------------- parsing
def _list(key: str, raw: str) -> list[str]:
    s = raw.strip()
    if not (s.startswith("[") and s.endswith("]")):
        raise ConfigError(f"{key}={raw!r}: expected a list like [a,b]")
    items = [x.strip() for x in s[1:-1].split(",") if x.strip()]
    if not items:
        raise ConfigError(f"{key}={raw!r}: the list is empty")
    return items


def _numbers(key: str, raw: str, tp) -> tuple:
    out = []
    for x in _list(key, raw):
        try:
            v = float(x)
        except ValueError:
            raise ConfigError(f"{key}={raw!r}: {x!r} is not a number") from None
        if tp is int:
            if v != int(v) or v < 1:
                raise ConfigError(f"{key}={raw!r}: {x!r} is not a positive int")
            v = int(v)
        out.append(v)
    return tuple(out)


def _bool(key: str, raw: str) -> bool:
    low = raw.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise ConfigError(f"{key}={raw!r}: expected true or false")


def parse(argv: list[str]) -> Options:
    """Command line -> Options (one-line ConfigError for anything bad; no JAX work)."""
    if not argv or "=" in argv[0]:
        raise ConfigError("EXPERIMENT: missing; accepted: " + ", ".join(EXPERIMENTS))
    exp = argv[0]
    if exp not in EXPERIMENTS:
        raise ConfigError(f"EXPERIMENT={exp!r}: unknown; accepted: " + ", ".join(EXPERIMENTS))
    kv: dict[str, str] = {}
    for a in argv[1:]:
        if "=" not in a:
            raise ConfigError(f"argument {a!r}: expected key=value")
        k, v = a.split("=", 1)
        if k in kv:
            raise ConfigError(f"{k}: given twice")
        kv[k] = v
    for k in kv:
        if k in RESERVED or k.startswith("sweep."):
            raise ConfigError(f"{k}: set by experiments.run for each cell; accepted runner "
                              f"keys: {', '.join(RUNNER_KEYS)} (use tasks=/algos=, and "
                              "c2e_jax.train directly for other sweeps)")
        if k.startswith("fig7.") and k not in RUNNER_KEYS:
            raise ConfigError(f"{k}: unknown; accepted: fig7.K, fig7.lr, fig7.dropout")
    budget = kv.pop("budget", "cpu")
    if budget not in BUDGETS:
        raise ConfigError(f"budget={budget!r}: unknown; accepted: " + ", ".join(BUDGETS))
    spec = EXPERIMENTS[exp]
    tasks = tuple(_list("tasks", kv.pop("tasks"))) if "tasks" in kv else spec["tasks"]
    for t in tasks:
        if t not in TASKS:
            raise ConfigError(f"tasks: unknown task {t!r}; accepted: {', '.join(TASKS)}")
    registered = algos.names()
    skipped: tuple = ()
    if "algos" in kv:
        chosen = tuple(_list("algos", kv.pop("algos")))
        for a in chosen:
            if a not in registered:
                raise ConfigError(f"algos: {a!r} is not registered; accepted: "
                                  + ", ".join(registered))
    else:
        chosen = tuple(a for a in spec["algos"] if a in registered)
        skipped = tuple(a for a in spec["algos"] if a not in registered)
    if not chosen:
        raise ConfigError(f"algos: none of {list(spec['algos'])} is registered; accepted: "
                          + ", ".join(registered))
    if exp == "fig7" and len(chosen) != 1:
        raise ConfigError(f"algos={list(chosen)}: fig7 studies one algorithm; give one")
    grid = {}
    if exp == "fig7":
        grid = dict(BUDGETS[budget]["fig7"] or spec["grid"])
        for name, tp in (("K", int), ("lr", float), ("dropout", float)):
            if f"fig7.{name}" in kv:
                grid[name] = _numbers(f"fig7.{name}", kv.pop(f"fig7.{name}"), tp)
    else:
        for name in ("K", "lr", "dropout"):
            if f"fig7.{name}" in kv:
                raise ConfigError(f"fig7.{name}: only for EXPERIMENT=fig7")
    out = kv.pop("out", "") or f"runs/campaign_{budget}"
    plan_only = _bool("plan", kv.pop("plan")) if "plan" in kv else False
    quiet = _bool("quiet", kv.pop("quiet")) if "quiet" in kv else False
    shards = _bool("shards", kv.pop("shards")) if "shards" in kv else False
    return Options(experiment=exp, budget=budget, tasks=tasks, algos=chosen, out=out,
                   plan_only=plan_only, quiet=quiet, shards=shards, grid=grid, train=kv,
                   skipped=skipped)


# ---------------------------------------------------------------------------- planning
def _learner_field_names(algo: str) -> set[str]:
    from c2e_jax.train.cli import learner_fields

    return set(learner_fields(algos.get(algo).config_cls))


def budget_seeds(b: dict, task: str) -> int:
    """A budget's seeds for one task: an int for all tasks, or a dict task -> int."""
    s = b["seeds"]
    return int(s[task]) if isinstance(s, dict) else int(s)


def base_keys(opts: Options, task: str, algo: str) -> dict[str, str]:
    """c2e_jax.train keys of a cell before its own structural keys: the budget, then the
    command line (which overrides the budget)."""
    b = BUDGETS[opts.budget]
    kv = {"seeds": str(budget_seeds(b, task)), "episodes": str(b["episodes"][task]),
          "ckpt_every": "1"}
    kv.update(b["train"])
    names = _learner_field_names(algo)
    kv.update({f"algo.{k}": v for k, v in b["learner"].items() if k in names})
    kv.update(opts.train)
    return kv


def _argv(kv: dict, **cell) -> tuple:
    full = {**kv, **cell}
    return tuple(f"{k}={v}" for k, v in full.items())


def _fmt_list(vals) -> str:
    return "[" + ",".join(repr(v) if isinstance(v, float) else str(v) for v in vals) + "]"


def plan(opts: Options) -> list[Cell]:
    """The cells of the experiment, in training order (task-major)."""
    cells = []
    for task in opts.tasks:
        if opts.experiment == "fig7":
            cells += _fig7_cells(opts, task)
            continue
        for algo in opts.algos:
            d = os.path.join(opts.out, task, algo)
            kv = base_keys(opts, task, algo)
            cells.append(Cell(task, algo, algo, "algo", None,
                              _argv(kv, env=task, algo=algo, out=d)))
    return cells


def _fig7_cells(opts: Options, task: str) -> list[Cell]:
    algo = opts.algos[0]
    default = algos.get(algo).config()
    fields = _learner_field_names(algo)
    for need in ("ensemble_size", "num_candidates"):
        if need not in fields:
            raise ConfigError(f"algos={algo}: fig7 needs a learner with algo.{need}")
    kv = base_keys(opts, task, algo)
    cells = []
    for k in opts.grid["K"]:
        if k == default.ensemble_size:  # the algorithm's own cell (shared with table2)
            d = os.path.join(opts.out, task, algo)
            cells.append(Cell(task, algo, algo, "K", k, _argv(kv, env=task, algo=algo, out=d)))
            continue
        name = f"{algo}_K{k}"
        d = os.path.join(opts.out, task, name)
        extra = {"algo.ensemble_size": str(k),
                 "algo.num_candidates": str(min(default.num_candidates, k))}
        cells.append(Cell(task, name, algo, "K", k,
                          _argv({**kv, **extra}, env=task, algo=algo, out=d)))
    for field in ("lr", "dropout"):
        name = f"{algo}_{field}_sweep"
        d = os.path.join(opts.out, task, name)
        cells.append(Cell(task, name, algo, "sweep", field,
                          _argv(kv, env=task, algo=algo, **{f"sweep.{field}":
                                                            _fmt_list(opts.grid[field])},
                                out=d)))
    return cells


def shard_cells(cell: Cell, out: str) -> list[Cell]:
    """The one-seed shards of a cell, ``out/shards/<task>/<name>/s<S>`` trained with the
    cell's argv but ``seed=S seeds=1`` (S over the cell's seeds); [] for a one-seed cell."""
    from c2e_jax.train.cli import parse_args

    cfg = parse_args(list(cell.argv))
    if cfg.seeds < 2:
        return []
    kv = dict(a.split("=", 1) for a in cell.argv)
    return [dataclasses.replace(
        cell, name=f"{cell.name}/s{s}",
        argv=_argv(kv, seed=str(s), seeds="1",
                   out=os.path.join(out, "shards", cell.task, cell.name, f"s{s}")))
        for s in range(cfg.seed, cfg.seed + cfg.seeds)]


# ---------------------------------------------------------------------------- status
def _has_checkpoint(d: str) -> bool:
    ck = os.path.join(d, "checkpoints")
    return os.path.isdir(ck) and any(n.isdigit() for n in os.listdir(ck))


def cell_status(cell: Cell) -> tuple[str, dict | None]:
    """(status, summary.json or None) of a cell:

    * "done": finished (summary.json, not interrupted) with this cell's config;
    * "extend": finished with this config but fewer episodes (resumed with the new count;
      the driver grows the replay buffer exactly, or refuses once it wrapped);
    * "resume": a checkpoint of this config exists;
    * "new": nothing to continue (no run, or killed before its first checkpoint).
    A finished or checkpointed run of another config (or of more episodes than planned) is
    a one-line ConfigError naming the cell and the differing fields."""
    from c2e_jax.train.cli import parse_args

    d = _cell_dir(cell)
    saved = outputs.read_json(os.path.join(d, "config.json"))
    if saved is None:
        return "new", None
    summ = outputs.read_json(os.path.join(d, "summary.json"))
    finished = summ is not None and not summ.get("interrupted", True)
    want_cfg = parse_args(list(cell.argv))
    want = want_cfg.program_dict()
    have = TrainConfig.from_dict(saved["train"]).program_dict()
    # the resolved learner too: a preset whose defaults changed since the cell ran
    for k, (then, now) in want_cfg.learner_drift(saved.get("learner") or {}).items():
        have[f"learner.{k}"], want[f"learner.{k}"] = then, now
    diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
    if finished and not diff:
        return "done", summ
    ckpt = _has_checkpoint(d)
    if not ckpt and not finished:
        return "new", None
    longer = diff == ["episodes"] and want["episodes"] > have["episodes"]
    if diff and not longer:
        detail = ", ".join(f"{k} {have.get(k)!r} there vs {want.get(k)!r} now" for k in diff)
        raise ConfigError(f"out={os.path.dirname(os.path.dirname(d))!r}: cell {cell.key} "
                          f"holds a run with another config ({detail}); use another out= or "
                          "remove that cell's directory")
    if not ckpt:
        raise ConfigError(f"cell {cell.key}: finished {summ.get('episodes_done')} episodes "
                          f"but has no checkpoint to extend to {want['episodes']}; use another "
                          "out= or remove that cell's directory")
    return ("extend" if finished else "resume"), summ


def resolve_cell(cell: Cell, status: str):
    """(TrainConfig, resume?) of a cell to train, through the driver's `resolve`."""
    from c2e_jax.train import resolve
    from c2e_jax.train.cli import RESUME_OVERRIDABLE, parse_args

    if status == "new":
        return resolve(list(cell.argv))
    keep = [a for a in cell.argv if a.split("=", 1)[0] in RESUME_OVERRIDABLE
            and not a.startswith("episodes=")]
    episodes = parse_args(list(cell.argv)).total_episodes
    return resolve([f"resume={_cell_dir(cell)}", f"episodes={episodes}", *keep])


def _cell_dir(cell: Cell) -> str:
    return next(a.split("=", 1)[1] for a in cell.argv if a.startswith("out="))


# ------------------------------------------------------------------------ progress, ETA
def _work(cfg: TrainConfig, episodes: float) -> float:
    """Work units of `episodes` episodes of a cell: episode steps x vmapped runs."""
    return episodes * cfg.T * cfg.num_runs


def eta_seconds(done: list[tuple[float, float]], remaining_work: float) -> float:
    """ETA from the finished cells' (wall seconds, work units): remaining x sum wall / sum
    work; nan before any cell finished."""
    work = sum(w for _, w in done)
    if work <= 0:
        return math.nan
    return remaining_work * sum(s for s, _ in done) / work


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "--:--:--"
    s = int(round(s))
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"


def progress_line(exp: str, n_done: int, n_total: int, eta: float, note: str) -> str:
    return (f"[campaign] {exp}: {n_done}/{n_total} cells done, ETA {_hms(eta)}"
            + (f" | {note}" if note else ""))


# --------------------------------------------------------------------------- manifest
def update_manifest(opts: Options, cells: list[Cell]) -> dict:
    """Merge this experiment's cells into OUT/campaign.json (read by experiments.report)."""
    path = os.path.join(opts.out, "campaign.json")
    man = outputs.read_json(path) or {"experiments": {}, "cells": {}}
    man["budget"] = opts.budget
    man["experiments"][opts.experiment] = {
        "tasks": list(opts.tasks), "algos": list(opts.algos), "cells": [c.key for c in cells],
        "grid": {k: list(v) for k, v in opts.grid.items()}, "budget": opts.budget,
        "train": dict(opts.train), "not_registered": list(opts.skipped)}
    for c in cells:
        entry = man["cells"].setdefault(c.key, {"experiments": []})
        entry.update({"task": c.task, "name": c.name, "algo": c.algo, "kind": c.kind,
                      "argv": list(c.argv)})
        if c.kind in ("K", "sweep"):
            entry.setdefault("roles", {})[f"fig7:{c.kind}"] = c.value
        if opts.experiment not in entry["experiments"]:
            entry["experiments"].append(opts.experiment)
    os.makedirs(opts.out, exist_ok=True)
    outputs.write_json(path, man)
    return man


# -------------------------------------------------------------------------------- run
def run_cell(cfg: TrainConfig, resume: bool, quiet: bool) -> dict:
    """Train (or resume) one cell; returns its summary."""
    from c2e_jax.train import train

    return train(cfg, resume=resume, quiet=quiet)


def _units(opts: Options, cells: list[Cell], status: dict) -> dict[str, list[Cell]]:
    """What trains each unfinished cell: {cell key: [the cell]} or, with shards=true and a
    new cell of several seeds, {cell key: its one-seed shards}. Adds the shards' statuses
    to ``status``."""
    from experiments import merge

    units = {}
    for c in cells:
        if status[c.key][0] == "done":
            continue
        shards = shard_cells(c, opts.out) if opts.shards and status[c.key][0] == "new" else []
        if shards:
            try:  # checked before anything trains: the merge must be able to write there
                merge.check_out(_cell_dir(c))
            except ConfigError as e:
                raise ConfigError(f"cell {c.key}: shards=true cannot merge into it: {e}; "
                                  "remove that directory or run without shards=true") from None
        for sc in shards:
            status[sc.key] = cell_status(sc)
        units[c.key] = shards or [c]
    return units


def _merge_shards(cell: Cell, shards: list[Cell], log) -> dict:
    """Merge a cell's finished shards into the cell's directory; returns its summary."""
    from experiments import merge

    summary = merge.merge([_cell_dir(sc) for sc in shards], _cell_dir(cell))
    log(f"[campaign] merged {len(shards)} shards into {_cell_dir(cell)} (their checkpoints "
        f"stay in {os.path.dirname(_cell_dir(shards[0]))})")
    return summary


def run(argv: list[str]) -> int:
    """Plan, validate and train the cells of one experiment; 0 done, 130 interrupted."""
    opts = parse(argv)
    log = lambda *a: print(*a, file=sys.stderr, flush=True)
    cells = plan(opts)
    if opts.skipped:
        log(f"[campaign] {opts.experiment}: not registered yet, skipped: "
            f"{', '.join(opts.skipped)}")
    status = {c.key: cell_status(c) for c in cells}
    units = _units(opts, cells, status)
    # validate every run to train (config, memory, checkpoint compatibility) before any
    todo = [(u, *resolve_cell(u, status[u.key][0])) for us in units.values() for u in us
            if status[u.key][0] != "done"]
    if opts.plan_only:
        from c2e_jax.train import cost

        total = 0.0
        todo_cfg = {u.key: cfg for u, cfg, _ in todo}
        for u in [u for c in cells for u in units.get(c.key, [c])]:
            est = None
            if u.key in todo_cfg:
                cfg = todo_cfg[u.key]
                est = cost.estimate_seconds(cfg)
                if est is not None and status[u.key][0] != "new":
                    done_ep = float((status[u.key][1] or {}).get("episodes_done") or 0)
                    est *= max(0.0, 1.0 - done_ep / max(cfg.num_iterations * cfg.n_envs, 1))
                total += est or 0.0
            cost_s = f"~{cost.human(est):>9}" if est is not None else " " * 10
            log(f"[plan] {u.key:<28} {status[u.key][0]:<6} {cost_s} " + " ".join(u.argv))
        log(f"[plan] {len(units)} of {len(cells)} cells to train"
            + (f" ({len(todo)} runs: one-seed shards)" if len(todo) != len(units) else "")
            + f", estimated ~{cost.human(total)} on {cost.REFERENCE}, one run at a time "
            "(c2e_jax/train/cost.py; rough)")
        return 0
    update_manifest(opts, cells)
    finished: list[tuple[float, float]] = []  # (wall seconds, work) of every finished run
    for c in cells:
        st, s = status[c.key]
        if st == "done":
            cfg = TrainConfig.from_dict(outputs.read_json(os.path.join(_cell_dir(c), "config.json"))
                                        ["train"])
            finished.append((float(s["wall_s"]), _work(cfg, s["episodes_done"])))

    def n_done() -> int:
        return sum(status[c.key][0] == "done" for c in cells)

    def remaining() -> float:
        tot = 0.0
        for u, cfg, _ in todo:
            if status[u.key][0] != "done":
                prev = status[u.key][1] or {}
                tot += _work(cfg, max(cfg.total_episodes - prev.get("episodes_done", 0), 0))
        return tot

    def merge_finished() -> None:
        """Merge every sharded cell whose shards have all finished."""
        for c in cells:
            us = units.get(c.key, [c])
            if status[c.key][0] == "done" or us == [c]:  # finished, or trained whole
                continue
            if all(status[u.key][0] == "done" for u in us):
                status[c.key] = ("done", _merge_shards(c, us, log))

    merge_finished()  # shards finished before (a merge killed before it wrote)
    for u, cfg, resume in todo:
        verb = {"new": "training", "resume": "resuming", "extend": "extending"}[
            status[u.key][0]]
        log(progress_line(opts.experiment, n_done(), len(cells),
                          eta_seconds(finished, remaining()), f"{verb} {u.key}"))
        summary = run_cell(cfg, resume, opts.quiet)
        if summary.get("interrupted"):
            log(f"[campaign] interrupted in {u.key} at episode {summary['episodes_done']}; "
                "checkpoint written; re-run the same command to continue")
            return 130
        prev = (status[u.key][1] or {}) if status[u.key][0] == "extend" else {}
        finished.append((float(summary["wall_s"]) - float(prev.get("wall_s", 0.0)),
                         _work(cfg, summary["episodes_done"] - prev.get("episodes_done", 0))))
        status[u.key] = ("done", summary)
        merge_finished()
    log(progress_line(opts.experiment, n_done(), len(cells), 0.0, "all cells done"))
    if opts.experiment == "fig5":
        from experiments import report

        for c in cells:
            res = report.fig5_for_cell(_cell_dir(c))
            log(f"[campaign] fig5 {c.key}: " + ("skipped (" + res["skipped"] + ")"
                                                if "skipped" in res else "fig5.json written"))
    log(f"[campaign] report: python -m experiments.report {opts.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from c2e_jax.train.checkpoint import CheckpointError
    from c2e_jax.train.driver import DivergedError

    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or any(a in ("-h", "--help", "help") for a in argv):
        print(__doc__)
        for name, e in EXPERIMENTS.items():
            print(f"  {name:<7} {e['help']}")
        print("\nbudgets (episodes per task, seeds):")
        for name, b in BUDGETS.items():
            print(f"  {name:<6} {json.dumps(b['episodes'])} seeds={json.dumps(b['seeds'])}")
        return 0
    t0 = time.time()
    try:
        rc = run(argv)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except DivergedError as e:  # the cell's last good checkpoint is kept
        print(f"error: {e}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("\n[campaign] interrupted between cells; re-run the same command to continue",
              file=sys.stderr)
        return 130
    print(f"[campaign] wall {time.time() - t0:.1f} s", file=sys.stderr)
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
