"""The combined Table 2 (`experiments.table2`) over the committed campaigns: one row per
method and task, "not run" where no cell exists, the paper's value beside ours, PoI of
C2E-MARL over each method, and byte-for-byte regeneration."""

from __future__ import annotations

import hashlib
import os

import pytest

from c2e_jax.train.config import ConfigError
from experiments import table2

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CAMPAIGNS = [os.path.join(ROOT, "docs", "results", d)
             for d in ("campaign_cpu_rover_tower", "campaign_cpu_co_comm")]


def _digests(d):
    return {n: hashlib.sha256(open(os.path.join(d, n), "rb").read()).hexdigest()
            for n in sorted(os.listdir(d))}


def test_combined_table_rows_poi_and_byte_for_byte(tmp_path):
    res = table2.build(CAMPAIGNS, str(tmp_path / "a"), reps=300, seed=0)
    rows = {(r["task"], r["method"]): r for r in res["table"]}
    assert len(rows) == 3 * 11
    assert all(rows[("co_tc", m)]["status"] == "not run" for m in ("c2e", "maac", "iql"))
    cc = rows[("co_comm", "maac")]
    assert cc["status"] == "done" and cc["seeds"] == 5 and cc["episodes"] == 3000
    assert cc["paper_r_avg"] == -0.30 and cc["band"] == "below"
    assert cc["mean_lo"] <= cc["r_avg"] <= cc["mean_hi"]
    poi = {(p["task"], p["method"]): p for p in res["poi"]}
    assert ("co_comm", "iql") in poi and poi[("co_comm", "iql")]["poi"] == 1.0
    assert 0.0 <= poi[("co_comm", "c2e_no_cl")]["poi"] < 0.5   # w/o CL is ahead on Co-Comm
    md = open(tmp_path / "a" / "table2.md").read()
    assert "| MAAC | +0.523 ± 0.095 | +4.56 ± 1.25 | below |" in md
    assert "not run" in md and "Regenerate:" in md
    table2.build(CAMPAIGNS, str(tmp_path / "b"), reps=300, seed=0)
    a, b = _digests(tmp_path / "a"), _digests(tmp_path / "b")
    assert a.keys() == {"poi.csv", "readme_table.md", "table2.csv", "table2.md", "table2.png"}
    assert [a[k] for k in ("poi.csv", "table2.csv", "table2.png")] == [
        b[k] for k in ("poi.csv", "table2.csv", "table2.png")]


def test_bad_arguments_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="no campaign.json"):
        table2.build([str(tmp_path)], str(tmp_path / "o"))
    with pytest.raises(ConfigError, match="at least one"):
        table2.build([], str(tmp_path / "o"))
    assert table2.main(["campaigns=[nowhere]"]) == 2
