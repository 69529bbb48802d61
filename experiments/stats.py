"""Statistics of a campaign: per-cell r_avg / r_std / #Ep and robust across-seed aggregates.

Per cell (one run directory): r_avg, r_std and #Ep exactly as in docs/metrics.md, computed by
`c2e_jax.train.outputs.summarize` from the cell's metrics.csv (`cell_summary`).

Across seeds (the recommendations of Agarwal et al., 2021, "Deep RL at the edge of the
statistical precipice", which the `rliable` library implements; this is a small numpy
implementation, see docs/decisions.md "Experiments: statistics in numpy, not rliable"):

* `iqm`: interquartile mean = the mean of the middle 50% of the scores after dropping
  ``floor(0.25 n)`` scores at each end (scipy's ``trim_mean(x, 0.25)``; rliable's IQM).
* `bootstrap_ci`: stratified bootstrap percentile confidence interval. A score matrix is
  ``[runs, tasks]``; each replicate resamples the runs of every task (column) independently
  with replacement: for task j (in column order) the indices are
  ``rng.integers(0, runs_j, size=(reps, runs_j))`` with ``rng = np.random.default_rng(seed)``.
  The interval is ``np.percentile(stat(replicates), [2.5, 97.5])`` for level 0.95.
* `probability_of_improvement`: P(X > Y) = mean over tasks of the Mann-Whitney U statistic
  normalised by the number of pairs (ties count one half).
* `performance_profile`: for each threshold tau, the fraction of runs whose score is > tau,
  averaged over tasks.
* `normalise_minmax`: per task, (score - min) / (max - min) with min and max over every run of
  every method on that task (0 = the worst run of the campaign on that task, 1 = the best).

Every function is pure; randomness only through an explicit ``seed``.
"""

from __future__ import annotations

import math

import numpy as np

from c2e_jax.train import outputs

LEVEL = 0.95
REPS = 2000


# --------------------------------------------------------------------------- per cell
def sweep_points(rows: list[dict]) -> list[dict]:
    """The sweep points of metrics.csv rows: [{field: value}] in point order ([{}] if none)."""
    n = 1 + max((int(r["point"]) for r in rows), default=0)
    points: list[dict] = [{} for _ in range(n)]
    for r in rows:
        p = int(r["point"])
        if not points[p]:
            points[p] = {k[6:]: v for k, v in r.items() if k.startswith("sweep.")}
    return points


def cell_summary(rows: list[dict]) -> dict:
    """summary.json's statistics (docs/metrics.md) recomputed from metrics.csv rows."""
    seeds = list(dict.fromkeys(int(r["seed"]) for r in rows))
    return outputs.summarize(rows, seeds, sweep_points(rows))


def per_seed(summary: dict, point: int = 0, key: str = "r_avg") -> np.ndarray:
    """Per-seed values of `key` of one sweep point of a summary, in seed order."""
    per = summary["points"][point]["per_seed"]
    return np.array([per[s][key] for s in sorted(per, key=int)], np.float64)


# ------------------------------------------------------------------------ aggregates
def _as_matrix(scores) -> np.ndarray:
    """[runs] -> [runs, 1]; [runs, tasks] unchanged."""
    a = np.asarray(scores, np.float64)
    return a[:, None] if a.ndim == 1 else a


def iqm(scores, axis=None) -> np.ndarray | float:
    """Interquartile mean; over all entries (axis=None) or over the trailing axes from
    `axis` on (the replicate axis of a bootstrap stays in front)."""
    a = np.asarray(scores, np.float64)
    if axis is None:
        a = a.reshape(-1)
    else:
        a = a.reshape(a.shape[:axis] + (-1,))
    n = a.shape[-1]
    k = int(math.floor(0.25 * n))
    s = np.sort(a, axis=-1)[..., k:n - k]
    m = s.mean(axis=-1)
    return float(m) if np.ndim(m) == 0 else m


def mean(scores, axis=None) -> np.ndarray | float:
    """Mean over all entries (axis=None) or over the trailing axes from `axis` on."""
    a = np.asarray(scores, np.float64)
    a = a.reshape(-1) if axis is None else a.reshape(a.shape[:axis] + (-1,))
    m = a.mean(axis=-1)
    return float(m) if np.ndim(m) == 0 else m


STATISTICS = {"mean": mean, "iqm": iqm}


def resample(scores, reps: int, rng: np.random.Generator) -> np.ndarray:
    """Stratified bootstrap replicates [reps, runs, tasks] of a [runs, tasks] matrix."""
    m = _as_matrix(scores)
    runs, tasks = m.shape
    out = np.empty((reps, runs, tasks), np.float64)
    for j in range(tasks):
        idx = rng.integers(0, runs, size=(reps, runs))
        out[:, :, j] = m[idx, j]
    return out


def _interval(values: np.ndarray, level: float) -> tuple[float, float]:
    q = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(values, [q, 100.0 - q], axis=0)
    return float(lo), float(hi)


def bootstrap_ci(scores, statistic: str = "mean", reps: int = REPS, seed: int = 0,
                 level: float = LEVEL) -> tuple[float, float]:
    """Stratified-bootstrap percentile CI of `statistic` ("mean" | "iqm") of a [runs] or
    [runs, tasks] score array (see the module docstring for the exact draws)."""
    fn = STATISTICS[statistic]
    reps_ = resample(scores, reps, np.random.default_rng(seed))
    return _interval(fn(reps_, axis=1), level)


def point_and_ci(scores, statistic: str = "mean", reps: int = REPS, seed: int = 0,
                 level: float = LEVEL) -> dict:
    """{value, lo, hi} of a statistic and its bootstrap CI."""
    lo, hi = bootstrap_ci(scores, statistic, reps, seed, level)
    return {"value": STATISTICS[statistic](scores), "lo": lo, "hi": hi}


def probability_of_improvement(x, y) -> float:
    """P(X > Y) averaged over tasks; x [runs_x, tasks], y [runs_y, tasks] (or 1-D)."""
    mx, my = _as_matrix(x), _as_matrix(y)
    if mx.shape[1] != my.shape[1]:
        raise ValueError(f"probability_of_improvement: {mx.shape[1]} vs {my.shape[1]} tasks")
    per_task = []
    for j in range(mx.shape[1]):
        a, b = mx[:, j][:, None], my[:, j][None, :]
        per_task.append(float(np.mean((a > b) + 0.5 * (a == b))))
    return float(np.mean(per_task))


def poi_ci(x, y, reps: int = REPS, seed: int = 0, level: float = LEVEL) -> dict:
    """{value, lo, hi}: P(X > Y) and its stratified-bootstrap CI (x resampled first, then y,
    from one generator)."""
    rng = np.random.default_rng(seed)
    rx, ry = resample(x, reps, rng), resample(y, reps, rng)
    a, b = rx[:, :, None, :], ry[:, None, :, :]                      # [reps, Rx, Ry, T]
    vals = np.mean((a > b) + 0.5 * (a == b), axis=(1, 2)).mean(axis=-1)
    lo, hi = _interval(vals, level)
    return {"value": probability_of_improvement(x, y), "lo": lo, "hi": hi}


def performance_profile(scores, taus) -> np.ndarray:
    """Fraction of runs with score > tau, averaged over tasks, for each tau: [len(taus)]."""
    m = _as_matrix(scores)
    t = np.asarray(taus, np.float64)
    return np.mean(m[None, :, :] > t[:, None, None], axis=1).mean(axis=-1)


def profile_ci(scores, taus, reps: int = REPS, seed: int = 0,
               level: float = LEVEL) -> dict:
    """{tau, value, lo, hi} arrays: the performance profile and its pointwise bootstrap CI."""
    t = np.asarray(taus, np.float64)
    reps_ = resample(scores, reps, np.random.default_rng(seed))     # [reps, R, T]
    vals = np.mean(reps_[:, None] > t[None, :, None, None], axis=2).mean(axis=-1)
    q = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(vals, [q, 100.0 - q], axis=0)
    return {"tau": t, "value": performance_profile(scores, t), "lo": lo, "hi": hi}


def normalise_minmax(scores: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """{method: [runs, tasks]} -> the same, min-max normalised per task over every run of
    every method (a task whose scores are all equal maps to 1)."""
    mats = {k: _as_matrix(v) for k, v in scores.items()}
    allv = np.concatenate(list(mats.values()), axis=0)                # [sum runs, tasks]
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    span = hi - lo
    out = {}
    for k, m in mats.items():
        out[k] = np.where(span > 0, (m - lo) / np.where(span > 0, span, 1.0), 1.0)
    return out


def curve_band(ys, reps: int = 1000, seed: int = 0, level: float = LEVEL):
    """Mean over seeds and its pointwise bootstrap CI for curves ys [seeds, points]:
    (mean [points], lo [points], hi [points]); with one seed the band is the mean."""
    a = np.asarray(ys, np.float64)
    m = a.mean(axis=0)
    if a.shape[0] < 2:
        return m, m.copy(), m.copy()
    idx = np.random.default_rng(seed).integers(0, a.shape[0], size=(reps, a.shape[0]))
    means = a[idx].mean(axis=1)                                       # [reps, points]
    q = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(means, [q, 100.0 - q], axis=0)
    return m, lo, hi


# ------------------------------------------------------------------ paper comparison
def paper_band(ours: float, paper: dict | None) -> str:
    """Where our r_avg lies relative to the paper's r_avg ± r_std: "inside", "above"
    (better), "below" (worse), or "n/a" when the paper has no value or ours is missing."""
    if paper is None or paper.get("r_avg") is None or ours is None or not np.isfinite(ours):
        return "n/a"
    lo = paper["r_avg"] - (paper.get("r_std") or 0.0)
    hi = paper["r_avg"] + (paper.get("r_std") or 0.0)
    if ours < lo:
        return "below"
    if ours > hi:
        return "above"
    return "inside"


def reached(ours: float, paper: dict | None) -> bool | None:
    """Whether our r_avg reaches the paper's band (inside or above); None without a value."""
    band = paper_band(ours, paper)
    return None if band == "n/a" else band != "below"
