"""The table of every reading of the paper tried, recomputed from the committed runs.

    python -m experiments.readings [out=FILE] [reps=50000]

The table opens docs/results/reproduction.md (between its ``readings`` markers).

Each reading is a committed run directory (or one sweep point of it) and the one-critic run
(`c2e_no_en_cl`, the paper's w/o En&CL) of the same task, schedule and episodes. Per reading:
the command (the registry name plus every field where the run differs from today's preset),
the seeds, the episodes, r_avg ± std over those seeds, one critic's r_avg ± std on the *same*
seeds, the probability that the reading beats one critic (ties count one half) with its
stratified-bootstrap 95% CI, and a verdict from that CI: ``ahead`` (lower bound above 0.5),
``behind`` (upper bound below 0.5), else ``level`` (inside the noise over seeds). The
section is where docs/results/reproduction.md discusses it: a numbered log section ("1g",
printed "§1g") or a section's title ("What Table 2 shows").
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

import numpy as np

from c2e_jax.train.cli import parse_fields, wants_help
from c2e_jax.train.config import ConfigError, TrainConfig
from experiments import stats

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs",
                    "results")
ONE_CRITIC = {
    ("co_comm", 100, 3000): ["sweep_co_comm/c2e_no_en_cl"],
    ("co_comm", 25, 1500): ["utd25_5seeds_co_comm/c2e_no_en_cl_spu25"],
    ("co_comm", 12, 1500): ["utd12_co_comm/c2e_no_en_cl_spu12"],
    ("co_comm", 100, 5004): ["co_comm_5000/c2e_no_en_cl", "co_comm_5000/c2e_no_en_cl_s0-2"],
    ("rover_tower", 100, 3000): ["campaign_cpu_rover_tower/rover_tower/c2e_no_en_cl"],
    ("rover_tower", 100, 5004): ["rover_tower_5000/c2e_no_en_cl"],
    ("co_tc", 100, 1008): ["campaign_cpu_co_tc/co_tc/c2e_no_en_cl"],
}
# (name, run dir under docs/results, sweep point, log section)
READINGS: list[tuple[str, str, int, str]] = [
    ("C2E-MARL, the default", "campaign_cpu_co_comm/co_comm/c2e", 0, "1g"),
    ("InfoNCE weight 1 (Eq. 9 simply added)", "sweep_co_comm/c2e", 0, "1"),
    ("w/o CL: the ensemble alone", "sweep_co_comm/c2e_no_cl", 0, "1"),
    ("w/o En: one critic with InfoNCE", "campaign_cpu_co_comm/co_comm/c2e_no_en", 0, "1g"),
    ("w/o En, InfoNCE weight 1", "sweep_co_comm/c2e_no_en", 0, "1"),
    ("dropout 0.1, weight 1", "do_co_comm/c2e_do01", 0, "1e"),
    ("dropout 0.1, weight 0.1", "do_w01_co_comm/c2e_do01", 0, "1i"),
    ("momentum key encoder, weight 1", "momentum_co_comm/c2e_momentum_key", 0, "1f"),
    ("momentum key encoder, weight 0.1", "momentum_w01_co_comm/c2e_momentum_key", 0, "1h"),
    ("the paper's text (a' ~ pi, resampling, dropout 0.1)",
     "paper_text_co_comm/c2e_paper_text", 0, "1j"),
    ("Algorithm 1 as written", "paper_literal_co_comm/c2e_paper_literal", 0, "1m"),
    ("target keep factor 0.975", "tau_co_comm/c2e_tau0975", 0, "1n"),
    ("target keep factor 0.99", "tau_co_comm/c2e_tau099", 0, "1u"),
    ("mean target (w/ Average)", "target5_co_comm/c2e_average", 0, "1q"),
    ("min over all K (w/ Maxmin)", "target_maxmin_co_comm/c2e_maxmin", 0, "1o"),
    ("one random target member (num_candidates 1)", "target_maxmin_co_comm/c2e_c1", 0, "1o"),
    ("no bootstrap masks", "bootstrap_co_comm/c2e_bp10", 0, "1p"),
    ("learning rate 5e-4", "lr_co_comm/c2e_lr", 0, "1w"),
    ("learning rate 2e-3", "lr_co_comm/c2e_lr", 1, "1w"),
    ("4x MAAC's update rate", "utd25_5seeds_co_comm/c2e_w01_spu25", 0, "1t"),
    ("4x rate, mean target (c2e_high_rate)", "utd25_5seeds_co_comm/c2e_average_spu25", 0, "1t"),
    ("4x rate, w/o CL", "utd25_5seeds_co_comm/c2e_no_cl_spu25", 0, "1t"),
    ("8.3x rate (Algorithm 1's)", "utd12_co_comm/c2e_w01_spu12", 0, "1v"),
    ("8.3x rate, mean target", "utd12_co_comm/c2e_average_spu12", 0, "1v"),
    ("InfoNCE over 256 samples (c2e_fast)", "cb256_co_comm/c2e_cb256", 0, "1x"),
    ("5,000 episodes", "co_comm_5000/c2e", 0, "1l"),
    ("Rover-Tower, the default", "campaign_cpu_rover_tower/rover_tower/c2e", 0, "4"),
    ("Rover-Tower, 5,000 episodes", "rover_tower_5000/c2e", 0, "4"),
    ("Rover-Tower, w/o CL: the ensemble alone", "campaign_cpu_rover_tower/rover_tower/c2e_no_cl",
     0, "4"),
    ("Rover-Tower, w/o En: one critic with InfoNCE",
     "campaign_cpu_rover_tower/rover_tower/c2e_no_en", 0, "4"),
    ("Rover-Tower, InfoNCE over 256 samples (c2e_fast)", "cb256_rover_tower/c2e_cb256", 0, "1x"),
    ("Co-TC, w/o En: one critic with InfoNCE", "campaign_cpu_co_tc/co_tc/c2e_no_en", 0,
     "What Table 2 shows"),
    ("Co-TC, w/o CL: the ensemble alone", "campaign_cpu_co_tc/co_tc/c2e_no_cl", 0,
     "What Table 2 shows"),
]
FIELDS = {
    "out": (str, "", "also write the markdown table to this file"),
    "reps": (int, 50_000, "bootstrap replicates of the PoI interval"),
}


def _load(d: str) -> tuple[dict, dict]:
    with open(os.path.join(ROOT, d, "config.json")) as f:
        cfg = json.load(f)
    with open(os.path.join(ROOT, d, "summary.json")) as f:
        return cfg, json.load(f)


def _per_seed(summary: dict, point: int) -> dict[int, float]:
    return {int(s): v["r_avg"] for s, v in summary["points"][point]["per_seed"].items()}


def command(cfg: dict, summary: dict, point: int) -> str:
    """``algo=NAME`` plus the trainer and learner fields where the run differs from today's
    preset, and the sweep point's values."""
    train = TrainConfig.from_dict(cfg["train"])
    parts = [f"algo={train.algo}"]
    preset_spu = dict(train.algo_entry.train_overrides).get("steps_per_update", 100)
    if train.steps_per_update != preset_spu:
        parts.append(f"steps_per_update={train.steps_per_update}")
    sweep = summary["points"][point]["sweep"]
    bare = dataclasses.replace(train, algo_overrides=(), sweep=())
    drift = bare.learner_drift(cfg.get("learner") or {})
    for k, (then, _now) in sorted(drift.items()):
        if k not in sweep:
            parts.append(f"algo.{k}={then}")
    if sweep:
        vals = sorted(set(sweep.values()))
        key = "lr" if set(sweep) == {"actor_lr", "critic_lr"} else next(iter(sweep))
        parts.append(f"algo.{key}={vals[0]:g}")
    return " ".join(parts)


def rows(reps: int = 50_000) -> list[dict]:
    out = []
    for name, d, point, section in READINGS:
        cfg, summary = _load(d)
        t = cfg["train"]
        key = (t["env"], t["steps_per_update"], int(summary["episodes_done"]))
        if key not in ONE_CRITIC:  # a schedule of its own (Algorithm 1's): equal episodes
            key = (t["env"], 100, key[2])
        mine = _per_seed(summary, point)
        ref: dict[int, float] = {}
        for rd in ONE_CRITIC[key]:
            ref.update(_per_seed(_load(rd)[1], 0))
        seeds = sorted(s for s in mine if s in ref)
        if not seeds:
            raise ValueError(f"{d}: no seed shared with the one-critic runs {ONE_CRITIC[key]}")
        x = np.array([mine[s] for s in seeds])
        y = np.array([ref[s] for s in seeds])
        p = stats.poi_ci(x, y, reps, 0)
        verdict = "ahead" if p["lo"] > 0.5 else "behind" if p["hi"] < 0.5 else "level"
        out.append({"reading": name, "command": command(cfg, summary, point),
                    "task": t["env"], "seeds": seeds, "episodes": key[2],
                    "r_avg": float(x.mean()), "r_std": float(x.std(ddof=0)),
                    "one_critic": float(y.mean()), "one_critic_std": float(y.std(ddof=0)),
                    "poi": p["value"], "poi_lo": p["lo"], "poi_hi": p["hi"],
                    "verdict": verdict, "section": section, "dir": d})
    return out


def _log(section: str) -> str:
    """A numbered log section as "§1g"; a section's title as it is."""
    return f"§{section}" if section[:1].isdigit() else section


def _seeds(s: list[int]) -> str:
    return f"{s[0]}-{s[-1]}" if s == list(range(s[0], s[-1] + 1)) and len(s) > 1 else ",".join(
        map(str, s))


def markdown(table: list[dict]) -> str:
    lines = ["| reading | command | task | seeds | episodes | r_avg ± std | one critic, same "
             "seeds | P(> one critic) [95% CI] | verdict | log |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        lines.append(
            f"| {r['reading']} | `{r['command']}` | {r['task']} | {_seeds(r['seeds'])} | "
            f"{r['episodes']:,} | {r['r_avg']:+.3f} ± {r['r_std']:.3f} | "
            f"{r['one_critic']:+.3f} ± {r['one_critic_std']:.3f} | {r['poi']:.2f} "
            f"[{r['poi_lo']:.2f}, {r['poi_hi']:.2f}] | {r['verdict']} | {_log(r['section'])} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if wants_help(argv, "python -m experiments.readings [out=FILE] [reps=50000]", FIELDS):
        return 0
    try:
        kw = parse_fields(argv, FIELDS)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    md = markdown(rows(kw["reps"]))
    if kw["out"]:
        with open(kw["out"], "w") as f:
            f.write(md)
    print(md, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
