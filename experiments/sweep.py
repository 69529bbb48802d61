"""`make sweep`: C2E-MARL and its three ablations x seeds on one task, one combined report.

    python -m experiments.sweep env=co_comm episodes=3000 seeds=5 out=runs/sweep_co_comm \
        [algos=[c2e,c2e_no_en,c2e_no_cl,c2e_no_en_cl]] [any other c2e_jax.train key=value]

Each variant is its own compiled program (K and the InfoNCE branch are structural), run
one after the other with its seeds vmapped, into ``OUT/<algo>/``. A variant whose run
directory already finished is reused; an interrupted one is resumed. Writes
``OUT/table.md``, ``OUT/table.csv`` (r_avg, r_std over seeds, r_std within seeds, #Ep,
wall time) and ``OUT/curves.png`` (all variants, mean +- std over seeds).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import sys

from c2e_jax import algos
from c2e_jax.train import outputs
from c2e_jax.train.checkpoint import CheckpointError
from c2e_jax.train.config import ConfigError

DEFAULT_ALGOS = ("c2e", "c2e_no_en", "c2e_no_cl", "c2e_no_en_cl")


def parse(argv: list[str]) -> tuple[list[str], str, list[str]]:
    chosen = list(DEFAULT_ALGOS)
    out = ""
    rest = []
    for a in argv:
        if a.startswith("algos="):
            chosen = [x.strip() for x in a.split("=", 1)[1].strip("[]").split(",") if x.strip()]
            for x in chosen:
                if x not in algos.names():
                    raise ConfigError(f"algos: unknown algo {x!r}; accepted: "
                                      + ", ".join(algos.names()))
        elif a.startswith("out="):
            out = a.split("=", 1)[1]
        elif a.startswith(("algo=", "resume=")):
            raise ConfigError(f"{a.split('=')[0]}: not accepted by the sweep (use algos=[...])")
        else:
            rest.append(a)
    if not chosen:
        raise ConfigError("algos: empty list")
    return chosen, out, rest


def run(argv: list[str]) -> dict:
    from c2e_jax.train import resolve, train

    algos, out, rest = parse(argv)
    env = next((a.split("=", 1)[1] for a in rest if a.startswith("env=")), "co_comm")
    out = out or f"runs/sweep_{env}"
    # validate every variant before training any
    plans = []
    for algo in algos:
        d = os.path.join(out, algo)
        summ = os.path.join(d, "summary.json")
        if os.path.exists(summ) and not json.load(open(summ)).get("interrupted", True):
            plans.append((algo, d, None, None))
            continue
        has_ckpt = os.path.isdir(os.path.join(d, "checkpoints")) and os.listdir(
            os.path.join(d, "checkpoints"))
        argv_v = [f"resume={d}"] if has_ckpt else [f"algo={algo}", f"out={d}", *rest]
        cfg, resume = resolve(argv_v)
        plans.append((algo, d, cfg, resume))
    for algo, d, cfg, resume in plans:
        if cfg is None:
            print(f"[sweep] {algo}: finished run found in {d}", file=sys.stderr)
            continue
        print(f"[sweep] {algo} -> {d}", file=sys.stderr, flush=True)
        train(dataclasses.replace(cfg, progress=cfg.progress), resume=resume)
    return report(out, algos, env)


def report(out: str, algos: list[str], env: str) -> dict:
    table, groups = [], {}
    for algo in algos:
        d = os.path.join(out, algo)
        s = json.load(open(os.path.join(d, "summary.json")))
        a = s["points"][0]["across_seeds"]
        table.append({"algo": algo, "r_avg": a["r_avg"], "r_std": a["r_std"],
                      "r_std_within": a["r_std_within"], "ep_converged": a["ep_converged"],
                      "seeds": a["n_seeds"], "episodes": s["episodes_done"],
                      "wall_s": round(s["wall_s"], 1)})
        rows = outputs.read_csv(os.path.join(d, "metrics.csv"))
        seeds = sorted({r["seed"] for r in rows})
        groups[algo] = [outputs.curve(rows, sd, 0) for sd in seeds]
    cols = list(table[0])
    with open(os.path.join(out, "table.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(table)
    lines = [f"# {env}: C2E-MARL and ablations", "",
             "r_avg: mean over seeds of the mean reward_per_step over the final 10% of "
             "episodes; r_std: std over seeds; r_std_within: mean over seeds of the std over "
             "those episodes; #Ep: median first episode reaching 90% of the improvement "
             "(docs/metrics.md).", "",
             "| algo | r_avg | r_std | r_std_within | #Ep | seeds | episodes | wall s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in table:
        ep = "-" if r["ep_converged"] is None else f"{r['ep_converged']:.0f}"
        lines.append(f"| {r['algo']} | {r['r_avg']:.4f} | {r['r_std']:.4f} | "
                     f"{r['r_std_within']:.4f} | {ep} | {r['seeds']} | {r['episodes']} | "
                     f"{r['wall_s']} |")
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    outputs.plot_curves(os.path.join(out, "curves.png"), groups,
                        title=f"{env}: per-step reward, mean ± std over seeds")
    print("\n".join(lines))
    return {"table": table}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(__doc__)
        return 0
    try:
        run(argv)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
