"""Child process of tests/test_train_first_contact.py: trains the fake learner with every
chunk slowed down, so that the parent's SIGTERM (or SIGHUP) lands in the middle of a chunk, as
`timeout`, `kill` or a SLURM preemption would. Exits with the driver's exit status.

    python tests/term_child.py OUT_DIR
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

ARGV = ["env=co_comm", "episode_length=10", "n_envs=4", "episodes=80", "chunk_episodes=8",
        "algo.batch_size=64", "seeds=2", "progress=false", "ckpt_every=1",
        "keep_checkpoints=20"]
CHUNK_SLEEP_S = 0.4


def main() -> None:
    import dataclasses

    import train_fakes

    from c2e_jax.train import driver, trainer

    make = trainer.make_train

    def slow_make_train(*a, **kw):
        tr = make(*a, **kw)
        chunk = tr.run_chunk

        class Slow:  # the jitted chunk, with a pause before it runs (lower() passes through)
            def __call__(self, state, n):
                time.sleep(CHUNK_SLEEP_S)
                return chunk(state, n)

            def lower(self, *args):
                return chunk.lower(*args)

        return dataclasses.replace(tr, run_chunk=Slow())

    trainer.make_train = slow_make_train
    cfg, resume = driver.resolve([*ARGV, f"out={sys.argv[1]}"])
    summary = driver.train(cfg, resume=resume, learner=train_fakes.LEARNER, quiet=True)
    sys.exit(driver.exit_status(summary))


if __name__ == "__main__":
    main()
