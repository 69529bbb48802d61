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


def _campaign_with_substitute(tmp_path, keep_own: bool) -> str:
    """A copy of the Co-Comm campaign whose C2E-MARL cell is filed as `c2e_fast` (and, with
    keep_own, also as `c2e`): the manifest names the cell, the files are the committed ones."""
    import json
    import shutil

    src = os.path.join(ROOT, "docs", "results", "campaign_cpu_co_comm")
    dst = str(tmp_path / "camp")
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*.png"))
    man = json.load(open(os.path.join(dst, "campaign.json")))
    entry = dict(man["cells"]["co_comm/c2e"], name="c2e_fast", algo="c2e_fast")
    man["cells"]["co_comm/c2e_fast"] = entry
    shutil.copytree(os.path.join(dst, "co_comm", "c2e"), os.path.join(dst, "co_comm", "c2e_fast"))
    if not keep_own:
        del man["cells"]["co_comm/c2e"]
        shutil.rmtree(os.path.join(dst, "co_comm", "c2e"))
    json.dump(man, open(os.path.join(dst, "campaign.json"), "w"))
    return dst


def test_a_substitute_fills_a_missing_method_and_is_marked_everywhere(tmp_path):
    """Co-TC's C2E-MARL may be the `c2e_fast` cell (issue 39): where a task has no `c2e`
    cell, its `c2e_fast` cell fills the row, with a mark and a footnote in both tables, a
    substitute column in the CSV, and PoI against it; where `c2e` exists, it wins."""
    res = table2.build([_campaign_with_substitute(tmp_path, keep_own=False)],
                       str(tmp_path / "o"), reps=300, seed=0)
    row = {(r["task"], r["method"]): r for r in res["table"]}[("co_comm", "c2e")]
    assert row["status"] == "done" and row["substitute"] == "c2e_fast"
    assert row["source"].endswith(os.path.join("co_comm", "c2e_fast"))
    md = open(tmp_path / "o" / "table2.md").read()
    readme = open(tmp_path / "o" / "readme_table.md").read()
    assert "| C2E-MARL | not run" in md  # Rover-Tower has none
    assert "-0.333 ± 0.024 †" in md and "-0.333 ± 0.024 † (-0.26)" in readme
    for text in (md, readme):
        assert "† C2E-MARL on Co-Comm: `algo=c2e_fast`" in text
    assert "| Co-Comm † | MAAC |" in md
    assert all(p["c2e_substitute"] == "c2e_fast" for p in res["poi"])
    assert "c2e_fast" in open(tmp_path / "o" / "table2.csv").read()
    # the method's own cell first
    res = table2.build([_campaign_with_substitute(tmp_path / "x", keep_own=True)],
                       str(tmp_path / "p"), reps=300, seed=0)
    row = {(r["task"], r["method"]): r for r in res["table"]}[("co_comm", "c2e")]
    assert row["substitute"] == "" and row["source"].endswith(os.path.join("co_comm", "c2e"))
    assert "†" not in open(tmp_path / "p" / "table2.md").read()
