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
The first one matching a C2E cell stands in for it (where none is given for a cell, its own
shards from ``experiments.run shards=true``, ``DIR/shards/<task>/<name>/s<S>``, are looked
up by themselves); its diagnostics are cached in the cell as
``fig5.json`` and ``evaluation.json`` (beside the GIF under ``report/``), so later reports
keep them without the shard.

Every statistic is recomputed from the cells' metrics.csv (`experiments.stats`), so the
report of an interrupted-and-resumed campaign equals that of an uninterrupted one.

This module is the page and its CLI; the pieces live beside it: `experiments.cells`
(loading a campaign), `experiments.tables` (rows and every table writer),
`experiments.figures` (every plot) and `c2e_jax.algos.c2e.diagnostics` (Fig. 5's ensemble
diagnostics, which read the C2E learner's parameters).
"""

from __future__ import annotations

import math
import os
import sys

from c2e_jax.algos.c2e.diagnostics import (
    ensemble_diagnostics,
)
from c2e_jax.train import outputs
from c2e_jax.train.config import ConfigError
from experiments import paper_values, stats
from experiments.cells import (
    CellData,
    _algo_cells,
    load_campaign,
    load_cells,
)
from experiments.figures import (
    plot_bars,
    plot_curves,
    plot_fig5,
    plot_panels,
    plot_profile,
    plot_sensitivity,
)
from experiments.tables import (
    ROBUST_COLS,
    TABLE_COLS,
    TABLE_TEX_COLS,
    _md_method_table,
    _md_plain,
    method_table,
    robust_rows,
    save_table,
    score_matrices,
    sensitivity_rows,
)

FIELDS = {
    "gif": (bool, True, "render a GIF of one greedy C2E episode per task"),
    "fig5": (bool, True, "compute the Fig. 5 ensemble diagnostics of the C2E cells"),
    "reps": (int, stats.REPS, "bootstrap replicates of every CI"),
    "seed": (int, 0, "seed of the bootstrap and of the evaluation episodes"),
    "eval_episodes": (int, 12, "evaluation episodes per policy mode for the GIF task"),
    "checkpoints": (list[str], [], "run dirs with checkpoints standing in for merged C2E "
                    "cells (their own seed shards) for Fig. 5 and the GIF"),
}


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


def campaign_shards(out: str, cells: dict[str, CellData]) -> dict[str, str]:
    """{cell key: run dir} for the checkpoint-less C2E cells whose own shards, written by
    ``experiments.run shards=true`` under ``out/shards/<task>/<name>/s<S>``, still hold
    checkpoints: the first shard (by seed) that `stand_ins` accepts."""
    found: dict[str, str] = {}
    for c in cells.values():
        root = os.path.join(out, "shards", c.task, c.name)
        if not os.path.isdir(root):
            continue
        shards = sorted((d for d in os.listdir(root) if d[:1] == "s" and d[1:].isdigit()),
                        key=lambda d: int(d[1:]))
        for d in (os.path.join(root, n) for n in shards):
            try:  # refused: no checkpoints, or not a shard of a checkpoint-less C2E cell
                match = stand_ins(cells, [d])
            except ConfigError:
                continue
            if c.key in match:
                found[c.key] = d
                break
    return found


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
    for key, d in campaign_shards(out, cells).items():
        sources.setdefault(key, d)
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
