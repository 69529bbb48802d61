"""`experiments.sweep`: argument checks and the combined table/plot of finished variants."""

from __future__ import annotations

import csv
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
