"""The report's tables: rows from cells (`cell_row`, `method_table`, `robust_rows`,
`sensitivity_rows`) and every table writer (CSV, LaTeX, Markdown)."""

from __future__ import annotations

import math
import os

import numpy as np

from c2e_jax.train import outputs
from experiments import paper_values, stats
from experiments.cells import CellData, _algo_cells


# ----------------------------------------------------------------------------- tables
def _f(v, nd=4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, int | np.integer):
        return f"{int(v):,}"
    return f"{v:.{nd}f}"


def cell_row(c: CellData | None, task: str, method: str, table: str, reps: int,
             seed: int) -> dict:
    """One table row: our statistics of (task, method) and the paper's value."""
    paper = paper_values.paper_value(method, task, table)
    row = {"task": task, "method": method, "label": paper_values.label(method),
           "status": "missing" if c is None else c.status,
           "seeds": 0, "episodes": 0, "r_avg": math.nan, "r_std": math.nan,
           "r_std_within": math.nan, "ep": None, "iqm": math.nan, "iqm_lo": math.nan,
           "iqm_hi": math.nan, "mean_lo": math.nan, "mean_hi": math.nan,
           "paper_r_avg": None if paper is None else paper["r_avg"],
           "paper_r_std": None if paper is None else paper["r_std"],
           "paper_ep": None if paper is None else paper["ep"]}
    if c is not None and c.summary is not None:
        a = c.summary["points"][0]["across_seeds"]
        x = stats.per_seed(c.summary)
        iq = stats.point_and_ci(x, "iqm", reps, seed)
        mn = stats.point_and_ci(x, "mean", reps, seed)
        row.update({"seeds": a["n_seeds"], "episodes": c.episodes, "r_avg": a["r_avg"],
                    "r_std": a["r_std"], "r_std_within": a["r_std_within"],
                    "ep": a["ep_converged"], "iqm": iq["value"], "iqm_lo": iq["lo"],
                    "iqm_hi": iq["hi"], "mean_lo": mn["lo"], "mean_hi": mn["hi"]})
    row["band"] = stats.paper_band(row["r_avg"], paper)
    return row


TABLE_COLS = ["task", "method", "label", "status", "seeds", "episodes", "r_avg", "r_std",
              "r_std_within", "ep", "iqm", "iqm_lo", "iqm_hi", "mean_lo", "mean_hi",
              "paper_r_avg", "paper_r_std", "paper_ep", "band"]


TABLE_TEX_COLS = ["task", "label", "seeds", "episodes", "r_avg", "r_std", "ep", "iqm",
                  "iqm_lo", "iqm_hi", "paper_r_avg", "paper_r_std", "paper_ep", "band"]


def method_table(cells: dict[str, CellData], man: dict, experiment: str, table: str,
                 reps: int, seed: int) -> list[dict]:
    """Rows (task-major, the experiment's method order) of a Table 2/3-style table."""
    e = man["experiments"][experiment]
    found = _algo_cells(cells, experiment)
    return [cell_row(found.get((t, m)), t, m, table, reps, seed)
            for t in e["tasks"] for m in e["algos"]]


def _md_method_table(rows: list[dict]) -> list[str]:
    lines = []
    for task in dict.fromkeys(r["task"] for r in rows):
        lines += ["", f"**{paper_values.TASK_LABELS.get(task, task)}**", "",
                  "| method | status | seeds | episodes | r_avg | r_std | r_std within | #Ep | "
                  "IQM [95% CI] | mean 95% CI | paper r_avg ± r_std | paper #Ep | vs paper |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if r["task"] != task:
                continue
            paper = ("-" if r["paper_r_avg"] is None
                     else f"{r['paper_r_avg']:.2f} ± {r['paper_r_std']:.2f}")
            pep = "-" if r["paper_ep"] is None else f"{r['paper_ep']:,}"
            band = {"below": "below: **not reached**", "inside": "inside", "above": "above",
                    "n/a": "-"}[r["band"]]
            lines.append(
                f"| {r['label']} | {r['status']} | {r['seeds']} | {_f(r['episodes'])} | "
                f"{_f(r['r_avg'])} | {_f(r['r_std'])} | {_f(r['r_std_within'])} | "
                f"{_f(r['ep'] if r['ep'] is None else int(r['ep']))} | "
                f"{_f(r['iqm'])} [{_f(r['iqm_lo'])}, {_f(r['iqm_hi'])}] | "
                f"[{_f(r['mean_lo'])}, {_f(r['mean_hi'])}] | {paper} | {pep} | {band} |")
    return lines


def _tex_escape(s: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"),
                 ("#", r"\#"), ("$", r"\$"), ("±", r"$\pm$")):
        s = s.replace(a, b)
    return s


INT_COLS = ("seeds", "episodes", "planned", "ep", "paper_ep", "runs", "episode")


def write_tex(path: str, rows: list[dict], cols: list[str], caption: str) -> None:
    """A LaTeX tabular (booktabs) of the rows; floats with 4 decimals, counts as ints."""
    def cell(c, v):
        if isinstance(v, float) and c in INT_COLS and math.isfinite(v):
            return str(int(round(v)))
        if isinstance(v, float):
            return _f(v)
        return _tex_escape("-" if v is None else str(v))

    lines = [r"\begin{table}[t]", r"\centering", r"\small",
             r"\begin{tabular}{" + "l" * len(cols) + "}", r"\toprule",
             " & ".join(_tex_escape(c) for c in cols) + r" \\", r"\midrule"]
    lines += [" & ".join(cell(c, r.get(c)) for c in cols) + r" \\" for r in rows]
    lines += [r"\bottomrule", r"\end{tabular}", r"\caption{" + _tex_escape(caption) + "}",
              r"\end{table}"]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def save_table(rep_dir: str, name: str, rows: list[dict], cols: list[str], caption: str,
               tex_cols: list[str] | None = None) -> None:
    """``name.csv`` (all `cols`) and ``name.tex`` (`tex_cols`, default the same)."""
    outputs.write_csv(os.path.join(rep_dir, f"{name}.csv"), rows, cols)
    write_tex(os.path.join(rep_dir, f"{name}.tex"), rows, tex_cols or cols, caption)


def _md_plain(rows: list[dict], cols: list[str]) -> list[str]:
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(_f(r.get(c)) if isinstance(r.get(c), float | int)
                                       and not isinstance(r.get(c), bool)
                                       else ("-" if r.get(c) is None else str(r.get(c)))
                                       for c in cols) + " |")
    return lines


# -------------------------------------------------------------------------- robust stats


# -------------------------------------------------------------------------- robust stats
def score_matrices(cells: dict[str, CellData], methods: list[str], tasks: list[str]):
    """({method: [seeds, tasks]} per-seed r_avg, the tasks used): only tasks where every
    method has a cell with the same number of seeds (rliable's layout)."""
    found = {(c.task, c.algo): c for c in cells.values()
             if c.name == c.algo and c.summary is not None}
    use = []
    for t in tasks:
        ns = {len(stats.per_seed(found[(t, m)].summary)) if (t, m) in found else 0
              for m in methods}
        if len(ns) == 1 and 0 not in ns:
            use.append(t)
    mats = {m: np.stack([stats.per_seed(found[(t, m)].summary) for t in use], axis=1)
            for m in methods} if use else {}
    return mats, use


def robust_rows(mats: dict, reps: int, seed: int, ref: str = "c2e") -> list[dict]:
    """Per method: IQM and mean of the normalised scores with CIs, P(ref > method)."""
    if not mats:
        return []
    norm = stats.normalise_minmax(mats)
    rows = []
    for m, x in norm.items():
        iq = stats.point_and_ci(x, "iqm", reps, seed)
        mn = stats.point_and_ci(x, "mean", reps, seed)
        row = {"method": m, "label": paper_values.label(m), "runs": int(x.size),
               "iqm": iq["value"], "iqm_lo": iq["lo"], "iqm_hi": iq["hi"],
               "mean": mn["value"], "mean_lo": mn["lo"], "mean_hi": mn["hi"],
               "poi": None, "poi_lo": None, "poi_hi": None}
        if ref in norm and m != ref:
            p = stats.poi_ci(norm[ref], x, reps, seed)
            row.update({"poi": p["value"], "poi_lo": p["lo"], "poi_hi": p["hi"]})
        rows.append(row)
    return rows


ROBUST_COLS = ["method", "label", "runs", "iqm", "iqm_lo", "iqm_hi", "mean", "mean_lo",
               "mean_hi", "poi", "poi_lo", "poi_hi"]


# ------------------------------------------------------------------------------ plots


def sensitivity_rows(cells: dict[str, CellData], man: dict, reps: int,
                     seed: int) -> list[dict]:
    """Fig. 7 rows: (task, parameter, value) -> r_avg over seeds with CIs."""
    e = man["experiments"].get("fig7")
    if not e:
        return []
    rows = []
    for key in e["cells"]:
        c = cells[key]
        if c.summary is None:
            continue
        for role, val in c.roles.items():
            if role == "fig7:K":
                pts = [(0, "K", int(val))]
            elif role == "fig7:sweep":
                pts = [(p, val, float(pt["sweep"][val if val != "lr" else "actor_lr"]))
                       for p, pt in enumerate(c.summary["points"])]
            else:
                continue
            for p, param, v in pts:
                x = stats.per_seed(c.summary, p)
                mn = stats.point_and_ci(x, "mean", reps, seed)
                a = c.summary["points"][p]["across_seeds"]
                rows.append({"task": c.task, "parameter": param, "value": v, "cell": key,
                             "seeds": len(x), "r_avg": a["r_avg"], "r_std": a["r_std"],
                             "iqm": stats.iqm(x), "mean_lo": mn["lo"], "mean_hi": mn["hi"]})
    rows.sort(key=lambda r: (r["task"], r["parameter"], r["value"]))
    return rows
