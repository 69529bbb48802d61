"""`python -m c2e_jax.train env=co_comm seeds=5 episodes=3000 out=runs/x`: the training driver.

The compiled program (`c2e_jax.train.trainer`) runs chunks of `chunk_episodes` episodes; between
chunks this driver appends `metrics.csv` rows, updates the progress bar and writes orbax
checkpoints. Nothing inside a chunk returns to Python. At the end (or on Ctrl-C) it writes
`summary.json` and `curves.png`. See docs/training.md.

Programmatic use: ``train(cfg)`` with a `TrainConfig` from `c2e_jax.train.cli.parse_args`.
Exit codes of `main`: 0 done, 2 bad arguments / checkpoint, 130 interrupted (checkpoint
written; continue with ``resume=DIR``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import sys
import time

from c2e_jax.train import outputs, replay
from c2e_jax.train.checkpoint import CheckpointError
from c2e_jax.train.cli import RESUME_OVERRIDABLE, help_text, parse_args
from c2e_jax.train.config import ConfigError, TrainConfig


# ------------------------------------------------------------------------ memory check
def available_memory_bytes() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def replay_memory(cfg: TrainConfig, env) -> dict:
    bpt = replay.bytes_per_transition(env.num_agents, env.max_obs_dim)
    total = bpt * cfg.capacity * cfg.num_runs
    return {"bytes_per_transition": bpt, "capacity": cfg.capacity, "runs": cfg.num_runs,
            "total_bytes": total}


def check_memory(cfg: TrainConfig, env) -> dict:
    mem = replay_memory(cfg, env)
    avail = available_memory_bytes()
    if mem["total_bytes"] > cfg.max_memory_fraction * avail:
        raise ConfigError(
            f"buffer_capacity={cfg.capacity}: the replay buffers need "
            f"{mem['bytes_per_transition']} B/transition x {cfg.capacity} x {cfg.num_runs} runs"
            f" = {mem['total_bytes'] / 2**30:.2f} GiB, more than max_memory_fraction="
            f"{cfg.max_memory_fraction} of the {avail / 2**30:.2f} GiB available; lower "
            "buffer_capacity or seeds")
    return mem


def _gib(b: float) -> str:
    return f"{b / 2**30:.2f} GiB" if b >= 2**30 else f"{b / 2**20:.1f} MiB"


# -------------------------------------------------------------------------- progress bar
class Progress:
    """A one-line progress bar on stderr: episodes, %, episodes/s, ETA, latest reward."""

    def __init__(self, total: int, start: int, enabled: bool):
        self.total, self.start, self.enabled = total, start, enabled
        self.tty = sys.stderr.isatty()
        self.t_first = None   # time when the first (compiling) chunk finished
        self.ep_first = start

    def update(self, episode: int, reward: float, note: str = "") -> None:
        if not self.enabled:
            return
        now = time.time()
        if self.t_first is None:
            self.t_first, self.ep_first = now, episode
            rate = math.nan
        else:
            rate = (episode - self.ep_first) / max(now - self.t_first, 1e-9)
        frac = episode / max(self.total, 1)
        width = 24
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        eta = (self.total - episode) / rate if rate == rate and rate > 0 else math.nan
        eta_s = time.strftime("%H:%M:%S", time.gmtime(eta)) if eta == eta else "--:--:--"
        rate_s = f"{rate:6.1f} ep/s" if rate == rate else "  (compiled)"
        line = (f"[{bar}] {episode:>7d}/{self.total} ep {100 * frac:5.1f}% {rate_s} "
                f"ETA {eta_s}  r/step {reward:+.4f} {note}")
        end = "\r" if self.tty and episode < self.total else "\n"
        print(line, end=end, file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------ driver
def _nan_to_none(rows):
    return [{k: (None if isinstance(v, float) and v != v else v) for k, v in r.items()}
            for r in rows]


def _none_to_nan(rows):
    return [{k: (math.nan if v is None else v) for k, v in r.items()} for r in rows]


def write_config(path: str, cfg: TrainConfig, lcfg, env, mem: dict) -> None:
    import jax

    from c2e_jax import __version__

    outputs.write_json(path, {
        "train": cfg.to_dict(),
        "learner": dataclasses.asdict(lcfg),
        "resolved": {"episode_length": cfg.T, "episodes": cfg.total_episodes,
                     "iterations": cfg.num_iterations, "capacity": cfg.capacity,
                     "num_runs": cfg.num_runs, "sweep_points": cfg.sweep_points,
                     "replay_memory": mem},
        "env": {"name": cfg.env, "agent_names": list(env.agent_names),
                "obs_dims": list(env.obs_dims), "action_dims": list(env.action_dims)},
        "versions": {"c2e_jax": __version__, "jax": jax.__version__},
    })


def train(cfg: TrainConfig, resume: bool = False, env=None, learner=None,
          max_chunks: int | None = None, quiet: bool = False) -> dict:
    """Run (or resume) the training described by `cfg`; returns summary.json's content.

    `max_chunks` stops after that many chunks of this call (with a checkpoint), as a
    Ctrl-C would; used by the resume tests.
    """
    import jax

    from c2e_jax.train import checkpoint as ck
    from c2e_jax.train.trainer import make_train, run_seeds

    log = (lambda *a: None) if quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    out = cfg.out_dir
    os.makedirs(out, exist_ok=True)
    tr = make_train(cfg, env=env, learner=learner)
    mem = replay_memory(cfg, tr.env)
    log(f"[train] {cfg.env} algo={cfg.algo} runs={cfg.num_runs} ({cfg.seeds} seeds x "
        f"{len(cfg.sweep_points)} sweep points) episodes={cfg.total_episodes} T={cfg.T} "
        f"E={cfg.n_envs} -> {out}")
    log(f"[train] replay: {mem['bytes_per_transition']} B/transition x {mem['capacity']} "
        f"capacity x {mem['runs']} runs = {_gib(mem['total_bytes'])}")
    write_config(os.path.join(out, "config.json"), cfg, tr.lcfg, tr.env, mem)

    fp = ck.fingerprint(cfg.to_dict(), json.loads(json.dumps(dataclasses.asdict(tr.lcfg))),
                        tr.spec)
    seeds = run_seeds(cfg)
    points = cfg.sweep_points
    agent_names = list(tr.env.agent_names)
    metric_names = tuple(tr.learner.metric_names)
    cols = outputs.columns(agent_names, metric_names, list(points[0]))
    csv_path = os.path.join(out, "metrics.csv")

    if resume:
        abstract = jax.eval_shape(tr.init)
        state, meta, step = ck.restore(out, abstract, fp, cfg.resume_step)
        rows = _none_to_nan(meta["rows"])
        wall0 = float(meta["wall_s"])
        outputs.write_csv(csv_path, rows, cols)
        log(f"[train] resumed from checkpoint {step} (episode {step * cfg.n_envs})")
    else:
        state = tr.init()
        rows, wall0 = [], 0.0
        if os.path.exists(csv_path):
            os.remove(csv_path)
        outputs.write_csv(csv_path, [], cols)
    mngr = ck.manager(out, keep=cfg.keep_checkpoints)

    it = int(state.iteration)
    n_iters = cfg.num_iterations
    if it > n_iters:
        raise ConfigError(f"episodes={cfg.total_episodes}: the checkpoint is already at "
                          f"episode {it * cfg.n_envs}")
    chunk_iters = max(1, cfg.chunk_episodes // cfg.n_envs)
    prog = Progress(n_iters * cfg.n_envs, it * cfg.n_envs, cfg.progress and not quiet)

    stop = {"flag": False}
    old_handler = None

    def on_sigint(signum, frame):
        if stop["flag"]:
            raise KeyboardInterrupt
        stop["flag"] = True
        print("\n[train] Ctrl-C: finishing this chunk, then writing a checkpoint "
              "(press again to abort without one)", file=sys.stderr, flush=True)

    try:
        old_handler = signal.signal(signal.SIGINT, on_sigint)
    except ValueError:  # not the main thread
        old_handler = None

    def save(state):
        meta = {"fingerprint": fp, "rows": _nan_to_none(rows), "wall_s": wall,
                "iteration": int(state.iteration), "episode": int(state.iteration) * cfg.n_envs}
        ck.save(mngr, int(state.iteration), state, meta)

    t_start = time.time()
    wall = wall0
    chunks = 0
    interrupted = False
    try:
        while it < n_iters:
            n = min(chunk_iters, n_iters - it)
            state, logs = tr.run_chunk(state, n)
            logs = jax.device_get(logs)
            wall = wall0 + time.time() - t_start
            new = outputs.chunk_rows(logs, first_iteration=it, n_envs=cfg.n_envs, seeds=seeds,
                                     points=points, agent_names=agent_names,
                                     metric_names=metric_names, wall_s=wall)
            rows += new
            outputs.append_csv(csv_path, new, cols)
            it += n
            chunks += 1
            last = [r["reward_per_step"] for r in new[-cfg.num_runs:]]
            prog.update(it * cfg.n_envs, sum(last) / len(last),
                        f"upd {int(logs['updates'][-1])}")
            done = it >= n_iters
            halt = stop["flag"] or (max_chunks is not None and chunks >= max_chunks)
            if done or halt or chunks % cfg.ckpt_every == 0:
                save(state)
            if halt and not done:
                interrupted = True
                break
    finally:
        if old_handler is not None:
            signal.signal(signal.SIGINT, old_handler)
        mngr.close()

    summary = outputs.summarize(rows, seeds, points)
    summary.update({"env": cfg.env, "algo": cfg.algo, "episodes_done": it * cfg.n_envs,
                    "episodes_planned": n_iters * cfg.n_envs, "wall_s": wall,
                    "interrupted": interrupted})
    outputs.write_json(os.path.join(out, "summary.json"), summary)
    groups = {}
    for p, point in enumerate(points):
        label = cfg.algo + ("" if not point else " " + ",".join(f"{k}={v}"
                                                                for k, v in point.items()))
        groups[label] = [outputs.curve(rows, s, p) for s in dict.fromkeys(seeds)]
    outputs.plot_curves(os.path.join(out, "curves.png"), groups,
                        title=f"{cfg.env}: reward per step, mean ± std over seeds")
    if interrupted:
        log(f"[train] stopped at episode {it * cfg.n_envs}; checkpoint written; continue with "
            f"python -m c2e_jax.train resume={out}")
    else:
        log(f"[train] done: r_avg {summary['r_avg']:+.4f} r_std {summary['r_std']:.4f} "
            f"(wall {wall:.0f} s) -> {out}")
    return summary


def _saved_train_config(run_dir: str) -> TrainConfig | None:
    try:
        with open(os.path.join(run_dir, "config.json")) as f:
            return TrainConfig.from_dict(json.load(f)["train"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def _program_fields(cfg: TrainConfig) -> dict:
    d = cfg.to_dict()
    for k in ("out", "resume", "resume_step", "progress", "ckpt_every", "keep_checkpoints",
              "max_memory_fraction"):
        d.pop(k, None)
    return d


def load_run_config(run_dir: str, key: str) -> TrainConfig:
    """The TrainConfig saved in ``run_dir/config.json`` (``out`` pointing at ``run_dir``, the
    resolved replay capacity); ``key`` names the CLI key in the error message."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise ConfigError(f"{key}={run_dir!r}: no config.json there (not a run dir)")
    with open(path) as f:
        saved = json.load(f)
    cfg = TrainConfig.from_dict(saved["train"])
    return dataclasses.replace(cfg, out=run_dir,
                               buffer_capacity=int(saved["resolved"]["capacity"]))


def resolve(argv: list[str]) -> tuple[TrainConfig, bool]:
    """argv -> (config, resume?) with every check that needs no compilation."""
    import envs_jax

    resume_dir = None
    for a in argv:
        if a.startswith("resume="):
            resume_dir = a.split("=", 1)[1]
    if resume_dir:
        base = dataclasses.replace(load_run_config(resume_dir, "resume"), resume=resume_dir)
        cfg = parse_args(argv, base=base)
    else:
        cfg = parse_args(argv)
        if os.path.isdir(os.path.join(cfg.out_dir, "checkpoints")) and os.listdir(
                os.path.join(cfg.out_dir, "checkpoints")):
            prev = _saved_train_config(cfg.out_dir)
            same = prev is not None and _program_fields(prev) == _program_fields(cfg)
            if not same:
                raise ConfigError(
                    f"out={cfg.out_dir!r}: already holds a run with another config; continue "
                    f"it with resume={cfg.out_dir} or choose another out")
            # the same command again (e.g. `make train` twice): continue / finish that run
            print(f"[train] {cfg.out_dir} holds a run with this config: resuming it",
                  file=sys.stderr)
            keep = [a for a in argv if a.split("=", 1)[0] in RESUME_OVERRIDABLE]
            return resolve([f"resume={cfg.out_dir}", *keep])
    try:
        env = envs_jax.make(cfg.env, episode_length=cfg.T)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"env={cfg.env!r}: {e}") from None
    check_memory(cfg, env)
    return cfg, bool(resume_dir)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(help_text())
        return 0
    try:
        cfg, resume = resolve(argv)
        summary = train(cfg, resume=resume)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 130 if summary.get("interrupted") else 0


if __name__ == "__main__":
    raise SystemExit(main())
