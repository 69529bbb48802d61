"""The combined Table 2: every method on the three tasks, ours against the paper's.

    python -m experiments.table2 "campaigns=[DIR,...]" out=docs/results/table2 [reps=50000] [seed=0]

Reads the cells of one or more campaign directories (`experiments.run` outputs, each with its
``campaign.json``), takes for each (task, method) of the paper's Table 2 the first finished
cell found, and writes into ``out``:

* ``table2.csv`` and ``table2.md``: one row per method, per task ours (r_avg ± r_std over
  seeds, seeds x episodes, the stratified-bootstrap 95% CI of the mean) beside the paper's
  r_avg ± r_std and whether ours is inside, above or below the paper's band; "not run" where
  no cell exists;
* ``poi.csv``: per task, the probability that C2E-MARL improves on each other method, with
  its stratified-bootstrap CI;
* ``readme_table.md``: the compact form the README shows (ours and, in brackets, the paper);
* ``table2.png``: a dot-and-interval chart per task: ours (mean, 95% CI) against the paper
  (r_avg ± r_std).

Every number is recomputed from the cells' ``metrics.csv``; the bootstrap is seeded, so the
outputs regenerate byte for byte from the same inputs (the PNG with fixed metadata).
Bootstrap: rliable's default of 50,000 replicates.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from c2e_jax.train import outputs
from c2e_jax.train.cli import parse_fields, wants_help
from c2e_jax.train.config import ConfigError
from experiments import cells as campaign_cells
from experiments import figures, paper_values, stats, tables

TASKS = ("rover_tower", "co_comm", "co_tc")
REPS = 50_000
FIELDS = {
    "campaigns": (list[str], [], "campaign directories (experiments.run out=), searched in order"),
    "out": (str, "docs/results/table2", "output directory"),
    "reps": (int, REPS, "bootstrap replicates (rliable's default 50,000)"),
    "seed": (int, 0, "seed of the bootstrap"),
}
CSV_COLS = ["task", "method", "label", "status", "seeds", "episodes", "r_avg", "r_std",
            "mean_lo", "mean_hi", "paper_r_avg", "paper_r_std", "band", "source", "substitute"]
# A method's cell may be a documented substitute where the method's own cell was not run on a
# task (a CPU campaign that ran the cheaper InfoNCE only). Marked with SUBSTITUTE_MARK and a
# footnote wherever it appears; our own Table 2 uses none (docs/decisions.md).
SUBSTITUTES: dict[str, tuple[str, str]] = {
    "c2e": ("c2e_fast", "`algo=c2e_fast`: C2E-MARL with InfoNCE over 256 in-batch negatives "
                        "instead of the whole batch (level with it on Co-Comm, behind it by "
                        "0.33 on Rover-Tower: docs/results/cb256_*/)"),
}
SUBSTITUTE_MARK = " †"
POI_COLS = ["task", "method", "label", "poi", "poi_lo", "poi_hi", "seeds_c2e", "seeds_other",
            "c2e_substitute"]


def find_cells(campaigns: list[str]) -> dict[tuple[str, str], campaign_cells.CellData]:
    """{(task, algo): cell} of the finished algo cells of the campaigns (first one wins)."""
    found: dict[tuple[str, str], campaign_cells.CellData] = {}
    for d in campaigns:
        man = campaign_cells.load_campaign(d)
        for c in campaign_cells.load_cells(d, man).values():
            if c.status == "done" and c.name == c.algo and c.summary is not None:
                found.setdefault((c.task, c.algo), c)
    for task in TASKS:
        for m, (algo, _) in SUBSTITUTES.items():
            if (task, m) not in found and (task, algo) in found:
                found[(task, m)] = found[(task, algo)]  # the method's own cell first
    return found


def rows(cells: dict, reps: int, seed: int, root: str = "") -> list[dict]:
    out = []
    for task in TASKS:
        for m in paper_values.TABLE2_METHODS:
            c = cells.get((task, m))
            r = tables.cell_row(c, task, m, "table2", reps, seed)
            r["status"] = "done" if c is not None else "not run"
            r["source"] = "" if c is None else os.path.relpath(c.dir, root or os.getcwd())
            r["substitute"] = c.algo if c is not None and c.algo != m else ""
            out.append(r)
    return out


def poi_rows(cells: dict, reps: int, seed: int) -> list[dict]:
    out = []
    for task in TASKS:
        ref = cells.get((task, "c2e"))
        if ref is None:
            continue
        x = stats.per_seed(ref.summary)
        for m in paper_values.TABLE2_METHODS:
            c = cells.get((task, m))
            if m == "c2e" or c is None:
                continue
            y = stats.per_seed(c.summary)
            p = stats.poi_ci(x, y, reps, seed)
            out.append({"task": task, "method": m, "label": paper_values.label(m),
                        "poi": p["value"], "poi_lo": p["lo"], "poi_hi": p["hi"],
                        "seeds_c2e": len(x), "seeds_other": len(y),
                        "c2e_substitute": "" if ref.algo == "c2e" else ref.algo})
    return out


def _mark(substitute: str) -> str:
    """SUBSTITUTE_MARK where a substitute's cell stands in, else nothing."""
    return SUBSTITUTE_MARK if substitute else ""


def _cell(r: dict) -> str:
    if r["status"] != "done":
        return "not run"
    return f"{r['r_avg']:+.3f} ± {r['r_std']:.3f}{_mark(r['substitute'])}"


def _footnotes(table: list[dict]) -> list[str]:
    """One line per substitute used: which task's cell it is and what it runs."""
    lines = []
    for m, (algo, what) in SUBSTITUTES.items():
        tasks = [paper_values.TASK_LABELS[r["task"]] for r in table
                 if r["method"] == m and r["substitute"] == algo]
        if tasks:
            lines.append(f"{SUBSTITUTE_MARK.strip()} {paper_values.label(m)} on "
                         f"{', '.join(tasks)}: {what}.")
    return lines


def _paper(r: dict) -> str:
    return "-" if r["paper_r_avg"] is None else f"{r['paper_r_avg']:+.2f} ± {r['paper_r_std']:.2f}"


def markdown(table: list[dict], poi: list[dict], reps: int) -> str:
    """table2.md: the combined table (one row per method), budgets, the PoI table."""
    by = {(r["task"], r["method"]): r for r in table}
    head = "| method | " + " | ".join(
        f"{paper_values.TASK_LABELS[t]} ours | paper | vs paper" for t in TASKS) + " |"
    lines = ["# Table 2: every method on the three tasks, ours against the paper", "",
             "Ours: r_avg ± r_std over seeds (online reward per step, final 10% of episodes, "
             "docs/metrics.md); paper: its Table 2 (r_avg ± r_std, 5 seeds, up to 25K "
             "episodes). `vs paper`: ours inside, above or below the paper's r_avg ± r_std. "
             "Budgets per task below; regenerate with the command at the end.", "",
             head, "|---|" + "---|---|---|" * len(TASKS)]
    for m in paper_values.TABLE2_METHODS:
        cells = []
        for t in TASKS:
            r = by[(t, m)]
            cells += [_cell(r), _paper(r), r["band"] if r["status"] == "done" else "-"]
        lines.append(f"| {paper_values.label(m)} | " + " | ".join(cells) + " |")
    notes = _footnotes(table)
    if notes:
        lines += [""] + notes
    lines += ["", "## Budgets", "", "| task | cells run | seeds | episodes | the paper's |",
              "|---|---|---|---|---|"]
    horizon = {"rover_tower": "~25K (Fig. 3)", "co_comm": "~10K (Fig. 3)",
               "co_tc": "~25K (Fig. 3)"}
    for t in TASKS:
        done = [by[(t, m)] for m in paper_values.TABLE2_METHODS if by[(t, m)]["status"] == "done"]
        seeds = sorted({r["seeds"] for r in done})
        eps = sorted({r["episodes"] for r in done})
        lines.append(f"| {paper_values.TASK_LABELS[t]} | {len(done)} of "
                     f"{len(paper_values.TABLE2_METHODS)} | {', '.join(map(str, seeds)) or '-'} "
                     f"| {', '.join(f'{e:,}' for e in eps) or '-'} | {horizon[t]} |")
    lines += ["", "## Probability that C2E-MARL improves on each method", "",
              f"P(C2E-MARL > method) over seeds (ties count one half), stratified-bootstrap 95% "
              f"CI over {reps:,} replicates.", "", "| task | method | PoI [95% CI] | seeds |",
              "|---|---|---|---|"]
    for p in poi:
        lines.append(f"| {paper_values.TASK_LABELS[p['task']]}"
                     f"{_mark(p['c2e_substitute'])} | {p['label']} | "
                     f"{p['poi']:.2f} [{p['poi_lo']:.2f}, {p['poi_hi']:.2f}] | "
                     f"{p['seeds_c2e']} vs {p['seeds_other']} |")
    lines += ["", "## Sources", "", "| task | method | cell |", "|---|---|---|"]
    for r in table:
        if r["status"] == "done":
            lines.append(f"| {paper_values.TASK_LABELS[r['task']]} | {r['label']}"
                         f"{_mark(r['substitute'])} | `{r['source']}` |")
    return "\n".join(lines) + "\n"


def compact(table: list[dict]) -> str:
    """The README's table: one row per method, per task "ours (paper)"; "not run" where no
    cell exists."""
    by = {(r["task"], r["method"]): r for r in table}
    lines = ["| method | " + " | ".join(f"{paper_values.TASK_LABELS[t]}: ours (paper)"
                                        for t in TASKS) + " |",
             "|---|" + "---|" * len(TASKS)]
    for m in paper_values.TABLE2_METHODS:
        cells = []
        for t in TASKS:
            r = by[(t, m)]
            paper = "-" if r["paper_r_avg"] is None else f"{r['paper_r_avg']:+.2f}"
            cells.append(f"{_cell(r)} ({paper})")
        lines.append(f"| {paper_values.label(m)} | " + " | ".join(cells) + " |")
    notes = _footnotes(table)
    return "\n".join(lines + ([""] + notes if notes else [])) + "\n"


def plot(path: str, table: list[dict]) -> None:
    """Dot-and-interval chart: per task, ours (mean, 95% CI; filled) and the paper (r_avg ±
    r_std; hollow), one row per method."""
    plt = figures._plt()
    methods = list(paper_values.TABLE2_METHODS)
    fig, axes = plt.subplots(1, len(TASKS), figsize=(12.0, 4.6), sharey=True)
    y = np.arange(len(methods))[::-1]
    by = {(r["task"], r["method"]): r for r in table}
    for ax, t in zip(axes, TASKS, strict=True):
        for yi, m in zip(y, methods, strict=True):
            r = by[(t, m)]
            if r["paper_r_avg"] is not None:
                ax.errorbar(r["paper_r_avg"], yi - 0.15, xerr=r["paper_r_std"], fmt="o",
                            mfc="white", color="0.45", ms=5, capsize=2, lw=1)
            if r["status"] == "done":
                ax.errorbar(r["r_avg"], yi + 0.15,
                            xerr=[[r["r_avg"] - r["mean_lo"]], [r["mean_hi"] - r["r_avg"]]],
                            fmt="o", color="C0" if m != "c2e" else "C3", ms=5, capsize=2, lw=1.5)
                if r["substitute"]:
                    ax.annotate(SUBSTITUTE_MARK.strip(), (r["mean_hi"], yi + 0.15),
                                xytext=(3, -3), textcoords="offset points", fontsize=7)
            else:
                ax.text(0.02, yi + 0.15, "not run", transform=ax.get_yaxis_transform(),
                        ha="left", va="center", fontsize=7, color="0.5")
        ax.set_title(paper_values.TASK_LABELS[t], fontsize=10)
        ax.set_xlabel("reward per step", fontsize=8)
        ax.grid(axis="x", lw=0.3)
        ax.tick_params(labelsize=7)
    axes[0].set_yticks(y)
    axes[0].set_yticklabels([paper_values.label(m) for m in methods], fontsize=8)
    notes = " ".join(_footnotes(table)).replace("`", "")
    fig.suptitle("Table 2: ours (filled, mean and 95% CI over seeds) against the paper "
                 "(hollow, r_avg ± r_std)" + (f"\n{notes}" if notes else ""),
                 fontsize=7 if notes else 9)
    fig.tight_layout()
    fig.savefig(path, dpi=figures.DPI, metadata={"Software": None})
    plt.close(fig)


def build(campaigns: list[str], out: str, reps: int = REPS, seed: int = 0) -> dict:
    if not campaigns:
        raise ConfigError("campaigns=[...]: give at least one campaign directory")
    for d in campaigns:
        if not os.path.exists(os.path.join(d, "campaign.json")):
            raise ConfigError(f"campaigns: {d!r} holds no campaign.json (not an "
                              "experiments.run directory)")
    if reps < 100:
        raise ConfigError(f"reps={reps}: must be >= 100")
    os.makedirs(out, exist_ok=True)
    cells = find_cells(campaigns)
    table = rows(cells, reps, seed)
    poi = poi_rows(cells, reps, seed)
    outputs.write_csv(os.path.join(out, "table2.csv"), table, CSV_COLS)
    outputs.write_csv(os.path.join(out, "poi.csv"), poi, POI_COLS)
    md = markdown(table, poi, reps)
    md += ("\nRegenerate: `python -m experiments.table2 \"campaigns=[" + ",".join(campaigns)
           + f"]\" out={out}" + (f" reps={reps}" if reps != REPS else "")
           + (f" seed={seed}" if seed else "") + "`\n")
    with open(os.path.join(out, "table2.md"), "w") as f:
        f.write(md)
    with open(os.path.join(out, "readme_table.md"), "w") as f:
        f.write(compact(table))
    plot(os.path.join(out, "table2.png"), table)
    return {"table": table, "poi": poi, "out": out}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if wants_help(argv, "python -m experiments.table2 campaigns=[DIR,...] [out=DIR] "
                  "[reps=50000] [seed=0]", FIELDS):
        return 0
    try:
        kw = parse_fields(argv, FIELDS)
        res = build(kw["campaigns"], kw["out"], kw["reps"], kw["seed"])
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for r in res["table"]:
        if r["status"] == "done":
            print(f"{r['task']:<12} {r['label']:<20} {_cell(r):<16} paper {_paper(r):<14} "
                  f"{r['band']}")
    print(f"table: {os.path.join(res['out'], 'table2.md')}")
    return 0



if __name__ == "__main__":
    raise SystemExit(main())
