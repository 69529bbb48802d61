"""What a new user meets first: a run too short for one batch, episodes rounded up to a
multiple of n_envs, the cost estimate and the long-run guard, the compile line, a clean stop
on SIGTERM / SIGHUP, `--help`, and the one meaning of tau.

The runs use the tiny fake learner of `train_fakes` (the driver is what is checked); the
SIGTERM child is `tests/term_child.py`. Resumed and uninterrupted runs are the same compiled
program, so they are compared bitwise.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import pytest
import train_fakes
import trainer_checks

from c2e_jax import algos
from c2e_jax.train import checkpoint as ck
from c2e_jax.train import cost, driver
from c2e_jax.train.cli import help_text, learner_fields, parse_args
from c2e_jax.train.config import ConfigError

pytestmark = pytest.mark.e2e  # end to end: left out of make test-fast (docs/testing.md)

FAKE = train_fakes.LEARNER
HERE = os.path.dirname(os.path.abspath(__file__))


# ------------------------------------------------------------------ short and rounded runs
def test_a_run_too_short_for_one_batch_runs_and_says_no_update_will_run(tmp_path):
    cfg = parse_args(["env=co_comm", "episodes=24", "progress=false", f"out={tmp_path}"])
    notes = driver.run_notes(cfg)
    note = next(n for n in notes if "no update will run" in n)
    assert "600 transitions" in note and "batch_size=1024" in note
    # the fix it names works: that many episodes give updates, one iteration fewer none
    need = int(re.search(r"episodes>=(\d+)", note).group(1))
    assert need == 48
    s = driver.train(cfg, learner=FAKE, quiet=True)
    assert s["episodes_done"] == 24
    rows = trainer_checks.csv_rows(tmp_path / "metrics.csv")
    assert all(r["updates"] == "0" for r in rows)
    enough = parse_args(["env=co_comm", f"episodes={need}", "progress=false",
                         f"out={tmp_path / 'enough'}"])
    assert not any("no update" in n for n in driver.run_notes(enough))
    driver.train(enough, learner=FAKE, quiet=True)
    rows = trainer_checks.csv_rows(tmp_path / "enough" / "metrics.csv")
    assert int(rows[-1]["updates"]) > 0
    fewer = parse_args(["env=co_comm", f"episodes={need - 12}"])
    assert any("no update will run" in n for n in driver.run_notes(fewer))


def test_episodes_rounded_up_to_a_multiple_of_n_envs_are_reported(tmp_path, capsys):
    cfg = parse_args(["env=co_comm", "episodes=41", "algo.batch_size=64", "progress=false",
                      f"out={tmp_path}"])
    assert any("episodes=41 rounded up to 48" in n for n in driver.run_notes(cfg))
    assert not any("rounded" in n for n in driver.run_notes(
        parse_args(["env=co_comm", "episodes=48"])))
    s = driver.train(cfg, learner=FAKE)
    err = capsys.readouterr().err
    assert "episodes=48 " in err and "rounded up to 48" in err
    assert s["episodes_done"] == 48


# ------------------------------------------------------------------------- cost estimate
def test_cost_estimate_is_printed_and_scales_with_the_run():
    small = parse_args(["env=co_comm", "episodes=600"])
    assert any(n.startswith("estimate: co_comm, c2e, 600 episodes x 1 seed ~")
               for n in driver.run_notes(small))
    e = cost.estimate_seconds
    assert e(parse_args(["env=co_comm", "episodes=1200"])) > e(small)
    assert e(parse_args(["env=co_comm", "episodes=600", "seeds=5"])) > 4 * (
        e(small) - cost.COMPILE_S)
    k1 = e(parse_args(["env=co_comm", "episodes=600", "algo=c2e_no_en_cl"]))
    assert k1 < e(small)
    # w/o En pays one member's InfoNCE (on Co-TC ~1.6 s per episode against 0.57 without)
    tc = {a: e(parse_args(["env=co_tc", "episodes=600", f"algo={a}"]))
          for a in ("c2e_no_en_cl", "c2e_no_en", "c2e_no_cl", "c2e", "c2e_fast")}
    assert tc["c2e_no_en_cl"] < tc["c2e_no_en"] < tc["c2e"]
    assert tc["c2e_no_cl"] < tc["c2e_fast"] < tc["c2e"]
    assert e(parse_args(["env=co_tc", "episodes=600"])) > e(parse_args(
        ["env=rover_tower", "episodes=600"])) > e(small)
    assert e(small, platform="gpu") is None
    assert cost.human(4 * 86400) == "4.0 days" and cost.human(30) == "30 s"


def test_a_long_run_from_a_terminal_needs_explicit_episodes_or_yes():
    preset = parse_args(["env=co_tc"])   # 50,000 episodes of the task preset
    with pytest.raises(ConfigError, match=r"co_tc, c2e, 50,004 episodes \(task preset\) x 1 "
                                          r"seed ~ .* days.*episodes=.*yes=true"):
        driver.confirm_long_run(preset, {"env"}, interactive=True)
    driver.confirm_long_run(preset, {"env"}, interactive=False)       # scripts, CI
    explicit = parse_args(["env=co_tc", "episodes=50000"])
    driver.confirm_long_run(explicit, {"env", "episodes"}, interactive=True)
    driver.confirm_long_run(parse_args(["env=co_comm", "episodes=600"]), {"env"},
                            interactive=True)                          # short: no question


def test_main_accepts_yes_true_and_refuses_a_long_terminal_run(monkeypatch, capsys):
    started = []
    monkeypatch.setattr(driver, "train", lambda cfg, resume=False: started.append(cfg) or {})
    monkeypatch.setattr(sys.stdin, "isatty", lambda: True, raising=False)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert driver.main(["env=co_tc", "out=/nonexistent/never"]) == 2
    assert "yes=true" in capsys.readouterr().err and not started
    assert driver.main(["env=co_tc", "yes=true", "out=/nonexistent/never"]) == 0
    assert started and started[0].total_episodes == 50_000


def test_compile_line_and_first_progress_line_come_before_the_first_chunk(tmp_path, capsys,
                                                                          monkeypatch):
    cfg = parse_args(["env=co_comm", "episodes=24", "algo.batch_size=64", f"out={tmp_path}"])
    seen = []
    orig = driver.Progress.update

    def spy(self, episode, reward, note=""):
        seen.append(capsys.readouterr().err)   # what was printed before the first chunk ended
        return orig(self, episode, reward, note)

    monkeypatch.setattr(driver.Progress, "update", spy)
    driver.train(cfg, learner=FAKE)
    before = seen[0]
    assert "[train] compiling the training program" in before
    assert re.search(r"\[train\] compiled (in [\d.]+ s|\(cached\))", before)
    assert re.search(r"0/24 ep .*ETA ~\d\d:\d\d:\d\d \(estimate\)", before)


# ------------------------------------------------------------------------ SIGTERM, SIGHUP
def _wait_for_rows(path, n, proc, timeout=180.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            return False
        if os.path.exists(path):
            with open(path) as f:
                if sum(1 for _ in f) - 1 >= n:
                    return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_mid_chunk_checkpoints_and_the_run_resumes_exactly(tmp_path, sig):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([HERE, os.getcwd()])}
    proc = subprocess.Popen([sys.executable, os.path.join(HERE, "term_child.py"), str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        # two seeds x 2 iterations per chunk: 4 rows a chunk; signal inside the third chunk
        assert _wait_for_rows(out / "metrics.csv", 8, proc), proc.communicate()[1][-2000:]
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig, err[-2000:]
    steps = ck.steps(str(out))
    assert steps and steps[-1] < 20, steps                 # stopped early, checkpoint kept
    summary = driver.outputs.read_json(str(out / "summary.json"))
    assert summary["interrupted"] and summary["signal"] == signal.Signals(sig).name
    assert summary["episodes_done"] == steps[-1] * 4
    sys.path.insert(0, HERE)
    import term_child

    cfg, resume = driver.resolve([f"resume={out}"])
    assert resume
    driver.train(cfg, resume=True, learner=FAKE, quiet=True)
    ref = parse_args([*term_child.ARGV, f"out={tmp_path / 'ref'}"])
    driver.train(ref, learner=FAKE, quiet=True)
    bad = trainer_checks.unequal_leaves(trainer_checks.restore_final(ref, FAKE)[0],
                                        trainer_checks.restore_final(cfg, FAKE)[0])
    assert not bad, bad[:5]
    assert trainer_checks.csv_rows(out / "metrics.csv") == trainer_checks.csv_rows(
        tmp_path / "ref" / "metrics.csv")


def test_exit_status_of_a_signalled_run():
    assert driver.exit_status({"interrupted": True, "signal": "SIGTERM"}) == 143
    assert driver.exit_status({"interrupted": True, "signal": "SIGHUP"}) == 129
    assert driver.exit_status({"interrupted": True}) == 130
    assert driver.exit_status({"interrupted": False}) == 0


# ---------------------------------------------------------------------------------- help
def _norm(s: str) -> str:
    return " ".join(s.split())


def test_help_starts_with_examples_and_has_no_cut_sentences_markup_or_history():
    text = help_text()
    head = text.splitlines()[:12]
    assert head[0].startswith("usage:") and "Examples:" in head
    flat = _norm(text)
    for learner in algos.learners():
        for name, (_tp, _d, h) in learner_fields(learner.config_cls).items():
            assert h, f"{learner.name}.{name} has no help"
            assert _norm(h) in flat, f"{learner.name}.{name}: help cut or missing"
    assert "``" not in text and "§" not in text and ":class:" not in text
    assert not re.search(r"20\d\d-\d\d-\d\d", text), "a date in --help"
    assert "reproduction.md" not in text
    # the value-based learners' shared fields are printed once
    assert text.count("algo.epsilon_anneal ") == 1 and text.count("algo.target_update ") == 1


def test_help_filtered_by_algo_shows_only_that_learner():
    q = help_text("qmix")
    assert "algo.mixing_embed" in q and "algo.epsilon_anneal" in q
    assert "algo.ensemble_size " not in q and "algo.gumbel_temperature" not in q
    assert "  maddpg " not in q and "  qmix " in q
    c = help_text("maac")
    assert "algo.ensemble_size " in c and "algo.mixing_embed" not in c
    with pytest.raises(ConfigError, match="unknown algo"):
        help_text("qmixx")


def test_main_help_with_algo(capsys):
    assert driver.main(["--help", "algo=iql"]) == 0
    out = capsys.readouterr().out
    assert "algo.reward " in out and "algo.ensemble_size " not in out


# ------------------------------------------------------------------------------------ tau
def test_tau_is_one_keep_factor_and_rate_names_are_refused():
    for key in ("algo.target_rate", "algo.polyak_rate", "sweep.target_rate"):
        with pytest.raises(ConfigError, match=r"keep factor.*tau=1-r"):
            parse_args([f"{key}=0.005" if key.startswith("algo") else f"{key}=[0.005]"])
    cfg = parse_args(["algo.tau=0.005"])
    assert any("keep factor" in n and "algo.tau=0.995" in n for n in driver.run_notes(cfg))
    assert not any("keep factor" in n for n in driver.run_notes(parse_args([])))
    for learner in algos.learners():
        f = learner_fields(learner.config_cls).get("tau")
        if f is not None:
            assert "keep factor" in f[2], learner.name


# ------------------------------------------------------------------- report and plan lines
def test_report_prints_the_headline_table(tmp_path, capsys):
    import shutil

    from experiments import report

    src = os.path.join(os.path.dirname(HERE), "docs", "results", "campaign_cpu_rover_tower")
    shutil.copytree(src, tmp_path / "c", ignore=shutil.ignore_patterns("*.gif"))
    assert report.main([str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["task", "method", "ours"]
    maac = next(ln for ln in lines if " MAAC " in ln)
    assert re.search(r"rover_tower\s+MAAC\s+\+0\.\d{3} ± 0\.\d{3}\s+5 x 3,000\s+\+4\.56 ± 1\.25"
                     r"\s+below", maac), maac
    assert lines[-1].startswith("report: ") and lines[-1].endswith("report.md")


def test_plan_prints_each_cells_cost_and_the_total(tmp_path, capsys):
    from experiments import run

    assert run.run(["table2", "budget=cpu", "tasks=[co_comm]", "algos=[iql,c2e]",
                    "plan=true", f"out={tmp_path}"]) == 0
    err = capsys.readouterr().err
    iql = next(ln for ln in err.splitlines() if "co_comm/iql" in ln)
    assert re.search(r"new\s+~\s*\d+ min", iql), iql
    assert re.search(r"\[plan\] 2 of 2 cells to train, estimated ~\d+ min on the 2-core", err)


def test_one_version_number():
    import importlib.metadata

    import c2e_jax

    root = os.path.dirname(HERE)
    with open(os.path.join(root, "pyproject.toml")) as f:
        py = f.read()
    assert 'dynamic = ["version"]' in py and 'attr = "c2e_jax.__version__"' in py
    assert not re.search(r'^version\s*=\s*"', py, re.M)
    with open(os.path.join(root, "CITATION.cff")) as f:
        cff = f.read()
    assert re.search(r"^version: (\S+)$", cff, re.M).group(1) == c2e_jax.__version__
    assert importlib.metadata.version("c2e-jax") == c2e_jax.__version__
    assert os.path.exists(os.path.join(root, "LICENSE"))
