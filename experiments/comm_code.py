"""What a Co-Comm speaker says, and how well its listener follows, from a run's checkpoint.

    python -m experiments.comm_code run=DIR [episodes=300] [step=-1] [seed=0]

Co-Comm is a signalling game: the speaker sees only the goal colour and emits one of 3
symbols, the listener sees the symbol and moves. A seed can stall in one of two local optima
of that game (docs/results/reproduction.md section 1r): the speaker's code merges two goals
into one symbol (the listener then cannot tell them apart), or the code is complete but the
listener has not learned to follow one symbol. This tool restores the latest (or ``step=``)
checkpoint of a Co-Comm run directory, plays ``episodes`` evaluation episodes per run of the
directory and per policy mode (greedy, stochastic), and prints one JSON line per run:

- ``channel``: [3 goals, 3 symbols], the frequency of each symbol given the goal over all
  steps (rows sum to 1);
- ``mi_bits``: the mutual information between goal and symbol in bits under the empirical
  goal distribution (log2 3 = 1.585 for a complete code, 0.918 for a code that merges two
  of three equally likely goals, 0 for a constant symbol);
- ``per_goal_reward``: the listener's mean reward per step for each goal (NaN for a goal that
  no episode drew); a complete code with one goal far below the others is a listener that
  has not learned to follow that symbol.

Exit codes: 0 printed, 2 bad arguments, a run that is not Co-Comm, or a missing or corrupt
checkpoint.
"""

from __future__ import annotations

import json
import sys

import numpy as np

FIELDS = {
    "run": (str, "", "run directory of a Co-Comm run written by c2e_jax.train (required)"),
    "episodes": (int, 300, "evaluation episodes per run and mode"),
    "step": (int, -1, "checkpoint iteration to load (-1 = latest)"),
    "seed": (int, 0, "seed of the evaluation episodes"),
}


def speaker_code(goals, symbols, n_goals: int = 3, n_symbols: int = 3) -> dict:
    """The speaker's code from one rollout.

    Args:
      goals: int [E], the goal landmark of each episode.
      symbols: int [T, E], the speaker's action at every step of each episode.
    Returns {"channel": [n_goals, n_symbols] P(symbol | goal) (a row of zeros for a goal no
    episode drew), "mi_bits": float, I(goal; symbol) in bits}.
    """
    goals = np.asarray(goals)
    symbols = np.asarray(symbols)
    if goals.ndim != 1 or symbols.ndim != 2 or symbols.shape[1] != goals.shape[0]:
        raise ValueError(f"speaker_code: goals [E] and symbols [T, E] expected, got "
                         f"{goals.shape} and {symbols.shape}")
    g = np.broadcast_to(goals[None, :], symbols.shape).ravel()
    counts = np.zeros((n_goals, n_symbols))
    np.add.at(counts, (g, symbols.ravel()), 1.0)
    joint = counts / counts.sum()
    p_goal, p_symbol = joint.sum(1, keepdims=True), joint.sum(0, keepdims=True)
    nz = joint > 0
    mi = float(np.sum(joint[nz] * np.log2(joint[nz] / (p_goal @ p_symbol)[nz])))
    rows = counts.sum(1, keepdims=True)
    channel = np.divide(counts, rows, out=np.zeros_like(counts), where=rows > 0)
    return {"channel": channel, "mi_bits": mi}


def per_goal_reward(goals, rewards, n_goals: int = 3) -> np.ndarray:
    """[n_goals] mean reward per step of the episodes with each goal (NaN where none).

    Args:
      goals: int [E]; rewards: [T, E, N] (the agents' rewards, averaged over T and N)."""
    ep = np.asarray(rewards).mean(axis=(0, 2))                                  # [E]
    goals = np.asarray(goals)
    return np.array([ep[goals == k].mean() if np.any(goals == k) else np.nan
                     for k in range(n_goals)])


def analyse(run_dir: str, episodes: int = 300, step: int = -1, seed: int = 0) -> list[dict]:
    """One dict per run of `run_dir` (seed/sweep-point order of metrics.csv) and mode."""
    import jax

    from c2e_jax.evaluate import load_run, rollout
    from c2e_jax.train.config import ConfigError

    tr, state, step = load_run(run_dir, step)
    if tr.env.name != "co_comm":
        raise ConfigError(f"run={run_dir!r}: env {tr.env.name!r} has no speaker "
                          "(accepted: a co_comm run)")
    out = []
    for explore in (False, True):
        fn = jax.jit(lambda ls, k, e=explore: rollout(tr.env, tr.learner, ls, k, episodes, e))
        for index in range(tr.num_runs):
            lstate = jax.tree.map(lambda x, i=index: x[i], state.runs.learner)
            trace = fn(lstate, jax.random.PRNGKey(seed))
            goals = np.asarray(trace["states"].goal[0])                          # [E]
            code = speaker_code(goals, np.asarray(trace["actions"][:, :, 0]))
            out.append({"run": run_dir, "checkpoint": int(step), "index": index,
                        "mode": "stochastic" if explore else "greedy",
                        "reward_per_step": float(np.asarray(trace["rewards"]).mean()),
                        "mi_bits": round(code["mi_bits"], 4),
                        "channel": np.round(code["channel"], 3).tolist(),
                        "per_goal_reward": [round(float(v), 4) for v in
                                            per_goal_reward(goals, trace["rewards"])]})
    return out


def main(argv: list[str] | None = None) -> int:
    from c2e_jax.train.checkpoint import CheckpointError
    from c2e_jax.train.cli import parse_fields, wants_help
    from c2e_jax.train.config import ConfigError

    argv = sys.argv[1:] if argv is None else list(argv)
    if wants_help(argv, "python -m experiments.comm_code run=DIR [key=value ...]", FIELDS):
        return 0
    try:
        args = parse_fields(argv, FIELDS)
        if not args["run"]:
            raise ConfigError("run: required (run=DIR of a Co-Comm training run)")
        if args["episodes"] < 1:
            raise ConfigError(f"episodes={args['episodes']}: must be >= 1")
        rows = analyse(args["run"], args["episodes"], args["step"], args["seed"])
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for r in rows:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
