"""`python -m experiments.report DIR [gif=true] [fig5=true] [reps=2000] [seed=0]
[eval_episodes=12] [checkpoints=[RUN_DIR,...]]`: the report page of a campaign written by
`experiments.run`.

Writes ``DIR/report.md`` and, under ``DIR/report/``:

* tables as CSV and LaTeX (their markdown is in report.md): ``cells`` (status, episodes,
  wall time of every cell), ``table2`` / ``table3`` / ``fig6`` (per task and method: r_avg,
  r_std, r_std_within, #Ep as in docs/metrics.md, the IQM over seeds and stratified-bootstrap
  95% CIs, the paper's value and whether ours is inside its ± band), ``robust`` (normalised
  scores aggregated over tasks: IQM, mean, probability of improvement of C2E over each
  method), ``profile`` (performance profile values), ``fig7`` (sensitivity), ``evaluation``
  (greedy / stochastic offline reward of the C2E policy);
* figures (PNG, fixed sizes listed in ``figures.json`` and in report.md): learning curves
  per task with every method, mean ± 95% CI over seeds (Fig. 3); per-method panels with
  mean ± std over seeds (Fig. 4's r_std band); the ablation curves (Fig. 6); Table 3's
  curves and bars; the sensitivity plots (Fig. 7); the performance profile; the ensemble
  diagnostics (Fig. 5: member x action Q heat map at one state, member correlation matrix,
  ensemble std over training);
* ``c2e_<task>.gif``: one greedy episode of the C2E policy (`c2e_jax.evaluate.evaluate`);
* ``marl_eval.json``: the results in marl-eval's JSON format (`experiments.export`).

Fig. 5 and the GIF need a checkpoint. A cell merged from seed shards (`experiments.merge`)
or copied without ``checkpoints/`` (as committed under docs/results) has none: pass
``checkpoints=[SHARD_DIR,...]``, run directories of the cell's own shards that still hold
their checkpoints (same env, algo and learner, seeds among the cell's, as many episodes).
The first one matching a C2E cell stands in for it; its diagnostics are cached in the cell as
``fig5.json`` and ``evaluation.json`` (beside the GIF under ``report/``), so later reports
keep them without the shard.

Every statistic is recomputed from the cells' metrics.csv (`experiments.stats`), so the
report of an interrupted-and-resumed campaign equals that of an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys

import numpy as np

from c2e_jax.train import outputs
from c2e_jax.train.config import ConfigError
from experiments import paper_values, stats

DPI = 100
SIZES = {"curves": (7.0, 4.2), "bars": (7.0, 4.2), "fig7": (12.0, 3.6), "profile": (6.0, 4.2),
         "fig5": (14.0, 4.2)}
PANEL = (3.2, 2.6)  # one Fig. 4 panel
Y_REWARD = "reward per step (online, mean over agents)"
X_EPISODES = "episode"
TAUS = np.linspace(0.0, 1.0, 21)

FIELDS = {
    "gif": (bool, True, "render a GIF of one greedy C2E episode per task"),
    "fig5": (bool, True, "compute the Fig. 5 ensemble diagnostics of the C2E cells"),
    "reps": (int, stats.REPS, "bootstrap replicates of every CI"),
    "seed": (int, 0, "seed of the bootstrap and of the evaluation episodes"),
    "eval_episodes": (int, 12, "evaluation episodes per policy mode for the GIF task"),
    "checkpoints": (list[str], [], "run dirs with checkpoints standing in for merged C2E "
                    "cells (their own seed shards) for Fig. 5 and the GIF"),
}


# ------------------------------------------------------------------------------ cells
@dataclasses.dataclass
class CellData:
    """What the report knows about one cell of campaign.json."""

    key: str
    task: str
    name: str
    algo: str
    kind: str
    roles: dict
    experiments: list
    dir: str
    status: str                 # "done" | "unfinished" | "missing"
    rows: list
    summary: dict | None        # recomputed from metrics.csv (stats.cell_summary)
    saved: dict | None          # summary.json as written by the trainer
    config: dict | None

    @property
    def seeds(self) -> int:
        return 0 if self.summary is None else self.summary["points"][0]["across_seeds"][
            "n_seeds"]

    @property
    def episodes(self) -> int:
        return int(max((r["episode"] for r in self.rows), default=0))

    @property
    def planned(self) -> int:
        return 0 if self.config is None else int(self.config["resolved"]["episodes"])


def load_campaign(out: str) -> dict:
    """campaign.json of `out` (ConfigError if there is none)."""
    man = outputs.read_json(os.path.join(out, "campaign.json"))
    if man is None:
        raise ConfigError(f"DIR={out!r}: no campaign.json there; run python -m experiments.run "
                          "EXPERIMENT out=DIR first")
    return man


def load_cell(out: str, key: str, entry: dict) -> CellData:
    """Rows, recomputed summary and status of one cell."""
    d = os.path.join(out, key)
    rows = []
    if os.path.exists(os.path.join(d, "metrics.csv")):
        rows = outputs.read_csv(os.path.join(d, "metrics.csv"))
    saved = outputs.read_json(os.path.join(d, "summary.json"))
    if saved is not None and not saved.get("interrupted", True):
        status = "done"
    else:
        status = "unfinished" if rows else "missing"
    return CellData(key=key, task=entry["task"], name=entry["name"], algo=entry["algo"],
                    kind=entry["kind"], roles=entry.get("roles", {}),
                    experiments=entry.get("experiments", []), dir=d, status=status,
                    rows=rows, summary=stats.cell_summary(rows) if rows else None,
                    saved=saved, config=outputs.read_json(os.path.join(d, "config.json")))


def load_cells(out: str, man: dict) -> dict[str, CellData]:
    return {k: load_cell(out, k, e) for k, e in man["cells"].items()}


def _algo_cells(cells: dict[str, CellData], experiment: str) -> dict[tuple, CellData]:
    """{(task, algo): cell} of the algo cells of one experiment."""
    return {(c.task, c.algo): c for c in cells.values()
            if experiment in c.experiments and c.name == c.algo}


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


def write_csv(path: str, rows: list[dict], cols: list[str]) -> None:
    """CSV with the given columns (None -> empty, nan -> nan)."""
    import csv

    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})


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
    write_csv(os.path.join(rep_dir, f"{name}.csv"), rows, cols)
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
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str, figures: dict, title: str) -> None:
    """Save at DPI; record the stated pixel size (figsize x DPI) in `figures`."""
    w, h = fig.get_size_inches()
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)
    figures[os.path.basename(path)] = {"width": int(round(w * DPI)),
                                       "height": int(round(h * DPI)), "title": title}


def _seed_curves(c: CellData, point: int = 0, column: str = "reward_per_step"):
    """(episodes [P], values [S, P]) of one cell, truncated to the shortest seed, smoothed
    lightly (window P // 50) as the trainer's curves.png."""
    seeds = sorted({int(r["seed"]) for r in c.rows})
    curves = []
    for s in seeds:
        sel = sorted((r for r in c.rows if int(r["seed"]) == s and int(r["point"]) == point),
                     key=lambda r: r["episode"])
        curves.append((np.array([r["episode"] for r in sel]),
                       np.array([r[column] for r in sel], np.float64)))
    n = min(len(y) for _, y in curves)
    w = max(1, n // 50)
    ys = np.stack([outputs.smooth(y[:n], w) for _, y in curves])
    return curves[0][0][:n], ys


def plot_curves(path: str, groups: dict[str, CellData], title: str, figures: dict,
                reps: int, seed: int) -> list[tuple[str, str, str]]:
    """Learning curves of several cells, mean ± 95% bootstrap CI over seeds. Each method
    keeps its colour and dash (`outputs.line_style` of its position in ``groups``); returns
    (label, colour, dash) of every curve drawn."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=SIZES["curves"])
    drawn = []
    for i, (label, c) in enumerate(groups.items()):
        if not c.rows:
            continue
        ep, ys = _seed_curves(c)
        m, lo, hi = stats.curve_band(ys, reps=min(reps, 1000), seed=seed)
        line, = ax.plot(ep, m, lw=1.5, label=f"{label} (n={ys.shape[0]})",
                        marker="o" if len(ep) < 10 else None, ms=3, **outputs.line_style(i))
        ax.fill_between(ep, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
        drawn.append((label, line.get_color(), line.get_linestyle()))
    ax.set_xlabel(f"{X_EPISODES} (count)")
    ax.set_ylabel(Y_REWARD)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path, figures, title)
    return drawn


def plot_panels(path: str, groups: dict[str, CellData], title: str, figures: dict) -> None:
    """Fig. 4: one panel per method, mean ± std over seeds (the r_std band)."""
    plt = _plt()
    n = max(1, len(groups))
    ncol = min(4, n)
    nrow = int(math.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(PANEL[0] * ncol, PANEL[1] * nrow + 0.4),
                             squeeze=False, sharey=True)
    for ax, (label, c) in zip(axes.flat, groups.items(), strict=False):
        if c.rows:
            ep, ys = _seed_curves(c)
            m, s = ys.mean(0), ys.std(0)
            ax.plot(ep, m, lw=1.2)
            ax.fill_between(ep, m - s, m + s, alpha=0.25, lw=0)
        ax.set_title(label, fontsize=8)
        ax.set_xlabel(X_EPISODES, fontsize=7)
        ax.set_ylabel("reward per step", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    _save(fig, path, figures, title)


def plot_bars(path: str, rows: list[dict], title: str, figures: dict) -> None:
    """Grouped bars of r_avg (mean over seeds) with the bootstrap 95% CI, per task."""
    plt = _plt()
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, ax = plt.subplots(figsize=SIZES["bars"])
    width = 0.8 / max(1, len(methods))
    for j, m in enumerate(methods):
        xs, ys, err = [], [], [[], []]
        for i, t in enumerate(tasks):
            r = next(r for r in rows if r["task"] == t and r["method"] == m)
            xs.append(i + (j - (len(methods) - 1) / 2) * width)
            y = r["r_avg"] if math.isfinite(r["r_avg"]) else 0.0
            ys.append(y)
            err[0].append(max(0.0, y - r["mean_lo"]) if math.isfinite(r["mean_lo"]) else 0.0)
            err[1].append(max(0.0, r["mean_hi"] - y) if math.isfinite(r["mean_hi"]) else 0.0)
        ax.bar(xs, ys, width, yerr=err, capsize=3, label=paper_values.label(m))
    ax.set_xticks(range(len(tasks)), [paper_values.TASK_LABELS.get(t, t) for t in tasks])
    ax.set_xlabel("task")
    ax.set_ylabel("r_avg: " + Y_REWARD)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path, figures, title)


def plot_profile(path: str, mats: dict, title: str, figures: dict, reps: int,
                 seed: int) -> list[dict]:
    """Performance profiles of normalised scores; returns the profile table rows."""
    plt = _plt()
    norm = stats.normalise_minmax(mats)
    fig, ax = plt.subplots(figsize=SIZES["profile"])
    rows = []
    for m, x in norm.items():
        p = stats.profile_ci(x, TAUS, reps, seed)
        line, = ax.plot(p["tau"], p["value"], lw=1.5, label=paper_values.label(m))
        ax.fill_between(p["tau"], p["lo"], p["hi"], color=line.get_color(), alpha=0.15, lw=0)
        rows.append({"method": m, "label": paper_values.label(m),
                     **{f"tau={t:.2f}": float(v) for t, v in zip(p["tau"], p["value"],
                                                                 strict=True)
                        if round(t * 4) == t * 4}})
    ax.set_xlabel("normalised score τ (per-seed r_avg, min-max per task)")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path, figures, title)
    return rows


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


def plot_sensitivity(path: str, rows: list[dict], title: str, figures: dict) -> None:
    """Fig. 7: r_avg vs K, lr and dropout (one line per task, 95% CI error bars)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=SIZES["fig7"])
    names = {"K": "ensemble size K (critics)", "lr": "learning rate lr (actor = critic)",
             "dropout": "dropout probability d_p"}
    for ax, (param, xlabel) in zip(axes, names.items(), strict=True):
        for task in dict.fromkeys(r["task"] for r in rows):
            sel = [r for r in rows if r["task"] == task and r["parameter"] == param]
            if not sel:
                continue
            xs = np.array([r["value"] for r in sel])
            ys = np.array([r["r_avg"] for r in sel])
            lo = np.array([r["mean_lo"] for r in sel])
            hi = np.array([r["mean_hi"] for r in sel])
            ax.errorbar(xs, ys, yerr=[np.maximum(ys - lo, 0), np.maximum(hi - ys, 0)],
                        marker="o", capsize=3, label=paper_values.TASK_LABELS.get(task, task))
        if param == "lr":
            ax.set_xscale("log")
            ax.minorticks_off()
        ax.set_xlabel(xlabel)
        ax.set_ylabel("r_avg: reward per step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path, figures, title)


# ------------------------------------------------------------------------------ Fig. 5
def gather_states(env, learner, lstate, key, episodes: int):
    """Play `episodes` greedy episodes; returns (obs [T, E, N, D], actions [T, E, N])."""
    from c2e_jax.evaluate import rollout

    trace = rollout(env, learner, lstate, key, episodes, explore=False)
    return trace["obs"], trace["actions"]


def ensemble_q(tr, lstate, obs, actions):
    """Every member's Q-values of every agent's actions on a batch: obs [B, N, D], actions
    [B, N] -> q_all [K, N, B, A] (the C2E learner's `fused_ensemble` with the update's
    critic input: batch-normalised [o; one-hot a])."""
    import jax
    import jax.numpy as jnp

    from c2e_jax.nets.attention import critic_inputs, fused_ensemble

    spec, lcfg = tr.spec, tr.lcfg
    params = lstate.critic_params
    dt = params["enc_sa_kernel"].dtype
    o = jnp.swapaxes(jnp.asarray(obs, dt), 0, 1)                          # [N, B, D]
    a = jax.nn.one_hot(jnp.swapaxes(jnp.asarray(actions), 0, 1), spec.max_action_dim, dtype=dt)
    x = critic_inputs(o, a, spec, lcfg.norm_eps)
    q, _, _ = fused_ensemble(params, x, spec, lcfg.attention_heads, lcfg.leaky_slope)
    return q


def ensemble_diagnostics(run_dir: str, agent: int = 0, n_states: int = 1024, seed: int = 0,
                         index: int = 0) -> dict:
    """Fig. 5 (a, b) of a trained attention-ensemble run: on a fixed batch of `n_states`
    states gathered by the greedy policies of run `index` (evaluation seed `seed`): the K
    members' Q over agent `agent`'s actions at one state (the middle step of episode 0), and
    the K x K correlation between members' Q over every (state, action) pair of that agent.
    Raises ValueError for a learner without attention critics."""
    import jax

    from c2e_jax.evaluate import load_run

    tr, state, step = load_run(run_dir)
    ls = jax.tree.map(lambda x: x[index], state.runs.learner)
    params = getattr(ls, "critic_params", None)
    if not isinstance(params, dict) or "enc_sa_kernel" not in params:
        raise ValueError(f"{run_dir}: the learner has no attention-critic ensemble")
    T = int(tr.env.episode_length)
    episodes = max(1, -(-n_states // T))
    o, a = jax.jit(lambda k: gather_states(tr.env, tr.learner, ls, k, episodes))(
        jax.random.PRNGKey(seed))
    o = np.asarray(o).reshape((-1,) + o.shape[2:])[:n_states]          # [B, N, D], t-major
    a = np.asarray(a).reshape((-1,) + a.shape[2:])[:n_states]
    q = np.asarray(jax.jit(lambda ob, ac: ensemble_q(tr, ls, ob, ac))(o, a))   # [K, N, B, A]
    n_act = int(tr.spec.action_dims[agent])
    b0 = min((T // 2) * episodes, o.shape[0] - 1)
    qa = q[:, agent, :, :n_act]                                          # [K, B, A_i]
    flat = qa.reshape(qa.shape[0], -1)
    corr = np.corrcoef(flat) if flat.shape[0] > 1 else np.ones((1, 1))
    return {"run": run_dir, "checkpoint": int(step), "episode": int(step) * tr.cfg.n_envs,
            "index": index, "agent": agent, "agent_name": tr.env.agent_names[agent],
            "ensemble_size": int(q.shape[0]), "n_states": int(o.shape[0]),
            "state_index": int(b0), "actions": [f"a{j}" for j in range(n_act)],
            "q_state": qa[:, b0].tolist(), "corr": np.atleast_2d(corr).tolist(),
            "member_std_mean": float(q[..., :n_act].std(axis=0).mean())}


def _relative_to(out: str, msg: str) -> str:
    """`msg` with the campaign directory's absolute path written as DIR (for report.md)."""
    return msg.replace(os.path.abspath(out), "DIR")


def _cached(cell_dir: str, name: str, eval_seed: int) -> dict | None:
    """``cell_dir/name`` when it was computed at the cell's final episode with the
    evaluation seed `eval_seed`, else None."""
    summ = outputs.read_json(os.path.join(cell_dir, "summary.json"))
    cached = outputs.read_json(os.path.join(cell_dir, name))
    if (cached and summ and cached.get("episode") == summ.get("episodes_done")
            and cached.get("eval_seed") == eval_seed):
        return cached
    return None


def fig5_for_cell(run_dir: str, source: str = "", **kw) -> dict:
    """``run_dir/fig5.json``: cached diagnostics (recomputed when the run has moved on),
    computed from the checkpoint of `source` (a stand-in shard, `stand_ins`) or else of
    `run_dir`; {"skipped": reason} for cells without an attention ensemble or a checkpoint."""
    cached = _cached(run_dir, "fig5.json", kw.get("seed", 0))
    if cached:
        return cached
    from c2e_jax.train.checkpoint import CheckpointError

    try:
        res = ensemble_diagnostics(source or run_dir, **kw)
    except (ValueError, ConfigError, CheckpointError) as e:
        return {"skipped": str(e)}
    res["eval_seed"] = kw.get("seed", 0)
    outputs.write_json(os.path.join(run_dir, "fig5.json"), res)
    return res


def stand_ins(cells: dict[str, CellData], checkpoints: list[str]) -> dict[str, str]:
    """{cell key: run dir} for the C2E cells without a checkpoint of their own: the first of
    `checkpoints` that is one of the cell's shards (same env, algo and learner config, its
    seeds among the cell's, as many episodes done). ConfigError (one line) for an entry that
    has no checkpoint or matches no such cell."""
    from c2e_jax.train.checkpoint import steps

    found: dict[str, str] = {}
    picked = (_pick_c2e(cells, t) for t in dict.fromkeys(c.task for c in cells.values()))
    targets = [c for c in picked if c is not None and c.status == "done"
               and not steps(c.dir)]
    for d in checkpoints:
        if not steps(d):
            raise ConfigError(f"checkpoints: {d!r} has no checkpoints/ (accepted: run "
                              "directories written by c2e_jax.train with ckpt_every > 0)")
        cfg = outputs.read_json(os.path.join(d, "config.json")) or {}
        summ = outputs.read_json(os.path.join(d, "summary.json")) or {}
        t = cfg.get("train", {})
        seeds = set(range(int(t.get("seed", 0)), int(t.get("seed", 0)) + int(t.get("seeds", 0))))
        match = None
        for c in targets:
            ccfg = outputs.read_json(os.path.join(c.dir, "config.json")) or {}
            ct = ccfg.get("train", {})
            cseeds = {int(r["seed"]) for r in c.rows}
            if (t.get("env") == ct.get("env") and t.get("algo") == ct.get("algo")
                    and cfg.get("learner") == ccfg.get("learner") and seeds and seeds <= cseeds
                    and summ.get("episodes_done") == c.episodes):
                match = c
                break
        if match is None:
            raise ConfigError(
                f"checkpoints: {d!r} is not a shard of any C2E cell without a checkpoint of "
                "this campaign (same env, algo and learner, seeds among the cell's, as many "
                "episodes); cells: " + (", ".join(c.key for c in targets) or "none"))
        found.setdefault(match.key, d)
    return found


def plot_fig5(path: str, diag: dict, c: CellData, title: str, figures: dict, reps: int,
              seed: int) -> None:
    """(a) member x action Q heat map, (b) member correlation, (c) ensemble std of Q."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=SIZES["fig5"])
    q = np.asarray(diag["q_state"])
    k = q.shape[0]
    members = [f"Q{j + 1}" for j in range(k)]
    im = axes[0].imshow(q, cmap="viridis", aspect="auto")
    axes[0].set_xticks(range(q.shape[1]), diag["actions"])
    axes[0].set_yticks(range(k), members)
    axes[0].set_xlabel(f"action of {diag['agent_name']}")
    axes[0].set_ylabel("ensemble member")
    axes[0].set_title(f"(a) Q at state {diag['state_index']} (episode {diag['episode']})",
                      fontsize=9)
    fig.colorbar(im, ax=axes[0], label="Q-value (standardised reward units)")
    corr = np.asarray(diag["corr"])
    im = axes[1].imshow(corr, cmap="coolwarm", vmin=-1, vmax=1)
    axes[1].set_xticks(range(k), members)
    axes[1].set_yticks(range(k), members)
    axes[1].set_xlabel("ensemble member")
    axes[1].set_ylabel("ensemble member")
    axes[1].set_title(f"(b) correlation over {diag['n_states']} states x actions", fontsize=9)
    fig.colorbar(im, ax=axes[1], label="Pearson correlation")
    ok = [r for r in c.rows if math.isfinite(r.get("q_ensemble_std", math.nan))]
    if ok:
        sub = dataclasses.replace(c, rows=ok)
        ep, ys = _seed_curves(sub, column="q_ensemble_std")
        m, lo, hi = stats.curve_band(ys, reps=min(reps, 1000), seed=seed)
        axes[2].plot(ep, m, lw=1.5, marker="o" if len(ep) < 10 else None)
        axes[2].fill_between(ep, lo, hi, alpha=0.2, lw=0)
    axes[2].set_xlabel(f"{X_EPISODES} (count)")
    axes[2].set_ylabel("ensemble std of Q (mean over agents, batch)")
    axes[2].set_title("(c) q_ensemble_std over training, mean ± 95% CI", fontsize=9)
    axes[2].grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path, figures, title)


# ----------------------------------------------------------------------------- report
def _pick_c2e(cells: dict[str, CellData], task: str) -> CellData | None:
    c = cells.get(f"{task}/c2e")
    return c if c is not None and c.status != "missing" else None


DOCS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs")


def _doc_link(out: str, name: str) -> str:
    """Markdown link from DIR/report.md to the repository's docs/NAME, relative to DIR, so
    that it resolves wherever the report lives (runs/..., docs/results/..., /tmp/...); plain
    text where the docs are not beside the package (an installed wheel)."""
    target = os.path.join(DOCS_DIR, name)
    if not os.path.isfile(target):
        return f"`docs/{name}`"
    rel = os.path.relpath(target, start=os.path.abspath(out)).replace(os.sep, "/")
    return f"[docs/{name}]({rel})"


def _figure_md(name: str, figures: dict) -> str:
    f = figures[name]
    return f"![{f['title']}](report/{name})  \n*{f['title']}* ({f['width']} x {f['height']} px)"


def build(out: str, gif: bool = True, fig5: bool = True, reps: int = stats.REPS,
          seed: int = 0, eval_episodes: int = 12, checkpoints: list[str] | None = None) -> dict:
    """Write DIR/report.md and DIR/report/*; returns {tables: {name: rows}, figures, ...}.
    `checkpoints`: run dirs standing in for checkpoint-less C2E cells (`stand_ins`)."""
    man = load_campaign(out)
    cells = load_cells(out, man)
    sources = stand_ins(cells, list(checkpoints or []))
    rep = os.path.join(out, "report")
    os.makedirs(rep, exist_ok=True)
    figures: dict = {}
    tables: dict[str, list[dict]] = {}
    md = [f"# Campaign report: {out}", "",
          f"Budget of the last command: `{man.get('budget')}`. Experiments: "
          + ", ".join(f"`{e}`" for e in man["experiments"]) + ". Every statistic is "
          "recomputed from the cells' `metrics.csv`: r_avg = mean `reward_per_step` over the "
          "final 10% of logged episodes, r_std = std over seeds of the per-seed r_avg, "
          "r_std within = mean over seeds of the std over those episodes, #Ep = median over "
          "seeds of the first episode reaching 90% of the run's improvement "
          f"({_doc_link(out, 'metrics.md')}). IQM = interquartile mean over seeds; CIs "
          f"are stratified-bootstrap 95% percentile intervals ({reps} replicates, seed "
          f"{seed}). Rewards are **per step**, averaged over agents; episodes are counted as "
          f"MAAC does. How to read it: {_doc_link(out, 'experiments.md')}.", ""]
    for name, e in man["experiments"].items():
        if e.get("not_registered"):
            md.append(f"- `{name}`: not registered when it ran, so not trained: "
                      + ", ".join(f"`{a}`" for a in e["not_registered"]))
    # ---- cells
    crow = []
    for c in cells.values():
        crow.append({"cell": c.key, "algo": c.algo, "status": c.status, "seeds": c.seeds,
                     "episodes": c.episodes, "planned": c.planned,
                     "wall_h": (c.saved or {}).get("wall_s", math.nan) / 3600.0,
                     "experiments": ",".join(c.experiments)})
    ccols = ["cell", "algo", "status", "seeds", "episodes", "planned", "wall_h", "experiments"]
    save_table(rep, "cells", crow, ccols, "Cells of the campaign")
    tables["cells"] = crow
    md += ["", "## Cells", "", *_md_plain(crow, ccols)]
    # ---- Table 2 / Table 3 / Fig. 6 tables
    shortfalls = []
    for exp, table, title in (("table2", "table2", "Table 2: all methods"),
                              ("table3", "table3", "Table 3: target variants"),
                              ("fig6", "table2", "Fig. 6 ablations (Table 2 rows)")):
        if exp not in man["experiments"]:
            continue
        rows = method_table(cells, man, exp, table, reps, seed)
        tables[exp] = rows
        save_table(rep, exp, rows, TABLE_COLS, title, TABLE_TEX_COLS)
        md += ["", f"## {title}", "", f"Files: `report/{exp}.csv`, `report/{exp}.tex`. "
               "`vs paper`: our r_avg against the paper's r_avg ± r_std.",
               *_md_method_table(rows)]
        shortfalls += [dict(r, table=exp) for r in rows if r["band"] == "below"]
    # ---- curves per task
    algo_exps = [e for e in ("table2", "table3", "fig6") if e in man["experiments"]]
    fig_md = []
    for task in dict.fromkeys(t for e in algo_exps for t in man["experiments"][e]["tasks"]):
        tl = paper_values.TASK_LABELS.get(task, task)
        for exp, stem, what in (("table2", "fig3", "all methods (Fig. 3)"),
                                ("fig6", "fig6", "ablations (Fig. 6)"),
                                ("table3", "table3_curves", "target variants (Table 3)")):
            if exp not in man["experiments"] or task not in man["experiments"][exp]["tasks"]:
                continue
            found = _algo_cells(cells, exp)
            groups = {paper_values.label(m): found[(task, m)]
                      for m in man["experiments"][exp]["algos"] if (task, m) in found}
            if not any(g.rows for g in groups.values()):
                continue
            name = f"{stem}_{task}.png"
            plot_curves(os.path.join(rep, name), groups,
                        f"{tl}: {what}, mean ± 95% CI over seeds", figures, reps, seed)
            fig_md.append(_figure_md(name, figures))
            if exp == "table2":
                name = f"fig4_{task}.png"
                plot_panels(os.path.join(rep, name), groups,
                            f"{tl}: per method, mean ± std over seeds (Fig. 4)", figures)
                fig_md.append(_figure_md(name, figures))
    if "table3" in tables:
        plot_bars(os.path.join(rep, "table3_bars.png"), tables["table3"],
                  "Table 3: r_avg per task, mean over seeds ± 95% CI", figures)
        fig_md.append(_figure_md("table3_bars.png", figures))
    # ---- robust aggregates over tasks
    methods = list(dict.fromkeys(m for e in algo_exps for m in man["experiments"][e]["algos"]))
    all_tasks = list(dict.fromkeys(t for e in algo_exps for t in man["experiments"][e]["tasks"]))
    mats, used = score_matrices(cells, methods, all_tasks)
    if mats:
        rrows = robust_rows(mats, reps, seed)
        tables["robust"] = rrows
        save_table(rep, "robust", rrows, ROBUST_COLS, "Normalised scores over tasks")
        prow = plot_profile(os.path.join(rep, "profile.png"), mats,
                            "Performance profiles over " + ", ".join(used), figures, reps, seed)
        tables["profile"] = prow
        pcols = list(prow[0])
        save_table(rep, "profile", prow, pcols, "Performance profile values")
        fig_md.append(_figure_md("profile.png", figures))
        md += ["", "## Robust aggregates over tasks", "",
               f"Scores: per-seed r_avg on {', '.join(used)} (the tasks where every method "
               "has a cell with the same number of seeds), min-max normalised per task over "
               "every run of every method (0 = the campaign's worst run on that task, 1 = its "
               "best). `poi`: probability of improvement P(C2E-MARL > method) (Mann-Whitney, "
               "ties count 1/2, averaged over tasks) with its stratified-bootstrap CI.",
               "", *_md_plain(rrows, ROBUST_COLS), "",
               "Performance profile (fraction of runs with normalised score > τ):", "",
               *_md_plain(prow, pcols)]
    # ---- Fig. 7
    srows = sensitivity_rows(cells, man, reps, seed)
    if srows:
        scols = ["task", "parameter", "value", "cell", "seeds", "r_avg", "r_std", "iqm",
                 "mean_lo", "mean_hi"]
        tables["fig7"] = srows
        save_table(rep, "fig7", srows, scols, "Sensitivity (Fig. 7)")
        plot_sensitivity(os.path.join(rep, "fig7.png"), srows,
                         "Fig. 7: r_avg (final 10%) vs K, lr, dropout; 95% CI over seeds",
                         figures)
        fig_md.append(_figure_md("fig7.png", figures))
        md += ["", "## Sensitivity (Fig. 7)", "", *_md_plain(srows, scols)]
    # ---- Fig. 5 and GIFs of the C2E cells
    tasks_all = list(dict.fromkeys(c.task for c in cells.values()))
    evals, skipped = [], []
    borrowed: dict[str, str] = {}  # cell key -> the shard its Fig. 5 / GIF came from
    for task in tasks_all:
        c = _pick_c2e(cells, task)
        if c is None:
            continue
        tl = paper_values.TASK_LABELS.get(task, task)
        src = sources.get(c.key, "")
        if fig5:
            diag = fig5_for_cell(c.dir, source=src, seed=seed)
            if "skipped" in diag:
                skipped.append(f"{tl}: no Fig. 5 diagnostics of {c.key} "
                               f"({_relative_to(out, diag['skipped'])})")
            else:
                if os.path.abspath(diag["run"]) != os.path.abspath(c.dir):
                    borrowed[c.key] = diag["run"]
                name = f"fig5_{task}.png"
                plot_fig5(os.path.join(rep, name), diag, c,
                          f"{tl}: ensemble diagnostics of C2E-MARL (Fig. 5)", figures, reps,
                          seed)
                fig_md.append(_figure_md(name, figures))
        if gif:
            from c2e_jax.evaluate import evaluate
            from c2e_jax.train.checkpoint import CheckpointError

            g = os.path.join(rep, f"c2e_{task}.gif")
            res = _cached(c.dir, "evaluation.json", seed)
            if not (res and res.get("episodes") == eval_episodes and os.path.isfile(g)):
                try:
                    res = evaluate(src or c.dir, episodes=eval_episodes, seed=seed, gif=g)
                except (CheckpointError, ConfigError) as e:  # copied without checkpoints/
                    skipped.append(f"{tl}: no GIF or offline evaluation of {c.key} "
                                   f"({_relative_to(out, str(e))})")
                    continue
                run_cfg = outputs.read_json(os.path.join(src or c.dir, "config.json")) or {}
                res["train_seed"] = int(run_cfg.get("train", {}).get("seed", 0))  # of run 0
                res["eval_seed"] = seed
                outputs.write_json(os.path.join(c.dir, "evaluation.json"), res)
            if os.path.abspath(res["run"]) != os.path.abspath(c.dir):
                borrowed.setdefault(c.key, res["run"])
            evals.append({"task": task, "cell": c.key, "episode": res["episode"],
                          "run": _relative_to(out, res["run"]), "seed": res["train_seed"],
                          "greedy": res["greedy_reward_per_step"],
                          "stochastic": res["stochastic_reward_per_step"],
                          "gif": f"report/c2e_{task}.gif"})
            fig_md.append(f"![{tl}: one greedy C2E-MARL episode](report/c2e_{task}.gif)")
    if evals:
        ecols = ["task", "cell", "episode", "run", "seed", "greedy", "stochastic", "gif"]
        tables["evaluation"] = evals
        save_table(rep, "evaluation", evals, ecols, "Offline evaluation of C2E-MARL")
        md += ["", "## Offline evaluation of the C2E-MARL policies", "",
               f"Reward per step over {eval_episodes} episodes per mode (run 0 of the run "
               "directory `run`, whose seed is `seed`).", "",
               *_md_plain(evals, ecols)]
    if borrowed:
        md += ["", "## Checkpoints from seed shards", "",
               "These cells have no checkpoint of their own (merged from seed shards); Fig. 5 "
               "(a, b) and the GIF come from run 0 of the shard named, given once with "
               "`checkpoints=` and cached in the cell (`fig5.json`, `evaluation.json`):", "",
               *(f"- {k}: `{_relative_to(out, v)}`" for k, v in borrowed.items())]
    if skipped:
        md += ["", "## Skipped", "", *(f"- {x}" for x in skipped)]
    # ---- against the paper
    md += ["", "## Against the paper", ""]
    if shortfalls:
        for r in shortfalls:
            md.append(f"- {paper_values.TASK_LABELS.get(r['task'], r['task'])}, {r['label']} "
                      f"({r['table']}): r_avg **{r['r_avg']:.4f}** (ours, {r['seeds']} seeds, "
                      f"{r['episodes']:,} episodes) vs the paper's {r['paper_r_avg']:.2f} ± "
                      f"{r['paper_r_std']:.2f}: **not reached**")
    else:
        md.append("- Every cell with a paper value is inside or above the paper's ± band.")
    md += ["", "## Figures", ""] + [x + "\n" for x in fig_md]
    # ---- marl-eval export
    from experiments import export

    data = export.from_cells([c for c in cells.values() if c.name == c.algo and c.rows])
    if data:
        export.write(os.path.join(rep, "marl_eval.json"), data)
        md += ["", "marl-eval JSON (`experiments.export`): `report/marl_eval.json`."]
    outputs.write_json(os.path.join(rep, "figures.json"), figures)
    with open(os.path.join(out, "report.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    return {"tables": tables, "figures": figures, "report": os.path.join(out, "report.md")}


def _parse(argv: list[str]) -> tuple[str, dict]:
    from c2e_jax.train.cli import parse_fields

    if not argv or "=" in argv[0]:
        raise ConfigError("DIR: missing (the campaign's out= directory)")
    opts = parse_fields(argv[1:], FIELDS)
    if opts["reps"] < 10:
        raise ConfigError(f"reps={opts['reps']}: must be >= 10")
    if opts["eval_episodes"] < 1:
        raise ConfigError(f"eval_episodes={opts['eval_episodes']}: must be >= 1")
    return argv[0], opts


def main(argv: list[str] | None = None) -> int:
    from c2e_jax.train.checkpoint import CheckpointError

    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or any(a in ("-h", "--help", "help") for a in argv):
        print(__doc__)
        for k, (_tp, d, h) in FIELDS.items():
            print(f"  {k:<14} = {d!r:<6} {h}")
        return 0
    try:
        out, opts = _parse(argv)
        res = build(out, **opts)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(headline(res))
    print(f"report: {res['report']}")
    return 0


def headline(res: dict) -> str:
    """The report's headline as plain text: per task and method, ours (r_avg ± r_std over
    seeds, seeds x episodes) beside the paper's value and where ours falls against its
    band; the cells when no Table 2 row exists."""
    rows = res["tables"].get("table2") or []
    if not rows:
        cells = res["tables"].get("cells") or []
        return "\n".join(f"{c['cell']:<28} {c['status']:<8} {c['seeds']} seeds x "
                         f"{c['episodes']:,} episodes" for c in cells)

    def num(v, fmt="{:+.3f}"):
        return fmt.format(v) if isinstance(v, int | float) and v == v else "-"

    out = [f"{'task':<12} {'method':<20} {'ours r_avg ± r_std':<18} {'seeds x ep':<11} "
           f"{'paper':<14} vs paper"]
    for r in rows:
        ours = (f"{num(r.get('r_avg'))} ± {num(r.get('r_std'), '{:.3f}')}"
                if r.get("status") == "done" else r.get("status", "-"))
        paper = (f"{num(r.get('paper_r_avg'), '{:+.2f}')} ± "
                 f"{num(r.get('paper_r_std'), '{:.2f}')}"
                 if r.get("paper_r_avg") is not None else "-")
        runs = f"{r.get('seeds', '-')} x {r.get('episodes', 0):,}"
        out.append(f"{r['task']:<12} {r['label']:<20} {ours:<18} {runs:<11} {paper:<14} "
                   f"{r.get('band') or '-'}")
    return "\n".join(out)


if __name__ == "__main__":
    raise SystemExit(main())
