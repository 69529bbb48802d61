"""The report's figures (fixed sizes, `figures.json`): learning curves (Fig. 3), per-method
panels (Fig. 4), bars, the performance profile, sensitivity (Fig. 7) and the ensemble
diagnostics (Fig. 5)."""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from c2e_jax.train import outputs
from experiments import paper_values, stats
from experiments.cells import CellData

DPI = 100


SIZES = {"curves": (7.0, 4.2), "bars": (7.0, 4.2), "fig7": (12.0, 3.6), "profile": (6.0, 4.2),
         "fig5": (14.0, 4.2)}


PANEL = (3.2, 2.6)  # one Fig. 4 panel


Y_REWARD = "reward per step (online, mean over agents)"


X_EPISODES = "episode"


TAUS = np.linspace(0.0, 1.0, 21)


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


def _finish_single(fig, ax, path: str, figures: dict, title: str) -> None:
    """Title, grid and legend of a one-axes figure, then `_save`."""
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path, figures, title)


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
    drawn = outputs.draw_curves(
        ax, {label: _seed_curves(c) if c.rows else None for label, c in groups.items()},
        band=lambda ys: stats.curve_band(ys, reps=min(reps, 1000), seed=seed),
        marker_if_short=True)
    ax.set_xlabel(f"{X_EPISODES} (count)")
    ax.set_ylabel(Y_REWARD)
    _finish_single(fig, ax, path, figures, title)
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
    _finish_single(fig, ax, path, figures, title)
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
