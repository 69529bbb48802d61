"""The parity checker on the golden traces of the original envs (float64, tol 1e-6)."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import envs_jax
from envs_jax import parity

DATA = pathlib.Path(__file__).parent / "data"
FILES = {t: DATA / f"{t}_traces.npz" for t in ("co_comm", "rover_tower", "co_tc")}


@pytest.mark.parametrize("task", [t for t in FILES if t in envs_jax.TASKS])
def test_golden_trace_passes(task, capsys):
    assert parity.main([str(FILES[task])]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["task"] == task
    assert res["pass"], res
    assert res["episodes"] == 16
    assert all(v <= 1e-6 for v in res["max_abs_err"].values())


def test_checker_detects_a_corrupted_trace():
    d = dict(np.load(FILES["co_comm"]))
    d["rewards"] = d["rewards"].copy()
    d["rewards"][3, 10, 1] += 1e-3
    res = parity.check_arrays(d)
    assert not res["pass"]
    assert abs(res["max_abs_err"]["rewards"] - 1e-3) < 1e-9


def test_cli_exit_codes(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, foo=np.zeros(3))
    garbage = tmp_path / "garbage.npz"
    garbage.write_text("not an npz")
    d = dict(np.load(FILES["co_comm"]))
    del d["vel"]
    missing = tmp_path / "missing.npz"
    np.savez(missing, **d)
    for f, reason in ((bad, "unknown task"), (garbage, "cannot read"), (missing, "missing")):
        out = subprocess.run([sys.executable, "-m", "envs_jax.parity", str(f)],
                             capture_output=True, text=True)
        assert out.returncode != 0
        assert reason in out.stderr
        assert json.loads(out.stdout.strip().splitlines()[-1])["pass"] is False
