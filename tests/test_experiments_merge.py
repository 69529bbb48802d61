"""`experiments.merge`: seed shards of one cell merged into one run directory.

A smoke-budget campaign cell (c2e_no_en_cl on co_comm, 3 seeds) is trained whole and as
two shards (seeds 0-1 and seed 2). The merge must give the whole run's rows (the same keys
and columns; values to float32 rounding where the programs can be compared, see
tests/trainer_checks.py), each seed's statistics exactly as its shard computed them, and a
directory that the campaign runner counts as the finished cell. Then every refusal: shards
of another experiment, overlapping or missing seeds, unfinished or unreadable shards, an
out= that holds a real run, resuming the merge; and the fold of a single-point sweep.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil

import numpy as np
import pytest
import trainer_checks

from c2e_jax.train import resolve
from c2e_jax.train.cli import parse_args
from c2e_jax.train.config import ConfigError
from c2e_jax.train.driver import train
from experiments import merge, run

pytestmark = pytest.mark.e2e  # end to end: left out of make test-fast (docs/testing.md)

ARGS = ["table2", "budget=smoke", "tasks=[co_comm]", "algos=[c2e_no_en_cl]", "seeds=3",
        "quiet=true"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """{"cell", "whole", "a", "b"}: the campaign cell (not trained), the whole 3-seed run and
    the shards seed=0 seeds=2 and seed=2 seeds=1, all with the cell's argv."""
    root = tmp_path_factory.mktemp("merge")
    (cell,) = run.plan(run.parse(ARGS + [f"out={root / 'campaign'}"]))
    argv = [a for a in cell.argv if not a.startswith(("out=", "seed=", "seeds="))]
    dirs = {"whole": ("0", "3"), "a": ("0", "2"), "b": ("2", "1")}
    out = {"cell": cell, "root": root}
    for name, (seed, seeds) in dirs.items():
        d = str(root / name)
        train(parse_args(argv + [f"seed={seed}", f"seeds={seeds}", f"out={d}"]), quiet=True)
        out[name] = d
    return out


def rows_of(d: str) -> list[dict]:
    with open(os.path.join(d, "metrics.csv"), newline="") as f:
        return list(csv.DictReader(f))


def copy_run(src: str, dst: str, config=None, summary=None) -> str:
    """A copy of a run's small files, with edits of config.json / summary.json."""
    os.makedirs(dst)
    for n in ("config.json", "summary.json", "metrics.csv"):
        shutil.copy(os.path.join(src, n), dst)
    for name, edit in (("config.json", config), ("summary.json", summary)):
        if edit:
            p = os.path.join(dst, name)
            doc = json.load(open(p))
            edit(doc)
            json.dump(doc, open(p, "w"))
    return dst


def test_merged_shards_are_the_whole_run_and_a_finished_cell(runs):
    cell = runs["cell"]
    out = next(a.split("=", 1)[1] for a in cell.argv if a.startswith("out="))
    assert run.cell_status(cell)[0] == "new"
    summary = merge.merge([runs["b"], runs["a"]], out)  # any order
    trainer_checks.run_dir_files_ok(out)

    whole, merged = rows_of(runs["whole"]), rows_of(out)
    assert list(merged[0]) == list(whole[0])                    # the same columns, in order
    key = [(r["episode"], r["seed"]) for r in merged]
    assert key == [(r["episode"], r["seed"]) for r in whole]    # the same rows, in order
    assert sorted({r["seed"] for r in merged}) == ["0", "1", "2"]
    # values: different programs (vmapped over 3, 2 and 1 seeds), compared where they can
    # be (tests/trainer_checks.py): the rollouts up to the first updating iteration
    first = trainer_checks.first_update_iteration(parse_args(
        [a for a in cell.argv if not a.startswith("out=")]))
    n_early = (first + 1) * 3
    np.testing.assert_allclose([float(r["reward_per_step"]) for r in merged[:n_early]],
                               [float(r["reward_per_step"]) for r in whole[:n_early]],
                               rtol=trainer_checks.ROLLOUT_RTOL,
                               atol=trainer_checks.ROLLOUT_ATOL)

    # each seed's statistics exactly as its own shard computed them
    per = summary["points"][0]["per_seed"]
    for shard in (runs["a"], runs["b"]):
        own = json.load(open(os.path.join(shard, "summary.json")))["points"][0]["per_seed"]
        for s, stats in own.items():
            assert per[s] == stats
    avgs = [per[s]["r_avg"] for s in ("0", "1", "2")]
    assert summary["r_avg"] == pytest.approx(float(np.mean(avgs)), rel=1e-12)
    assert summary["points"][0]["across_seeds"]["n_seeds"] == 3
    walls = [json.load(open(os.path.join(d, "summary.json")))["wall_s"]
             for d in (runs["a"], runs["b"])]
    assert summary["wall_s"] == pytest.approx(sum(walls))
    assert not summary["interrupted"] and summary["episodes_done"] == 16

    cfg = json.load(open(os.path.join(out, "config.json")))
    assert (cfg["train"]["seed"], cfg["train"]["seeds"]) == (0, 3)
    assert [m["seeds"] for m in cfg["merged_from"]] == [[0, 1], [2]]
    assert cfg["resolved"]["num_runs"] == 3
    # the campaign runner counts it as the finished cell
    status, summ = run.cell_status(cell)
    assert status == "done" and summ["r_avg"] == summary["r_avg"]

    # a merge has no checkpoint: resume and evaluate say so and name the shards
    with pytest.raises(ConfigError, match="merged from the seed shards"):
        resolve([f"resume={out}"])
    # merging again into the merge rewrites it (the same content)
    before = open(os.path.join(out, "metrics.csv")).read()
    merge.merge([runs["a"], runs["b"]], out)
    assert open(os.path.join(out, "metrics.csv")).read() == before


def test_shards_of_another_experiment_are_refused(runs, tmp_path):
    a, b = runs["a"], runs["b"]

    def refused(dirs, match, out=None):
        with pytest.raises(ConfigError, match=match):
            merge.merge(dirs, out or str(tmp_path / "merged"))
        assert not os.path.exists(tmp_path / "merged")

    def learner_tau(c):
        c["learner"]["tau"] = 0.9

    def n_envs(c):
        c["train"]["n_envs"] = 8

    def seed_3(c):
        c["train"]["seed"] = 3

    def longer(c):
        c["train"]["episodes"] = 32

    refused([a, copy_run(b, str(tmp_path / "tau"), config=learner_tau)],
            r"another experiment .*learner\.tau 0\.995 vs 0\.9")
    refused([a, copy_run(b, str(tmp_path / "envs"), config=n_envs)],
            r"another experiment .*train\.n_envs 4 vs 8")
    refused([a, copy_run(b, str(tmp_path / "long"), config=longer)],
            r"another experiment .*train\.episodes 16 vs 32")
    refused([a, runs["whole"]], "seed 0 is in both")
    refused([a, copy_run(b, str(tmp_path / "gap"), config=seed_3)], r"seeds \[2\] are missing")
    refused([a], "at least two")
    refused([a, str(tmp_path / "nowhere")], "no such directory")

    def interrupted(s):
        s["interrupted"] = True

    def short(s):
        s["episodes_done"] = 8

    refused([a, copy_run(b, str(tmp_path / "int"), summary=interrupted)], "interrupted")
    refused([a, copy_run(b, str(tmp_path / "short"), summary=short)], "8 of 16 episodes")
    bad = copy_run(b, str(tmp_path / "bad"))
    open(os.path.join(bad, "config.json"), "w").write("{not json")
    refused([a, bad], "config.json missing or unreadable")

    # out= holding a real run is never written over; nor is a shard
    files = sorted(os.listdir(runs["whole"]))
    stamp = open(os.path.join(runs["whole"], "metrics.csv")).read()
    refused([a, b], "not an earlier merge", out=runs["whole"])
    assert sorted(os.listdir(runs["whole"])) == files
    assert open(os.path.join(runs["whole"], "metrics.csv")).read() == stamp
    refused([a, b], "is one of the shards", out=a)
    assert merge.main(["runs=[x,y]", "outt=z"]) == 2  # unknown key: one-line error


def test_a_single_point_sweep_folds_into_the_learner(runs, tmp_path):
    """A shard run as ``sweep.tau=[v]`` (learner tau something else) is the learner with
    tau = v: it merges with a shard run without the sweep, to the same files."""
    a, b = runs["a"], runs["b"]
    tau = json.load(open(os.path.join(b, "config.json")))["learner"]["tau"]

    def as_sweep(c):
        c["learner"]["tau"] = 0.5
        c["train"]["sweep"] = {"tau": [tau]}

    sw = copy_run(b, str(tmp_path / "sweep"), config=as_sweep)
    rows = rows_of(sw)
    cols = list(rows[0])
    cols.insert(cols.index("episode"), "sweep.tau")
    with open(os.path.join(sw, "metrics.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({**r, "sweep.tau": tau})
    merge.merge([a, b], str(tmp_path / "plain"))
    merge.merge([a, sw], str(tmp_path / "folded"))
    assert (open(tmp_path / "plain" / "metrics.csv").read()
            == open(tmp_path / "folded" / "metrics.csv").read())
    plain = json.load(open(tmp_path / "plain" / "config.json"))
    folded = json.load(open(tmp_path / "folded" / "config.json"))
    for k in ("train", "learner", "resolved"):
        assert {**plain[k], "out": None} == {**folded[k], "out": None}

    # a fold across zero (contrastive_weight 0 is not compiled) is refused
    def cw_zero(c):
        c["learner"]["contrastive_weight"] = 0.1
        c["train"]["sweep"] = {"contrastive_weight": [0.0]}

    with pytest.raises(ConfigError, match="zero and non-zero compile different programs"):
        merge.merge([a, copy_run(b, str(tmp_path / "cw"), config=cw_zero)],
                    str(tmp_path / "m"))


def test_a_campaign_with_shards_true_trains_one_seed_shards_and_merges_them(
        runs, tmp_path, capsys):
    """``experiments.run ... shards=true``: the 3-seed cell trains as shards seed=S seeds=1
    in OUT/shards/<task>/<name>/s<S>, merged into the cell when the last one finishes. Shard
    s2 is the fixture's shard b (seed=2 seeds=1, the same compiled program run again), so
    its rows are bitwise equal in the merge. A re-run trains nothing; a merge lost after
    the shards finished is redone without training; a cell directory the merge could not
    write to is refused before anything trains."""
    out = str(tmp_path / "sharded")
    args = ARGS + [f"out={out}", "shards=true"]
    assert run.main(args + ["plan=true"]) == 0
    err = capsys.readouterr().err
    for s in range(3):
        line = re.search(rf"\[plan\] co_comm/c2e_no_en_cl/s{s} +new .*", err).group(0)
        assert f" seed={s}" in line and " seeds=1 " in line
    assert "1 of 1 cells to train (3 runs: one-seed shards)" in err
    assert run.main(args) == 0
    err = capsys.readouterr().err
    assert err.count("training co_comm/c2e_no_en_cl/s") == 3 and "merged 3 shards" in err

    (cell,) = run.plan(run.parse(args))
    status, summary = run.cell_status(cell)
    assert status == "done" and summary["points"][0]["across_seeds"]["n_seeds"] == 3
    cell_dir = os.path.join(out, "co_comm", "c2e_no_en_cl")
    cfg = json.load(open(os.path.join(cell_dir, "config.json")))
    assert [m["seeds"] for m in cfg["merged_from"]] == [[0], [1], [2]]
    shard_dir = os.path.join(out, "shards", "co_comm", "c2e_no_en_cl")
    assert all(run._has_checkpoint(os.path.join(shard_dir, f"s{s}")) for s in range(3))
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    assert strip([r for r in rows_of(cell_dir) if r["seed"] == "2"]) == strip(rows_of(runs["b"]))

    assert run.main(args) == 0                                  # nothing left to train
    err = capsys.readouterr().err
    assert "training" not in err and "1/1 cells done" in err
    shutil.rmtree(cell_dir)                                     # the merge lost, shards kept
    assert run.main(args) == 0
    err = capsys.readouterr().err
    assert "training" not in err and "merged 3 shards" in err
    assert run.cell_status(cell)[0] == "done"

    other = str(tmp_path / "other")                             # a directory it cannot merge into
    os.makedirs(os.path.join(other, "co_comm", "c2e_no_en_cl"))
    open(os.path.join(other, "co_comm", "c2e_no_en_cl", "notes.txt"), "w").write("mine")
    assert run.main(ARGS + [f"out={other}", "shards=true"]) == 2
    err = capsys.readouterr().err
    assert "shards=true cannot merge into it" in err and "training" not in err
    assert not os.path.exists(os.path.join(other, "shards"))
    assert run.main(ARGS + [f"out={out}", "shards=maybe"]) == 2
    assert "shards='maybe': expected true or false" in capsys.readouterr().err
