"""`make sweep`: C2E-MARL and its three ablations x seeds on one task, one combined report.

    python -m experiments.sweep env=co_comm episodes=3000 seeds=5 out=runs/sweep_co_comm \
        [algos=[c2e,c2e_no_en,c2e_no_cl,c2e_no_en_cl]] [any other c2e_jax.train key=value]

Each variant is its own compiled program (K and the InfoNCE branch are structural), run
one after the other with its seeds vmapped, into ``OUT/<algo>/``. A variant whose run
directory already finished is reused; an interrupted one is resumed. Writes
``OUT/table.md``, ``OUT/table.csv`` (r_avg, r_std over seeds, r_std within seeds, #Ep,
wall time; the reward at given episodes, the area under the curve, episodes and wall seconds
to reward thresholds: `curve_stats`) and ``OUT/curves.png`` (all variants, mean +- std over
seeds). ``python -m experiments.sweep report=DIR [algos=[...]] [at=[1000,2000,3000]]
[thresholds=[-0.45,-0.35,-0.3]] [window=300] [ref=[RUN_DIR,...]] [seeds=[0,1,2]]
[metrics=[critic_loss,...]] [bins=300]`` only
(re)writes the report of finished run directories ``DIR/<algo>/`` (also a campaign's
``CAMPAIGN/<task>/``); ``ref=`` adds finished runs from elsewhere as rows labelled
``<parent>/<name>``, and ``seeds=`` restricts every run to the same seeds (all statistics
recomputed over them), for a comparison at matched seeds; ``metrics=[critic_loss,...]`` adds
the mean of those metrics.csv columns over the final 10% of episodes (r_avg's rows);
``bins=N`` also writes ``DIR/bins.md`` and ``DIR/bins.csv``: the reward and each ``metrics=``
column per N-episode bin, mean +- std over seeds (`bin_means`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys

import numpy as np

from c2e_jax import algos
from c2e_jax.train import outputs
from c2e_jax.train.checkpoint import CheckpointError
from c2e_jax.train.config import ConfigError

DEFAULT_ALGOS = ("c2e", "c2e_no_en", "c2e_no_cl", "c2e_no_en_cl")
DEFAULT_AT = (1000, 2000, 3000)
DEFAULT_THRESHOLDS = (-0.45, -0.35, -0.30)
DEFAULT_WINDOW = 300
_ID_COLS = ("seed", "point", "episode")


def curve_stats(curves: list[tuple[np.ndarray, np.ndarray, np.ndarray]], at=DEFAULT_AT,
                thresholds=DEFAULT_THRESHOLDS, window: int = DEFAULT_WINDOW) -> dict:
    """Learning-curve statistics of one algorithm over its seeds (issue 9's table).

    curves: per seed (episode [n] int, reward_per_step [n], wall_s [n]), rows in episode
    order, one row per iteration (``episode`` = episodes done after it). Returns
      ``r_at``: {e: (mean, std over seeds)} of each seed's mean reward over the rows whose
        episode lies in (e - window, e], for every e in ``at`` the runs reached (else absent);
      ``auc``: (mean, std over seeds) of each seed's mean reward over all its rows, i.e. the
        area under the curve divided by its length (rows are equally spaced in episodes);
      ``ep_to``: {thr: episodes} the first row end at which the mean-over-seeds curve,
        smoothed by a trailing mean over ``window`` episodes, is >= thr (None if never);
      ``wall_to``: {thr: seconds} the mean over seeds of ``wall_s`` at that row.
    Seeds must share their episode grid (one vmapped program: they do).
    """
    eps = curves[0][0]
    for ep, _, _ in curves:
        if len(ep) != len(eps) or not np.array_equal(ep, eps):
            raise ValueError("curve_stats: the seeds' episode grids differ")
    rew = np.stack([c[1] for c in curves])            # [S, n]
    wall = np.stack([c[2] for c in curves])
    out = {"r_at": {}, "ep_to": {}, "wall_to": {}}
    for e in at:
        sel = (eps > e - window) & (eps <= e)
        if eps[-1] >= e and sel.any():
            per_seed = rew[:, sel].mean(axis=1)
            out["r_at"][e] = (float(per_seed.mean()), float(per_seed.std()))
    per_seed_auc = rew.mean(axis=1)
    out["auc"] = (float(per_seed_auc.mean()), float(per_seed_auc.std()))
    mean_curve = rew.mean(axis=0)
    step = float(eps[1] - eps[0]) if len(eps) > 1 else float(window)
    k = max(1, int(round(window / step)))
    smooth = np.array([mean_curve[max(0, j - k + 1):j + 1].mean() for j in range(len(eps))])
    for thr in thresholds:
        hit = np.nonzero(smooth[k - 1:] >= thr)[0] if len(eps) >= k else np.array([], int)
        j = int(hit[0]) + k - 1 if len(hit) else None
        out["ep_to"][thr] = None if j is None else int(eps[j])
        out["wall_to"][thr] = None if j is None else float(wall[:, j].mean())
    return out


def bin_means(seed_rows: dict[int, list[dict]], name: str, width: int) -> list[dict]:
    """Per ``width``-episode bin (lo, hi] = (0, width], (width, 2 width], ...: the mean over
    seeds of each seed's mean of metrics.csv column ``name`` over its rows with lo < episode
    <= hi. Only complete bins (every seed reached hi) are given; NaN or absent values are
    skipped, and a seed with none in a bin does not count there (NaN if no seed has any).
    seed_rows: per seed, its rows (one sweep point). Returns [{lo, hi, mean, std, n_seeds}]."""
    last = min(max(r["episode"] for r in sel) for sel in seed_rows.values())
    out = []
    for lo in range(0, int(last) - width + 1, width):
        hi = lo + width
        per_seed = []
        for sel in seed_rows.values():
            vals = [r.get(name) for r in sel if lo < r["episode"] <= hi]
            vals = [float(v) for v in vals if isinstance(v, (int, float)) and not math.isnan(v)]
            if vals:
                per_seed.append(float(np.mean(vals)))
        out.append({"lo": lo, "hi": hi, "n_seeds": len(per_seed),
                    "mean": float(np.mean(per_seed)) if per_seed else math.nan,
                    "std": float(np.std(per_seed)) if per_seed else math.nan})
    return out


def _fmt(v, spec=".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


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


def final_means(seed_rows: dict[int, list[dict]], names) -> dict:
    """{name: mean over seeds of each seed's mean of metrics.csv column ``name`` over its
    final 10% of rows} (the rows of r_avg, `outputs.final_count`); NaN or absent values are
    skipped, and a column no seed has gives NaN. seed_rows: per seed, its rows in episode
    order (point 0 only)."""
    out = {}
    for name in names:
        per_seed = []
        for sel in seed_rows.values():
            vals = [r.get(name) for r in sel[-outputs.final_count(len(sel)):]]
            vals = [float(v) for v in vals if isinstance(v, (int, float)) and not math.isnan(v)]
            if vals:
                per_seed.append(float(np.mean(vals)))
        out[name] = float(np.mean(per_seed)) if per_seed else math.nan
    return out


def _entries(out: str, algos: list[str], refs=()) -> list[tuple[str, str]]:
    """(label, run dir) of every row of the table: ``OUT/<algo>`` labelled ``algo``, then
    each reference run directory labelled ``<parent>/<name>`` (e.g. ``sweep_co_comm/c2e``)."""
    ents = [(a, os.path.join(out, a)) for a in algos]
    for r in refs:
        r = os.path.normpath(r)
        ents.append(("/".join(r.split(os.sep)[-2:]), r))
    return ents


def report(out: str, algos: list[str], env: str, at=DEFAULT_AT,
           thresholds=DEFAULT_THRESHOLDS, window: int = DEFAULT_WINDOW, refs=(),
           seeds=None, metrics=(), bins=None) -> dict:
    """Write OUT/table.md, table.csv and curves.png for the finished runs OUT/<algo>/ and
    the reference runs ``refs`` (other finished run directories, for a side-by-side table).
    ``seeds``: only these seeds of every run (all the statistics, r_avg included, are then
    recomputed from metrics.csv over them, with `outputs.summarize`); None: each run's own
    seeds. ``metrics``: learner columns of metrics.csv (e.g. ``critic_loss``) to add, each
    as `final_means` over the rows of r_avg (column ``final.<name>``). A run with several
    sweep points (``sweep.*``) gives one row per point, labelled ``<name>[field=value]``
    (`outputs.point_label`); its wall s is the whole program's. ``bins``: an episode width;
    also write OUT/bins.md and bins.csv (`bin_means` of the reward and of ``metrics``)."""
    table, groups, binned = [], {}, []
    for run_label, d in _entries(out, algos, refs):
        s = json.load(open(os.path.join(d, "summary.json")))
        all_rows = outputs.read_csv(os.path.join(d, "metrics.csv"))
        points = [p.get("sweep", {}) for p in s.get("points", [{}])] or [{}]
        for p, point in enumerate(points):
            algo = run_label if len(points) == 1 else outputs.point_label(run_label, point)
            rows = [dict(r, point=0) for r in all_rows if r["point"] == p]
            row, groups[algo], seed_rows = _report_row(algo, d, s, rows, seeds, at, thresholds,
                                                       window, metrics)
            table.append(row)
            if bins:
                binned += [{"algo": algo, "column": name, **b}
                           for name in ("reward_per_step", *metrics)
                           for b in bin_means(seed_rows, name, bins)]
    _write_report(out, env, table, groups, at, thresholds, window, refs, seeds, metrics)
    if bins:
        _write_bins(out, env, binned, bins, seeds)
    return {"table": table, "bins": binned}


def _report_row(algo, d, s, rows, seeds, at, thresholds, window, metrics) -> tuple:
    """(row of the table, per-seed (episode, reward) curves, {seed: rows in episode order})
    from one point's ``rows`` of run directory ``d`` (``s``: its summary.json), relabelled
    as point 0."""
    have = sorted({r["seed"] for r in rows})
    if seeds is not None:
        lack = [sd for sd in seeds if sd not in have]
        if lack:
            raise ConfigError(f"seeds: {d} has no seed {lack[0]} (accepted: seeds every "
                              f"run has; this one has {have})")
    run_seeds = have if seeds is None else sorted(seeds)
    a = outputs.summarize(rows, run_seeds, [{}])["points"][0]["across_seeds"]
    curves = [outputs.curve(rows, sd, 0) for sd in run_seeds]
    seed_rows = {sd: sorted((r for r in rows if r["seed"] == sd), key=lambda r: r["episode"])
                 for sd in run_seeds}
    walls = [np.array([r.get("wall_s", math.nan) for r in sel], np.float64)
             for sel in seed_rows.values()]
    seed_curves = [(ep, rw, wl) for (ep, rw), wl in zip(curves, walls, strict=True)]
    cs = curve_stats(seed_curves, at, thresholds, window)
    row = {"algo": algo, "r_avg": a["r_avg"], "r_std": a["r_std"],
           "r_std_within": a["r_std_within"], "ep_converged": a["ep_converged"],
           "seeds": a["n_seeds"], "episodes": s["episodes_done"],
           "wall_s": round(s["wall_s"], 1), "auc": cs["auc"][0], "auc_std": cs["auc"][1]}
    for e in at:
        m, sd_ = cs["r_at"].get(e, (math.nan, math.nan))
        row[f"r_at_{e}"], row[f"r_at_{e}_std"] = m, sd_
    for thr in thresholds:
        row[f"ep_to_{thr:g}"] = cs["ep_to"][thr]
        row[f"wall_s_to_{thr:g}"] = cs["wall_to"][thr]
    for name, v in final_means(seed_rows, metrics).items():
        row[f"final.{name}"] = v
    return row, curves, seed_rows


def _write_report(out, env, table, groups, at, thresholds, window, refs, seeds, metrics):
    """table.csv, table.md and curves.png in ``out`` (and the table on stdout)."""
    cols = list(table[0])
    with open(os.path.join(out, "table.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(table)
    at_h = " | ".join(f"r @ {e}" for e in at)
    thr_h = " | ".join(f"ep (s) to {t:g}" for t in thresholds)
    lines = [f"# {env}: per-step reward by algorithm", "",
             "r_avg: mean over seeds of the mean reward_per_step over the final 10% of "
             "episodes; r_std: std over seeds; r_std_within: mean over seeds of the std over "
             "those episodes; #Ep: median first episode reaching 90% of the improvement "
             f"(docs/metrics.md). r @ e: mean ± std over seeds of the mean over episodes "
             f"(e - {window}, e]; AUC: mean ± std over seeds of the mean over all episodes; "
             f"ep (s) to thr: first episode at which the mean-over-seeds curve, averaged over "
             f"the trailing {window} episodes, reaches thr, with the wall seconds of the run "
             "at that point (`experiments.sweep.curve_stats`); wall s: the whole run's, all "
             "its seeds vmapped in one program."
             + ("" if seeds is None else
                f" Seeds {', '.join(map(str, sorted(seeds)))} of every run only.")
             + ("" if not refs else " Rows with a `/` are reference runs (their directory)."),
             "",
             f"| algo | r_avg | r_std | r_std_within | #Ep | seeds | episodes | wall s | {at_h} "
             f"| AUC | {thr_h} |" + "".join(f" {m} (final 10%) |" for m in metrics),
             "|---|---|---|---|---|---|---|---|"
             + "---|" * (len(at) + 1 + len(thresholds) + len(metrics))]
    for r in table:
        ep = "-" if r["ep_converged"] is None else f"{r['ep_converged']:.0f}"
        ats = " | ".join(f"{_fmt(r[f'r_at_{e}'])} ± {_fmt(r[f'r_at_{e}_std'])}"
                         if not math.isnan(r[f"r_at_{e}"]) else "-" for e in at)
        thrs = " | ".join(
            "-" if r[f"ep_to_{t:g}"] is None
            else f"{r[f'ep_to_{t:g}']} ({_fmt(r[f'wall_s_to_{t:g}'], '.0f')})"
            for t in thresholds)
        lines.append(f"| {r['algo']} | {r['r_avg']:.4f} | {r['r_std']:.4f} | "
                     f"{r['r_std_within']:.4f} | {ep} | {r['seeds']} | {r['episodes']} | "
                     f"{r['wall_s']} | {ats} | {r['auc']:.3f} ± {r['auc_std']:.3f} | {thrs} |"
                     + "".join(f" {_fmt(r[f'final.{m}'])} |" for m in metrics))
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    outputs.plot_curves(os.path.join(out, "curves.png"), groups,
                        title=f"{env}: per-step reward, mean ± std over seeds")
    print("\n".join(lines))


def _write_bins(out, env, binned, width, seeds):
    """bins.csv (one line per row, column and bin) and bins.md (a table per column: a line
    per row of the report, a cell per bin) in ``out``, from `bin_means`'s entries."""
    with open(os.path.join(out, "bins.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["algo", "column", "lo", "hi", "mean", "std",
                                          "n_seeds"])
        w.writeheader()
        w.writerows(binned)
    lines = [f"# {env}: per-{width}-episode bins", "",
             "Each cell: mean over seeds of each seed's mean over the rows with lo < episode "
             "<= hi (`experiments.sweep.bin_means`); std: over seeds. Complete bins only."
             + ("" if seeds is None else
                f" Seeds {', '.join(map(str, sorted(seeds)))} of every run only.")]
    for name in dict.fromkeys(b["column"] for b in binned):
        sel = [b for b in binned if b["column"] == name]
        edges = list(dict.fromkeys((b["lo"], b["hi"]) for b in sel))
        lines += ["", f"## {name}", "",
                  "| algo | " + " | ".join(f"{lo}-{hi}" for lo, hi in edges) + " |",
                  "|---|" + "---|" * len(edges)]
        for algo in dict.fromkeys(b["algo"] for b in sel):
            cell = {(b["lo"], b["hi"]): b for b in sel if b["algo"] == algo}
            lines.append(f"| {algo} | " + " | ".join(
                f"{_fmt(cell[e]['mean'])} ± {_fmt(cell[e]['std'])}" if e in cell else "-"
                for e in edges) + " |")
    with open(os.path.join(out, "bins.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def _floats(a: str) -> tuple[float, ...]:
    key, val = a.split("=", 1)
    try:
        return tuple(float(x) for x in val.strip("[]").split(",") if x.strip())
    except ValueError:
        raise ConfigError(
            f"{key}: expected a list of numbers like [1000,2000], got {val!r}") from None


def _paths(a: str) -> list[str]:
    return [x.strip() for x in a.split("=", 1)[1].strip("[]").split(",") if x.strip()]


def report_only(argv: list[str]) -> dict:
    """``report=DIR [algos=[...]] [ref=[RUN_DIR,...]] [seeds=[0,1,2]] [metrics=[...]]
    [at=[...]] [thresholds=[...]] [window=N] [bins=N]``: the report of the finished run directories
    DIR/<algo>/ (default: every such directory), with reference runs from elsewhere as extra
    rows, with ``seeds=`` the same seeds of every run, with ``metrics=`` learner columns."""
    out, chosen, at, thr, window = "", None, DEFAULT_AT, DEFAULT_THRESHOLDS, DEFAULT_WINDOW
    refs, seeds, metrics, bins = [], None, [], None
    for a in argv:
        if a.startswith("report="):
            out = a.split("=", 1)[1]
        elif a.startswith("algos="):
            chosen = _paths(a)
        elif a.startswith("ref="):
            refs = _paths(a)
        elif a.startswith("metrics="):
            metrics = _paths(a)
        elif a.startswith("seeds="):
            vals = _floats(a)
            if not vals or any(v != int(v) or v < 0 for v in vals):
                raise ConfigError(f"seeds: expected a list of seed indices >= 0 like "
                                  f"[0,1,2], got {a.split('=', 1)[1]!r}")
            seeds = sorted({int(v) for v in vals})
        elif a.startswith("at="):
            at = tuple(int(x) for x in _floats(a))
        elif a.startswith("thresholds="):
            thr = _floats(a)
        elif a.startswith("window="):
            (w,) = _floats(a) or (0,)
            window = int(w)
            if window < 1:
                raise ConfigError(f"window: must be an int >= 1 episodes, got {w}")
        elif a.startswith("bins="):
            vals = _floats(a)
            if len(vals) != 1 or vals[0] != int(vals[0]) or vals[0] < 1:
                raise ConfigError(f"bins: must be one int >= 1 (episodes per bin), got "
                                  f"{a.split('=', 1)[1]!r}")
            bins = int(vals[0])
        else:
            raise ConfigError(f"{a.split('=')[0]}: not accepted with report= (accepted: "
                              "report=, algos=, ref=, seeds=, metrics=, at=, thresholds=, "
                              "window=, bins=)")
    if not os.path.isdir(out):
        raise ConfigError(f"report: {out!r} is not a directory")
    found = sorted(x for x in os.listdir(out)
                   if os.path.exists(os.path.join(out, x, "summary.json")))
    chosen = found if chosen is None else chosen
    missing = [x for x in chosen if x not in found]
    if missing or not chosen:
        raise ConfigError(f"report: no finished run (summary.json) for {missing or 'any algo'} "
                          f"in {out}; found: {', '.join(found) or 'none'}")
    for r in refs:
        if not os.path.exists(os.path.join(r, "summary.json")):
            raise ConfigError(f"ref: {r!r} is not a finished run directory (no summary.json; "
                              "accepted: directories written by c2e_jax.train)")
    conf = json.load(open(os.path.join(out, chosen[0], "config.json")))
    env = conf.get("train", conf).get("env", "?")
    for _, d in _entries(out, chosen, refs):
        with open(os.path.join(d, "metrics.csv"), newline="") as f:
            cols = next(csv.reader(f), [])
        unknown = [m for m in metrics if m not in cols]
        if unknown:
            raise ConfigError(f"metrics: {unknown[0]!r} is not a column of {d}/metrics.csv "
                              f"(accepted: {', '.join(c for c in cols if c not in _ID_COLS)})")
    return report(out, chosen, env, at, thr, window, refs, seeds, metrics, bins)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(__doc__)
        return 0
    try:
        if any(a.startswith("report=") for a in argv):
            report_only(argv)
        else:
            run(argv)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
