"""`experiments.sweep`: argument checks and the combined table/plot of finished variants."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from c2e_jax.train import outputs
from c2e_jax.train.cli import ConfigError
from experiments import sweep


def fake_run(d, offset: float, seeds=(0, 1, 2)):
    os.makedirs(d, exist_ok=True)
    rows = []
    for s in seeds:
        for i in range(20):
            rows.append({"seed": s, "point": 0, "episode": 12 * (i + 1),
                         "reward_per_step": -2.0 + offset + 0.05 * i + 0.01 * s})
    cols = ["seed", "point", "episode", "reward_per_step"]
    outputs.write_csv(os.path.join(d, "metrics.csv"), rows, cols)
    summ = outputs.summarize(rows, list(seeds), [{}])
    summ.update({"episodes_done": 240, "wall_s": 1.0, "interrupted": False})
    outputs.write_json(os.path.join(d, "summary.json"), summ)
    outputs.write_json(os.path.join(d, "config.json"), {"train": {"env": "co_comm"}})
    return summ


def test_report_table_and_curves(tmp_path):
    a = fake_run(tmp_path / "c2e", 0.5)
    b = fake_run(tmp_path / "c2e_no_en_cl", 0.0)
    res = sweep.report(str(tmp_path), ["c2e", "c2e_no_en_cl"], "co_comm")
    with open(tmp_path / "table.csv") as f:
        table = list(csv.DictReader(f))
    assert [r["algo"] for r in table] == ["c2e", "c2e_no_en_cl"]
    np.testing.assert_allclose(float(table[0]["r_avg"]), a["r_avg"])
    np.testing.assert_allclose(float(table[1]["r_avg"]), b["r_avg"])
    # final 10% of 20 rows = the last 2 rows, mean over seeds
    np.testing.assert_allclose(a["r_avg"], -1.5 + 0.05 * 18.5 + 0.01, rtol=1e-6)
    np.testing.assert_allclose(a["r_std"], np.std([0.0, 0.01, 0.02]), atol=1e-9)
    md = (tmp_path / "table.md").read_text()
    assert "| c2e |" in md and "| c2e_no_en_cl |" in md
    assert os.path.getsize(tmp_path / "curves.png") > 0 and len(res["table"]) == 2


def test_sweep_argument_errors():
    with pytest.raises(ConfigError, match="unknown algo 'c2e_foo'"):
        sweep.parse(["algos=[c2e,c2e_foo]"])
    with pytest.raises(ConfigError, match="algos="):
        sweep.parse(["algo=c2e"])
    algos, out, rest = sweep.parse(["env=co_tc", "seeds=2", "out=x"])
    assert algos == list(sweep.DEFAULT_ALGOS) and out == "x"
    assert rest == ["env=co_tc", "seeds=2"]


def test_report_with_reference_runs_at_matched_seeds(tmp_path):
    """`ref=` adds runs from another directory as rows labelled `<parent>/<name>`, and
    `seeds=` recomputes every statistic over the same seeds of every run: here seed 4 of
    the reference run is far off, so its r_avg over seeds 0-2 differs from its summary's."""
    fake_run(tmp_path / "new" / "c2e_cw01", 0.5)
    ref = tmp_path / "old" / "c2e"
    summ_all = fake_run(ref, 0.0, seeds=(0, 1, 2, 3, 4))
    rows = outputs.read_csv(ref / "metrics.csv")
    for r in rows:
        if r["seed"] == 4:
            r["reward_per_step"] += 1.0
    cols = ["seed", "point", "episode", "reward_per_step"]
    outputs.write_csv(str(ref / "metrics.csv"), rows, cols)
    outputs.write_json(str(ref / "summary.json"), {**summ_all, **outputs.summarize(
        rows, [0, 1, 2, 3, 4], [{}])})
    argv = [f"report={tmp_path / 'new'}", f"ref=[{ref}]", "seeds=[0,1,2]", "at=[120,240]",
            "thresholds=[-1.5]", "window=24"]
    res = sweep.report_only(argv)
    labels = [r["algo"] for r in res["table"]]
    assert labels == ["c2e_cw01", "old/c2e"]
    old = res["table"][1]
    # final 10% of 20 rows = rows 18, 19: -2 + 0.05 * 18.5 + 0.01 * s, mean over s = 0, 1, 2
    np.testing.assert_allclose(old["r_avg"], -2.0 + 0.05 * 18.5 + 0.01, rtol=1e-6)
    np.testing.assert_allclose(old["r_std"], np.std([0.0, 0.01, 0.02]), atol=1e-9)
    assert old["seeds"] == 3
    # r @ 240 over episodes (216, 240] = rows 17, 18, 19 (episodes 216 excluded: rows 18, 19)
    np.testing.assert_allclose(old["r_at_240"], -2.0 + 0.05 * 18.5 + 0.01, rtol=1e-6)
    # the full-run figure (with the shifted seed 4) is not what the matched row reports
    assert json.load(open(ref / "summary.json"))["r_avg"] > old["r_avg"] + 0.1
    md = (tmp_path / "new" / "table.md").read_text()
    assert "| old/c2e |" in md and "Seeds 0, 1, 2 of every run only." in md
    # without seeds=, the reference row is the run's own five seeds
    res5 = sweep.report_only(argv[:2])
    np.testing.assert_allclose(res5["table"][1]["r_avg"],
                               json.load(open(ref / "summary.json"))["r_avg"], rtol=1e-9)
    assert res5["table"][1]["seeds"] == 5


def test_report_reference_and_seed_errors(tmp_path):
    fake_run(tmp_path / "new" / "c2e", 0.0, seeds=(0, 1))
    with pytest.raises(ConfigError, match="seeds: .* has no seed 2"):
        sweep.report_only([f"report={tmp_path / 'new'}", "seeds=[0,2]"])
    with pytest.raises(ConfigError, match="ref: .* is not a finished run directory"):
        sweep.report_only([f"report={tmp_path / 'new'}", f"ref=[{tmp_path / 'nope'}]"])
    with pytest.raises(ConfigError, match="seeds: expected a list of seed indices"):
        sweep.report_only([f"report={tmp_path / 'new'}", "seeds=[0.5]"])


def test_report_metrics_columns_over_the_final_tenth(tmp_path):
    """`metrics=` adds the mean of a learner column over r_avg's rows (the final 10%: rows
    19 and 20 of 20); a seed whose values are all NaN is skipped; an unknown column is a
    one-line error naming the accepted ones."""
    d = tmp_path / "new" / "c2e"
    fake_run(d, 0.0, seeds=(0, 1))
    rows = outputs.read_csv(d / "metrics.csv")
    for r in rows:
        r["critic_loss"] = float(r["episode"] // 12) if r["seed"] == 0 else float("nan")
    outputs.write_csv(str(d / "metrics.csv"), rows,
                      ["seed", "point", "episode", "reward_per_step", "critic_loss"])
    res = sweep.report_only([f"report={tmp_path / 'new'}", "metrics=[critic_loss]"])
    np.testing.assert_allclose(res["table"][0]["final.critic_loss"], 19.5)
    assert "critic_loss (final 10%)" in (tmp_path / "new" / "table.md").read_text()
    with pytest.raises(ConfigError, match="metrics: 'td_loss' is not a column .*critic_loss"):
        sweep.report_only([f"report={tmp_path / 'new'}", "metrics=[td_loss]"])


def test_report_gives_one_row_per_sweep_point(tmp_path):
    """A run with two sweep points (``sweep.tau=[0.99,0.975]``) gives one row per point,
    labelled with the point's values, each with the statistics of that point's rows only
    (point 1 is 0.3 higher here), and a curve each in the plot."""
    d = tmp_path / "new" / "c2e_tau"
    fake_run(d, 0.0)
    rows = outputs.read_csv(d / "metrics.csv")
    rows += [dict(r, point=1, reward_per_step=r["reward_per_step"] + 0.3) for r in rows]
    outputs.write_csv(str(d / "metrics.csv"), rows, ["seed", "point", "episode",
                                                     "reward_per_step"])
    points = [{"tau": 0.99}, {"tau": 0.975}]
    summ = outputs.summarize(rows, [0, 1, 2], points)
    summ.update({"episodes_done": 240, "wall_s": 1.0, "interrupted": False})
    outputs.write_json(str(d / "summary.json"), summ)
    res = sweep.report_only([f"report={tmp_path / 'new'}"])
    assert [r["algo"] for r in res["table"]] == ["c2e_tau[tau=0.99]", "c2e_tau[tau=0.975]"]
    for row, p in zip(res["table"], summ["points"], strict=True):
        np.testing.assert_allclose(row["r_avg"], p["across_seeds"]["r_avg"], rtol=1e-9)
    np.testing.assert_allclose(res["table"][1]["r_avg"] - res["table"][0]["r_avg"], 0.3,
                               rtol=1e-6)
    assert "| c2e_tau[tau=0.975] |" in (tmp_path / "new" / "table.md").read_text()


def test_report_bins_per_episode_width(tmp_path):
    """``bins=60`` writes the reward (and each ``metrics=`` column) per 60-episode bin, mean
    ± std over seeds of each seed's mean over the rows in (lo, hi]; rows are every 12
    episodes, so the bin (60, 120] holds rows 6-10 (0-based i = 5..9), whose reward is
    -2 + 0.05 i + 0.01 seed; only the 4 complete bins of the 240 episodes are given."""
    d = tmp_path / "new" / "c2e"
    fake_run(d, 0.0)
    rows = outputs.read_csv(d / "metrics.csv")
    for r in rows:
        r["critic_loss"] = float(r["episode"]) if r["seed"] != 2 else float("nan")
    outputs.write_csv(str(d / "metrics.csv"), rows,
                      ["seed", "point", "episode", "reward_per_step", "critic_loss"])
    res = sweep.report_only([f"report={tmp_path / 'new'}", "bins=60",
                             "metrics=[critic_loss]"])
    rew = [b for b in res["bins"] if b["column"] == "reward_per_step"]
    assert [(b["lo"], b["hi"]) for b in rew] == [(0, 60), (60, 120), (120, 180), (180, 240)]
    np.testing.assert_allclose(rew[1]["mean"], -2.0 + 0.05 * 7 + 0.01, rtol=1e-6)
    np.testing.assert_allclose(rew[1]["std"], np.std([0.0, 0.01, 0.02]), atol=1e-9)
    loss = [b for b in res["bins"] if b["column"] == "critic_loss"]
    np.testing.assert_allclose([b["mean"] for b in loss], [36.0, 96.0, 156.0, 216.0])
    assert all(b["n_seeds"] == 2 for b in loss)          # seed 2's NaNs are skipped
    md = (tmp_path / "new" / "bins.md").read_text()
    assert "## critic_loss" in md and "| algo | 0-60 | 60-120 | 120-180 | 180-240 |" in md
    with open(tmp_path / "new" / "bins.csv") as f:
        assert len(list(csv.DictReader(f))) == 8
    for bad in ("bins=0", "bins=2.5", "bins=[60,120]"):
        with pytest.raises(ConfigError, match="bins: must be one int >= 1"):
            sweep.report_only([f"report={tmp_path / 'new'}", bad])
