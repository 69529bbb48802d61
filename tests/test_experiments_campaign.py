"""`experiments.run` + `experiments.report` end to end at the smoke budget.

One uninterrupted campaign (c2e and c2e_no_en_cl on co_comm, 2 seeds, smoke budget) is run
as a subprocess and reported; its tables and figures are checked. The same campaign is then
run in a second directory and killed with SIGKILL twice (between cells, and inside a cell
after its first checkpoint; deterministic kill points from tests/exp_killable.py), re-run to
the end, and reported: its tables equal the uninterrupted ones. Subprocesses share a
persistent XLA compilation cache (under .pytest_cache) so only the first one compiles.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import struct
import subprocess
import sys

import pytest
import trainer_checks

from c2e_jax import algos
from c2e_jax.train.config import ConfigError
from experiments import export, report, run

pytestmark = pytest.mark.e2e  # end to end: left out of make test-fast (docs/testing.md)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ALGOS = ["c2e", "c2e_no_en_cl"]
ARGS = ["table2", "budget=smoke", "tasks=[co_comm]", f"algos=[{','.join(ALGOS)}]",
        "quiet=true"]
TIMEOUT = 400  # seconds per subprocess (a loaded 2-core machine; typically 10-60 s)


@pytest.fixture(scope="module")
def env(request, tmp_path_factory):
    """Environment of the campaign subprocesses: a persistent compilation cache."""
    try:
        cache = str(request.config.cache.mkdir("c2e_jax_compile_cache"))
    except Exception:  # no cache plugin
        cache = str(tmp_path_factory.mktemp("compile_cache"))
    e = dict(os.environ)
    e.update({"JAX_COMPILATION_CACHE_DIR": cache, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
              "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0", "PYTHONPATH": ROOT,
              "EXP_KILL": ""})
    return e


def campaign(out: str, env: dict, kill: str = "") -> subprocess.CompletedProcess:
    """Run tests/exp_killable.py (experiments.run) in its own process group; bounded in time;
    asserts that no process of the group survives."""
    e = dict(env, EXP_KILL=kill)
    p = subprocess.Popen([sys.executable, os.path.join(ROOT, "tests", "exp_killable.py"),
                          *ARGS, f"out={out}"], cwd=ROOT, env=e, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        so, se = p.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"campaign subprocess ran past {TIMEOUT} s")
    with pytest.raises(ProcessLookupError):  # no orphans left in its process group
        os.killpg(p.pid, 0)
    return subprocess.CompletedProcess(p.args, p.returncode, so, se)


def read_rows(path: str) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def png_size(path: str) -> tuple[int, int]:
    """(width, height) from a PNG's signature and IHDR chunk (AssertionError if not a PNG)."""
    with open(path, "rb") as f:
        head = f.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG"
    assert head[12:16] == b"IHDR", f"{path}: no IHDR chunk"
    return struct.unpack(">II", head[16:24])


def assert_links_resolve(out: str, md: str) -> None:
    """Every relative markdown link of DIR/report.md names a file that exists, read from DIR
    (the docs links included, wherever DIR lives)."""
    links = [t for t in re.findall(r"\]\(([^)\s]+)\)", md) if "://" not in t]
    assert any(t.endswith("docs/metrics.md") for t in links), links
    assert any(t.endswith("docs/experiments.md") for t in links), links
    missing = [t for t in links if not os.path.isfile(os.path.join(out, t))]
    assert not missing, f"links of {out}/report.md that do not resolve: {missing}"


@pytest.fixture(scope="module")
def baseline(tmp_path_factory, env):
    out = str(tmp_path_factory.mktemp("campaign") / "a")
    res = campaign(out, env)
    assert res.returncode == 0, res.stderr[-3000:]
    rep = report.build(out, reps=500, eval_episodes=2)
    return out, rep, res


@pytest.mark.slow
def test_smoke_campaign_tables_and_figures(baseline):
    out, rep, res = baseline
    assert "2/2 cells done" in res.stderr
    for a in ALGOS:
        summ = json.load(open(os.path.join(out, "co_comm", a, "summary.json")))
        assert not summ["interrupted"] and summ["points"][0]["across_seeds"]["n_seeds"] == 2
    d = os.path.join(out, "report")
    # every table has one row per method (per task)
    assert [r["method"] for r in read_rows(os.path.join(d, "table2.csv"))] == ALGOS
    assert [r["method"] for r in read_rows(os.path.join(d, "robust.csv"))] == ALGOS
    assert [r["method"] for r in read_rows(os.path.join(d, "profile.csv"))] == ALGOS
    assert [r["cell"] for r in read_rows(os.path.join(d, "cells.csv"))] == [
        f"co_comm/{a}" for a in ALGOS]
    assert [r["task"] for r in read_rows(os.path.join(d, "evaluation.csv"))] == ["co_comm"]
    for name in ("table2", "robust", "profile", "cells", "evaluation"):
        tex = open(os.path.join(d, f"{name}.tex")).read()
        assert "\\begin{tabular}" in tex and "\\bottomrule" in tex
    t2 = read_rows(os.path.join(d, "table2.csv"))
    summ = json.load(open(os.path.join(out, "co_comm", "c2e", "summary.json")))
    assert float(t2[0]["r_avg"]) == pytest.approx(summ["r_avg"], abs=1e-12)  # = summarize
    assert float(t2[0]["paper_r_avg"]) == -0.26
    assert float(t2[0]["iqm_lo"]) <= float(t2[0]["iqm"]) <= float(t2[0]["iqm_hi"])
    # every figure exists and is a PNG of the size the report states
    figs = json.load(open(os.path.join(d, "figures.json")))
    assert {"fig3_co_comm.png", "fig4_co_comm.png", "profile.png", "fig5_co_comm.png"} <= set(
        figs)
    md = open(os.path.join(out, "report.md")).read()
    assert_links_resolve(out, md)
    assert "## Checkpoints from seed shards" not in md  # the cell's own checkpoint
    for name, f in figs.items():
        assert png_size(os.path.join(d, name)) == (f["width"], f["height"]), name
        assert f"report/{name}" in md and f"({f['width']} x {f['height']} px)" in md
    with open(os.path.join(d, "c2e_co_comm.gif"), "rb") as f:
        assert f.read(6) in (b"GIF89a", b"GIF87a")
    # shortfalls are stated with the measured number
    r = summ["r_avg"]
    assert f"r_avg **{r:.4f}**" in md and "not reached" in md
    # Fig. 5 diagnostics: K x A heat map and K x K correlation of the C2E cell
    diag = json.load(open(os.path.join(out, "co_comm", "c2e", "fig5.json")))
    assert len(diag["q_state"]) == 5 and len(diag["q_state"][0]) == 3  # speaker: 3 actions
    assert len(diag["corr"]) == 5 and all(abs(diag["corr"][i][i] - 1) < 1e-6 for i in range(5))
    # marl-eval export: documented structure, values from metrics.csv
    data = export.read(os.path.join(d, "marl_eval.json"))
    assert export.check(data) == []
    m = read_rows(os.path.join(out, "co_comm", "c2e", "metrics.csv"))
    last = [x for x in m if x["seed"] == "0"][-1]
    run0 = data["mpe_maac"]["co_comm"]["c2e"]["seed_0"]
    final = run0[list(run0)[-2]]
    assert final["step_count"] == int(last["env_steps"])
    assert final["reward_per_step"] == [pytest.approx(float(last["reward_per_step"]))]


@pytest.mark.slow
def test_report_of_cells_without_checkpoints_skips_gif_and_fig5(baseline, tmp_path):
    """A campaign copied without checkpoints/ (as committed under docs/results) still gets
    its report: the tables are the same, and the GIF and Fig. 5 are skipped with the reason."""
    import shutil

    out, _, _ = baseline
    copy = str(tmp_path / "copy")
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns("checkpoints", "fig5.json",
                                                             "report", "report.md"))
    report.build(copy, reps=500, eval_episodes=2)
    md = open(os.path.join(copy, "report.md")).read()
    assert "## Skipped" in md
    assert_links_resolve(copy, md)
    assert "no GIF or offline evaluation of co_comm/c2e" in md
    assert "no Fig. 5 diagnostics of co_comm/c2e" in md and "no checkpoint" in md
    assert not os.path.exists(os.path.join(copy, "report", "c2e_co_comm.gif"))
    assert not os.path.exists(os.path.join(copy, "report", "evaluation.csv"))
    assert read_rows(os.path.join(copy, "report", "table2.csv")) == read_rows(
        os.path.join(out, "report", "table2.csv"))


@pytest.mark.slow
def test_report_takes_fig5_and_gif_from_a_shard_with_checkpoints(baseline, tmp_path):
    """A C2E cell without checkpoints (merged, or copied as under docs/results) gets Fig. 5
    and the GIF from `checkpoints=[SHARD]`, one of its own shards; they are cached in the
    cell and kept by a later report without the shard. A directory without checkpoints, or
    one that is not a shard of the cell, is refused with a one-line error."""
    import shutil

    out, _, _ = baseline
    copy = str(tmp_path / "copy")
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns(
        "checkpoints", "fig5.json", "evaluation.json", "report", "report.md"))
    shard = os.path.join(out, "co_comm", "c2e")
    with pytest.raises(ConfigError, match="has no checkpoints/"):
        report.build(copy, reps=100, eval_episodes=2,
                     checkpoints=[os.path.join(copy, "co_comm", "c2e")])
    with pytest.raises(ConfigError, match="not a shard of any C2E cell"):
        report.build(copy, reps=100, eval_episodes=2,
                     checkpoints=[os.path.join(out, "co_comm", "c2e_no_en_cl")])
    for ckpts in ([shard], []):  # with the shard, then from the cached files alone
        report.build(copy, reps=500, eval_episodes=2, checkpoints=ckpts)
        md = open(os.path.join(copy, "report.md")).read()
        assert "## Skipped" not in md, md[md.find("## Skipped"):][:400]
        assert "## Checkpoints from seed shards\n\n" in md and f"`{shard}`" in md
        assert_links_resolve(copy, md)
        d = os.path.join(copy, "report")
        f5 = json.load(open(os.path.join(d, "figures.json")))["fig5_co_comm.png"]
        assert png_size(os.path.join(d, "fig5_co_comm.png")) == (f5["width"], f5["height"])
        with open(os.path.join(d, "c2e_co_comm.gif"), "rb") as f:
            assert f.read(6) in (b"GIF89a", b"GIF87a")
        ev = read_rows(os.path.join(d, "evaluation.csv"))
        want = read_rows(os.path.join(out, "report", "evaluation.csv"))
        assert [r["task"] for r in ev] == ["co_comm"] and ev[0]["seed"] == "0"
        assert float(ev[0]["greedy"]) == pytest.approx(float(want[0]["greedy"]), rel=1e-5)
    got = json.load(open(os.path.join(copy, "co_comm", "c2e", "fig5.json")))
    ref = json.load(open(os.path.join(shard, "fig5.json")))
    assert got["run"] == shard and got["episode"] == ref["episode"]
    import numpy as np

    np.testing.assert_allclose(got["q_state"], ref["q_state"], rtol=1e-5, atol=1e-6)

    # a shard where `experiments.run shards=true` writes it is found without checkpoints=
    auto = str(tmp_path / "auto")
    shutil.copytree(out, auto, ignore=shutil.ignore_patterns(
        "checkpoints", "fig5.json", "evaluation.json", "report", "report.md"))
    own = os.path.join(auto, "shards", "co_comm", "c2e", "s0")
    shutil.copytree(shard, own, ignore=shutil.ignore_patterns("fig5.json", "evaluation.json"))
    report.build(auto, reps=100, eval_episodes=2)
    md = open(os.path.join(auto, "report.md")).read()
    assert "## Skipped" not in md and "- co_comm/c2e: `DIR/shards/co_comm/c2e/s0`" in md
    assert json.load(open(os.path.join(auto, "co_comm", "c2e", "fig5.json")))["run"] == own


def test_rerun_skips_finished_cells(baseline, capsys, monkeypatch):
    out = baseline[0]
    mtime = os.path.getmtime(os.path.join(out, "co_comm", "c2e", "metrics.csv"))
    assert run.run([*ARGS, f"out={out}"]) == 0
    assert "2/2 cells done" in capsys.readouterr().err
    assert os.path.getmtime(os.path.join(out, "co_comm", "c2e", "metrics.csv")) == mtime
    # more episodes planned: the finished cells are extended from their checkpoints
    cells = run.plan(run.parse([*ARGS, f"out={out}", "episodes=24"]))
    st = run.cell_status(cells[0])[0]
    cfg, resume = run.resolve_cell(cells[0], st)
    assert (st, resume, cfg.total_episodes, cfg.ckpt_every) == ("extend", True, 24, 1)
    assert run.run([*ARGS, f"out={out}", "episodes=24", "plan=true"]) == 0
    assert re.search(r"\[plan\] co_comm/c2e +extend ", capsys.readouterr().err)
    # fewer episodes or another program: refused, naming the cell and the difference
    with pytest.raises(ConfigError, match=r"co_comm/c2e holds a run with another config "
                                          r"\(episodes 16 there vs 8 now\)"):
        run.run([*ARGS, f"out={out}", "episodes=8"])
    with pytest.raises(ConfigError, match=r"co_comm/c2e holds .*algo_overrides"):
        run.run([*ARGS, f"out={out}", "algo.gamma=0.9"])
    # a finished cell of a preset whose defaults changed since is not "done" under the new
    # ones (the train section alone is the same: algo=c2e, no overrides)
    w = algos.get("c2e").config().contrastive_weight
    trainer_checks.change_preset_default(monkeypatch, "c2e", contrastive_weight=w + 0.5)
    with pytest.raises(ConfigError, match=r"co_comm/c2e holds a run with another config "
                                          rf"\(learner.contrastive_weight {w!r} there vs "
                                          rf"{w + 0.5!r} now"):
        run.cell_status(run.plan(run.parse([*ARGS, f"out={out}"]))[0])


@pytest.mark.slow
def test_killed_campaign_resumes_to_the_same_tables(baseline, tmp_path, env):
    out_a = baseline[0]
    out = str(tmp_path / "b")
    # 1: killed between the cells (the first cell is finished)
    r1 = campaign(out, env, kill="cell:1")
    assert r1.returncode == -signal.SIGKILL, r1.stderr[-2000:]
    assert os.path.exists(os.path.join(out, "co_comm", "c2e", "summary.json"))
    assert not os.path.exists(os.path.join(out, "co_comm", "c2e_no_en_cl"))
    # 2: first cell skipped; killed inside the second after its first chunk's checkpoint
    r2 = campaign(out, env, kill="chunk:2")
    assert r2.returncode == -signal.SIGKILL, r2.stderr[-2000:]
    assert "training co_comm/c2e_no_en_cl" in r2.stderr
    assert not os.path.exists(os.path.join(out, "co_comm", "c2e_no_en_cl", "summary.json"))
    csv2 = os.path.join(out, "co_comm", "c2e_no_en_cl", "metrics.csv")
    chunk1 = read_rows(csv2)[:4]  # 2 iterations x 2 seeds, checkpointed before the kill
    assert len(read_rows(csv2)) == 8  # the killed chunk had appended its rows too
    # 3: resumes that cell from its checkpoint (lost: one chunk) and finishes
    r3 = campaign(out, env)
    assert r3.returncode == 0, r3.stderr[-2000:]
    assert "1/2 cells done, ETA 0:" in r3.stderr  # ETA from the finished cell's wall time
    assert "resuming co_comm/c2e_no_en_cl" in r3.stderr
    assert read_rows(csv2)[:4] == chunk1  # restored, not retrained (same wall_s too)
    report.build(out, gif=False, fig5=False, reps=500)
    for name in ("table2", "robust", "profile"):
        assert read_rows(os.path.join(out, "report", f"{name}.csv")) == read_rows(
            os.path.join(out_a, "report", f"{name}.csv")), name
    for a in ALGOS:
        rows_b = read_rows(os.path.join(out, "co_comm", a, "metrics.csv"))
        rows_a = read_rows(os.path.join(out_a, "co_comm", a, "metrics.csv"))
        drop = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
        assert drop(rows_b) == drop(rows_a), a


def test_plan_fig7_and_errors(tmp_path, capsys):
    out = str(tmp_path / "p")
    opts = run.parse(["fig7", "budget=smoke", "tasks=[co_comm]", "fig7.K=[1,5]",
                      "fig7.lr=[1e-3,5e-4]", f"out={out}"])
    cells = run.plan(opts)
    assert [c.name for c in cells] == ["c2e_K1", "c2e", "c2e_lr_sweep", "c2e_dropout_sweep"]
    k1 = " ".join(cells[0].argv)
    assert "algo.ensemble_size=1" in k1 and "algo.num_candidates=1" in k1
    assert "sweep.lr=[0.001,0.0005]" in " ".join(cells[2].argv)
    assert "sweep.dropout=[0.01,0.1]" in " ".join(cells[3].argv)
    assert all("ckpt_every=1" in c.argv for c in cells)
    assert run.run(["fig7", "budget=smoke", "tasks=[co_comm]", f"out={out}", "plan=true"]) == 0
    assert "[plan] co_comm/c2e_K1" in capsys.readouterr().err
    assert not os.path.exists(out)  # a plan trains nothing and writes nothing
    # user keys pass through and override the budget; ckpt_every can be overridden
    c = run.plan(run.parse(["table3", "budget=smoke", "tasks=[co_tc]", "ckpt_every=3",
                            "algo.gamma=0.9", f"out={out}"]))
    assert [x.name for x in c] == ["c2e", "c2e_maxmin", "c2e_average"]
    assert "ckpt_every=3" in c[0].argv and "algo.gamma=0.9" in c[0].argv
    # one-line errors naming the accepted values; algorithm names come from the registry
    with pytest.raises(ConfigError) as e:
        run.parse(["table2", "algos=[c2e,not_an_algo]"])
    msg = str(e.value)
    assert "\n" not in msg and "'not_an_algo'" in msg
    assert all(a in msg for a in algos.names())
    for bad, match in ((["tablex"], "accepted: table2"), (["table2", "budget=gpu"], "smoke"),
                       (["table2", "env=co_comm"], "tasks="),
                       (["table2", "tasks=[co_cc]"], "co_comm"),
                       (["table2", "fig7.K=[1]"], "fig7")):
        with pytest.raises(ConfigError, match=match):
            run.parse(bad)


def test_eta_and_progress_line():
    assert run.eta_seconds([], 100.0) != run.eta_seconds([], 100.0)  # nan before any cell
    assert run.eta_seconds([(10.0, 100.0), (30.0, 100.0)], 50.0) == pytest.approx(10.0)
    line = run.progress_line("table2", 3, 12, 3725.0, "training co_comm/c2e")
    assert line == "[campaign] table2: 3/12 cells done, ETA 1:02:05 | training co_comm/c2e"
