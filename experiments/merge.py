"""Merge finished runs of disjoint seeds into one run directory (seed shards).

    python -m experiments.merge runs=[DIR_A,DIR_B,...] out=DIR

A run of ``seeds=5`` vmaps seeds 0..4 in one program. The same cell can be trained as
shards, e.g. ``seed=0 seeds=3`` and ``seed=3 seeds=2``, on two machines, in two cluster
jobs, or in two sessions of a machine that does not keep its files; each seed's key is
``PRNGKey(seed)`` whatever the shard, so a shard's seeds follow the same computation as in
the whole program (equal to float32 rounding of the vmapped reductions, docs/training.md).
This tool checks that the shards are one experiment and writes what the driver would
have written for the whole cell: ``config.json`` (``seed`` the lowest, ``seeds`` the count,
plus ``merged_from``), ``metrics.csv`` (every shard's rows, ordered as one run's),
``summary.json`` (recomputed, ``wall_s`` the shards' sum) and ``curves.png``. The result
has no checkpoint: resume or extend a shard, then merge again.

The shards must be finished (not interrupted, all planned episodes), of one task and
algorithm, and have the same train config (all but ``seed``, ``seeds``, ``out``,
``resume`` and the keys a resume may change, ``episodes`` excepted), learner config and
env; their seed ranges must not overlap and together must be one range. A sweep with a
single point is the learner config with that value (the sweep leaf overrides it) and is
folded into it before the comparison, unless the fold turns a zero into a non-zero value
or back, the one static switch of the registry's learners (``contrastive_weight=0`` is
"w/o CL" and not compiled). Exit codes: 0 written, 2 bad arguments or shards that are not
one experiment.
"""

from __future__ import annotations

import csv
import os
import sys

from c2e_jax.train import outputs
from c2e_jax.train.config import ConfigError, TrainConfig

MERGED_FILES = ("config.json", "summary.json", "metrics.csv", "curves.png")


def read_shard(run_dir: str) -> dict:
    """{"dir", "config", "summary", "rows"} of a finished run directory (ConfigError
    naming the directory and the problem otherwise)."""
    where = f"runs: {run_dir!r}"
    if not os.path.isdir(run_dir):
        raise ConfigError(f"{where}: no such directory")
    config = outputs.read_json(os.path.join(run_dir, "config.json"))
    summary = outputs.read_json(os.path.join(run_dir, "summary.json"))
    if not isinstance(config, dict) or "train" not in config or "learner" not in config:
        raise ConfigError(f"{where}: config.json missing or unreadable (not a run dir)")
    if not isinstance(summary, dict):
        raise ConfigError(f"{where}: summary.json missing or unreadable (run not finished)")
    if summary.get("interrupted", True) or summary.get("diverged"):
        raise ConfigError(f"{where}: the run is interrupted or diverged; resume it first "
                          f"(python -m c2e_jax.train resume={run_dir})")
    if summary.get("episodes_done") != summary.get("episodes_planned"):
        raise ConfigError(f"{where}: {summary.get('episodes_done')} of "
                          f"{summary.get('episodes_planned')} episodes done; resume it first")
    csv_path = os.path.join(run_dir, "metrics.csv")
    try:
        rows = outputs.read_csv(csv_path)
    except (OSError, ValueError, csv.Error) as e:
        raise ConfigError(f"{where}: metrics.csv unreadable ({e})") from None
    if not rows or "seed" not in rows[0]:
        raise ConfigError(f"{where}: metrics.csv has no rows")
    return {"dir": run_dir, "config": config, "summary": summary, "rows": rows}


def _is_zero(v) -> bool:
    return isinstance(v, int | float) and v == 0


def fold_single_points(config: dict, rows: list[dict], where: str) -> tuple[dict, list[dict]]:
    """(config, rows) with every single-value sweep folded into the learner config (and its
    ``sweep.<name>`` column dropped). Refused where the fold would cross zero (a static
    switch, see the module docstring)."""
    train = dict(config["train"])
    learner = dict(config["learner"])
    sweep = dict(train.get("sweep") or {})
    folded = {}
    for name, values in list(sweep.items()):
        if len(values) != 1:
            continue
        (value,) = values
        targets = TrainConfig.from_dict(train).field_aliases.get(name, (name,))
        for field in targets:
            if _is_zero(learner.get(field)) != _is_zero(value):
                raise ConfigError(
                    f"{where}: sweep.{name}=[{value}] cannot be folded into the learner's "
                    f"{field}={learner.get(field)} (zero and non-zero compile different "
                    "programs); merge it only with shards run the same way")
            learner[field] = value
        folded[name] = value
        del sweep[name]
    if not folded:
        return config, rows
    train["sweep"] = sweep
    out = {**config, "train": train, "learner": learner}
    resolved = dict(out.get("resolved") or {})
    resolved["sweep_points"] = TrainConfig.from_dict(train).sweep_points
    out["resolved"] = resolved
    drop = {f"sweep.{n}" for n in folded}
    return out, [{k: v for k, v in r.items() if k not in drop} for r in rows]


def _program(config: dict) -> dict:
    """What a shard computes, as the campaign compares cells (`TrainConfig.program_dict`:
    episodes included), less the seeds in which shards of one cell differ."""
    train = TrainConfig.from_dict(config["train"]).program_dict()
    for k in ("seed", "seeds"):
        train.pop(k, None)
    return {"train": train, "learner": config["learner"], "env": config.get("env")}


def _diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k} {va!r} vs {vb!r}")
    return out


def seed_range(config: dict) -> list[int]:
    t = config["train"]
    return list(range(int(t["seed"]), int(t["seed"]) + int(t["seeds"])))


def merge(run_dirs: list[str], out: str) -> dict:
    """Write the merged run directory ``out``; returns its summary.json content."""
    if len(run_dirs) < 2:
        raise ConfigError("runs: give at least two run directories, e.g. runs=[A,B]")
    if not out:
        raise ConfigError("out: missing (the directory to write the merged run to)")
    real_out = os.path.realpath(out)
    if any(os.path.realpath(d) == real_out for d in run_dirs):
        raise ConfigError(f"out={out!r}: is one of the shards; write the merge elsewhere")
    check_out(out)
    shards = []
    for d in run_dirs:
        s = read_shard(d)
        s["config"], s["rows"] = fold_single_points(s["config"], s["rows"], f"runs: {d!r}")
        shards.append(s)
    ref = _program(shards[0]["config"])
    for s in shards[1:]:
        diff = _diff(ref, _program(s["config"]))
        if diff:
            raise ConfigError(f"runs: {s['dir']!r} is another experiment than "
                              f"{shards[0]['dir']!r} ({'; '.join(diff[:4])}"
                              f"{'; ...' if len(diff) > 4 else ''})")
    seen: dict[int, str] = {}
    for s in shards:
        for seed in seed_range(s["config"]):
            if seed in seen:
                raise ConfigError(f"runs: seed {seed} is in both {seen[seed]!r} and "
                                  f"{s['dir']!r}; shards must hold disjoint seeds")
            seen[seed] = s["dir"]
    seeds = sorted(seen)
    if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        missing = sorted(set(range(seeds[0], seeds[-1] + 1)) - set(seeds))
        raise ConfigError(f"runs: seeds {missing} are missing between the shards; the "
                          "merged seeds must be one range seed..seed+seeds-1")
    shards.sort(key=lambda s: seed_range(s["config"])[0])

    base = shards[0]["config"]
    train = {**base["train"], "seed": seeds[0], "seeds": len(seeds), "out": out,
             "resume": ""}
    cfg = TrainConfig.from_dict(train)
    points = cfg.sweep_points
    run_seeds = [s for _ in points for s in seeds]  # point-major, as the trainer orders runs
    rows = [r for s in shards for r in s["rows"]]
    rows.sort(key=lambda r: (r["episode"], r["point"], r["seed"]))
    merged_from = [{"dir": s["dir"], "seeds": seed_range(s["config"]),
                    "wall_s": s["summary"].get("wall_s"),
                    "versions": s["config"].get("versions")} for s in shards]
    resolved = {**(base.get("resolved") or {}), "num_runs": cfg.num_runs,
                "sweep_points": points}
    resolved.pop("replay_memory", None)  # per shard; see each shard's own config.json
    config = {**base, "train": train, "resolved": resolved, "merged_from": merged_from}

    cols = list(shards[0]["rows"][0])
    summary = outputs.summarize(rows, run_seeds, points)
    first = shards[0]["summary"]
    summary.update({"env": first.get("env"), "algo": first.get("algo"),
                    "episodes_done": first.get("episodes_done"),
                    "episodes_planned": first.get("episodes_planned"),
                    "wall_s": sum(float(s["summary"].get("wall_s") or 0.0) for s in shards),
                    "interrupted": False, "diverged": None, "merged_from": merged_from})
    os.makedirs(out, exist_ok=True)
    outputs.write_json(os.path.join(out, "config.json"), config)
    outputs.write_csv(os.path.join(out, "metrics.csv"), rows, cols)
    outputs.write_json(os.path.join(out, "summary.json"), summary)
    outputs.plot_run(os.path.join(out, "curves.png"), rows, run_seeds, points,
                     algo=cfg.algo, env=cfg.env)
    return summary


def check_out(out: str) -> None:
    """Refuse to write over anything but an earlier merge (never lose a run's results)."""
    if not os.path.exists(out):
        return
    if not os.path.isdir(out):
        raise ConfigError(f"out={out!r}: exists and is not a directory")
    names = set(os.listdir(out))
    if not names:
        return
    saved = outputs.read_json(os.path.join(out, "config.json"))
    if isinstance(saved, dict) and "merged_from" in saved and names <= set(MERGED_FILES):
        return  # an earlier merge: rewritten
    raise ConfigError(f"out={out!r}: holds files that are not an earlier merge "
                      f"({', '.join(sorted(names)[:4])}); choose an empty or new directory")


def parse(argv: list[str]) -> tuple[list[str], str]:
    runs, out = [], ""
    for a in argv:
        key, _, val = a.partition("=")
        if key == "runs" and _:
            runs = [x.strip() for x in val.strip("[]").split(",") if x.strip()]
        elif key == "out" and _:
            out = val
        else:
            raise ConfigError(f"{key}: unknown key (accepted: runs=[DIR,...], out=DIR)")
    return runs, out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or {"-h", "--help", "help"} & set(argv):
        print(__doc__)  # no arguments: the usage
        return 0
    try:
        runs, out = parse(argv)
        s = merge(runs, out)
    except ConfigError as e:  # one line naming the problem; nothing written
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"[merge] {len(runs)} shards, {s['points'][0]['across_seeds']['n_seeds']} seeds -> "
          f"{out}: r_avg {s['r_avg']:+.4f} r_std {s['r_std']:.4f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
