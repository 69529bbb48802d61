"""Test-only wrapper: ``python tests/exp_killable.py EXPERIMENT key=value ...`` runs
`experiments.run.main` and SIGKILLs its own process at a deterministic point set by the
environment variable ``EXP_KILL``:

* ``cell:N``: when the runner is about to train its N-th cell of this process (0-based), i.e.
  between cells, after the earlier cells' summary.json were written;
* ``chunk:N``: right after the N-th chunk of this process appended its rows to a cell's
  metrics.csv (1-based), i.e. inside a cell, before that chunk's checkpoint is written.

Unset: a plain `experiments.run` call.
"""

from __future__ import annotations

import os
import signal
import sys


def _die() -> None:
    sys.stderr.flush()
    os.kill(os.getpid(), signal.SIGKILL)


def install(spec: str) -> None:
    """Patch the kill point described by `spec` (see the module docstring)."""
    from c2e_jax.train import outputs
    from experiments import run

    kind, _, n = spec.partition(":")
    if kind not in ("cell", "chunk") or not n.isdigit():
        raise SystemExit(f"EXP_KILL={spec!r}: expected cell:N or chunk:N")
    n = int(n)
    count = [0]
    if kind == "cell":
        orig_cell = run.run_cell

        def run_cell(*a, **k):
            if count[0] == n:
                _die()
            count[0] += 1
            return orig_cell(*a, **k)

        run.run_cell = run_cell
    else:
        orig_append = outputs.append_csv

        def append_csv(*a, **k):
            orig_append(*a, **k)
            count[0] += 1
            if count[0] == n:
                _die()

        outputs.append_csv = append_csv


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if os.environ.get("EXP_KILL"):
        install(os.environ["EXP_KILL"])
    from experiments import run as _run

    raise SystemExit(_run.main(sys.argv[1:]))
