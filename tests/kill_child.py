"""Child process of tests/test_train_resume.py: trains the fake learner and SIGKILLs itself at
a point the test chooses, like `kill -9` would.

    python tests/kill_child.py OUT_DIR MODE [resume]

MODE ``chunk:K``: die after chunk K's rows reached metrics.csv, before its checkpoint.
MODE ``ckpt:K``: die inside the K-th checkpoint write, after orbax wrote the temporary
directory and before it renamed it (the rename is what makes a checkpoint complete).
MODE ``none``: run to the end.
"""

from __future__ import annotations

import os
import signal
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

ARGV = ["env=co_comm", "episode_length=10", "n_envs=4", "episodes=48", "chunk_episodes=8",
        "algo.batch_size=64", "seeds=2", "progress=false", "ckpt_every=1",
        "keep_checkpoints=10"]


def die():
    os.kill(os.getpid(), signal.SIGKILL)


def main() -> None:
    import train_fakes
    from orbax.checkpoint._src.path import atomicity

    from c2e_jax.train import driver, outputs

    out, mode = sys.argv[1], sys.argv[2]
    resume = len(sys.argv) > 3 and sys.argv[3] == "resume"
    kind, _, k = mode.partition(":")
    calls = {"csv": 0, "ckpt": 0}
    if kind == "chunk":
        append = outputs.append_csv

        def append_then_die(*a, **kw):
            append(*a, **kw)
            calls["csv"] += 1
            if calls["csv"] == int(k):
                die()

        outputs.append_csv = append_then_die
    elif kind == "ckpt":
        finalize = atomicity.AtomicRenameTemporaryPath.finalize

        async def finalize_or_die(self, *a, **kw):
            # the items (state, meta) are finalised inside the step's temporary directory
            # first; the step directory's own rename comes last and completes the checkpoint
            if self.get_final().name.isdigit():
                calls["ckpt"] += 1
                if calls["ckpt"] == int(k):
                    die()
            return await finalize(self, *a, **kw)

        atomicity.AtomicRenameTemporaryPath.finalize = finalize_or_die
    argv = [f"resume={out}"] if resume else [*ARGV, f"out={out}"]
    cfg, is_resume = driver.resolve(argv)
    driver.train(cfg, resume=is_resume, learner=train_fakes.LEARNER, quiet=True)


if __name__ == "__main__":
    main()
