"""Parity checker: replay golden traces of the original envs and compare step by step.

Usage::

    python -m envs_jax.parity FILE.npz [FILE.npz ...] [--tol 1e-6]

For each file (format of ``tests/data/README_golden.md``) it detects the task, injects the
initial state of every episode, replays the recorded actions in float64 and compares, at
every step, observations, rewards, positions, velocities, communication and the discrete
task state (co_comm goal; rover_tower pairing and goals; co_tc treasure types, alive flags,
holdings). In co_tc the respawned treasures' positions and types (drawn from the original's
random stream) are copied from the trace after each step. Prints one JSON line per file and
exits non-zero on any failure, or with a one-line reason on a malformed/unknown file.
"""

from __future__ import annotations

import argparse
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

TOL = 1e-6


class TraceError(ValueError):
    """A trace file that is malformed or of an unknown task."""


def _detect_task(d: dict) -> str:
    if "treasure_type" in d:
        return "co_tc"
    if "listener_of_speaker" in d:
        return "rover_tower"
    if "goal" in d:
        return "co_comm"
    raise TraceError(
        "unknown task: none of the keys 'goal' (co_comm), 'listener_of_speaker' "
        "(rover_tower), 'treasure_type' (co_tc) is present"
    )


COMMON = ("init_pos", "init_vel", "init_comm", "init_obs", "actions", "obs", "rewards",
          "pos", "vel", "comm", "episode_length")
TASK_KEYS = {
    "co_comm": ("goal",),
    "rover_tower": ("listener_of_speaker", "goal_of_speaker"),
    "co_tc": ("init_treasure_type", "init_treasure_alive", "init_holding", "treasure_type",
              "treasure_alive", "holding"),
}


def _check_shapes(d: dict, env, task: str) -> tuple[int, int]:
    missing = [k for k in COMMON + TASK_KEYS[task] if k not in d]
    if missing:
        raise TraceError(f"{task} trace is missing keys {missing}")
    e, t, n = d["actions"].shape if d["actions"].ndim == 3 else (None, None, None)
    if e is None:
        raise TraceError(f"actions must be [E, T, n_agents], got shape {d['actions'].shape}")
    nd, ne, dc = env.max_obs_dim, env.n_entities, env.dim_c
    want = {
        "init_pos": (e, ne, 2), "init_vel": (e, ne, 2), "init_comm": (e, n, dc),
        "init_obs": (e, n, nd), "actions": (e, t, env.num_agents), "obs": (e, t, n, nd),
        "rewards": (e, t, n), "pos": (e, t, ne, 2), "vel": (e, t, ne, 2),
        "comm": (e, t, n, dc),
    }
    if task == "co_comm":
        want["goal"] = (e,)
    elif task == "rover_tower":
        want["listener_of_speaker"] = (e, 4)
        want["goal_of_speaker"] = (e, 4)
    else:
        for k in ("init_treasure_type", "init_treasure_alive", "init_holding"):
            want[k] = (e, 6)
        for k in ("treasure_type", "treasure_alive", "holding"):
            want[k] = (e, t, 6)
    for k, shape in want.items():
        if tuple(d[k].shape) != shape:
            raise TraceError(f"{task}: {k} has shape {tuple(d[k].shape)}, expected {shape}")
    if int(d["episode_length"]) != t:
        raise TraceError(f"episode_length {int(d['episode_length'])} != T = {t}")
    return e, t


def _initial_state(env, task: str, d: dict):
    common = dict(pos=d["init_pos"], vel=d["init_vel"], comm=d["init_comm"])
    if task == "co_comm":
        extra = dict(goal=d["goal"])
    elif task == "rover_tower":
        extra = dict(listener_of_speaker=d["listener_of_speaker"],
                     goal_of_speaker=d["goal_of_speaker"])
    else:
        extra = dict(treasure_type=d["init_treasure_type"],
                     treasure_alive=d["init_treasure_alive"], holding=d["init_holding"])
    args = {k: jnp.asarray(v) for k, v in {**common, **extra}.items()}
    return jax.vmap(lambda a: env.state_from_arrays(**a))(args)


def _discrete(task: str, state) -> dict[str, np.ndarray]:
    if task == "co_comm":
        return {"goal": np.asarray(state.goal)}
    if task == "rover_tower":
        return {"listener_of_speaker": np.asarray(state.listener_of_speaker),
                "goal_of_speaker": np.asarray(state.goal_of_speaker)}
    return {"treasure_type": np.asarray(state.treasure_type),
            "treasure_alive": np.asarray(state.treasure_alive).astype(np.int64),
            "holding": np.asarray(state.holding)}


def _golden_discrete(task: str, d: dict, t: int) -> dict[str, np.ndarray]:
    if task == "co_comm":
        return {"goal": d["goal"]}
    if task == "rover_tower":
        return {"listener_of_speaker": d["listener_of_speaker"],
                "goal_of_speaker": d["goal_of_speaker"]}
    return {k: d[k][:, t] for k in ("treasure_type", "treasure_alive", "holding")}


def check_arrays(d: dict, tol: float = TOL) -> dict:
    """Check one loaded trace (dict of numpy arrays); returns the JSON-able result dict.

    Runs in float64 (``jax.enable_x64`` is switched on for the duration of the call).
    Raises ``TraceError`` on a malformed or unknown trace.
    """
    import envs_jax

    task = _detect_task(d)
    with jax.enable_x64(True):
        try:
            n_ep, n_t = _check_shapes(d, envs_jax.make(task), task)
        except TraceError:
            raise
        except Exception as e:  # e.g. a scalar where an array is expected
            raise TraceError(f"{task}: malformed trace ({type(e).__name__}: {e})") from e
        if n_t < 1:
            raise TraceError(f"{task}: trace has no steps")
        env = envs_jax.make(task, episode_length=n_t)
        state = _initial_state(env, task, d)
        err = {"obs": 0.0, "rewards": 0.0, "pos": 0.0, "vel": 0.0, "comm": 0.0,
               "discrete": 0.0}

        def upd(name, a, b):
            a = np.asarray(a, np.float64)
            b = np.asarray(b, np.float64)
            diff = np.abs(a - b)
            m = float(np.max(diff)) if diff.size else 0.0
            if np.isnan(diff).any():
                m = float("inf")
            err[name] = max(err[name], m)

        obs0 = jax.vmap(env.observe)(state)
        upd("obs", obs0, d["init_obs"])
        step = jax.jit(jax.vmap(env.step))
        keys = jax.random.split(jax.random.PRNGKey(0), n_ep)
        for t in range(n_t):
            before = state
            obs, state, rew, _, _ = step(keys, state, jnp.asarray(d["actions"][:, t]))
            if task == "co_tc":
                state = _inject_respawns(before, state, d, t)
            upd("obs", obs, d["obs"][:, t])
            upd("rewards", rew, d["rewards"][:, t])
            upd("pos", state.pos, d["pos"][:, t])
            upd("vel", state.vel, d["vel"][:, t])
            upd("comm", state.comm, d["comm"][:, t])
            mine = _discrete(task, state)
            gold = _golden_discrete(task, d, t)
            for k in mine:
                upd("discrete", mine[k], gold[k])
    ok = all(v <= tol for v in err.values())
    return {"task": task, "episodes": int(n_ep), "steps": int(n_t),
            "max_abs_err": err, "tol": tol, "pass": bool(ok)}


def _inject_respawns(before, after, d: dict, t: int):
    """co_tc: copy position and type of treasures this step respawned from the trace."""
    respawned = ~np.asarray(before.treasure_alive)  # [E, 6]: dead before => respawned now
    pos = np.array(after.pos)
    ttype = np.array(after.treasure_type)
    gold_pos = d["pos"][:, t, 8:]
    gold_type = d["treasure_type"][:, t]
    pos[:, 8:][respawned] = gold_pos[respawned]
    ttype[respawned] = gold_type[respawned]
    return after.replace(pos=jnp.asarray(pos), treasure_type=jnp.asarray(ttype, jnp.int32))


def check_file(path: str, tol: float = TOL) -> dict:
    """Load and check one ``.npz`` trace file; adds ``file`` to the result."""
    try:
        with np.load(path) as z:
            d = {k: z[k] for k in z.files}
    except Exception as e:  # unreadable / not an npz
        raise TraceError(f"cannot read {path}: {type(e).__name__}: {e}") from e
    res = check_arrays(d, tol=tol)
    return {"file": str(path), **res}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m envs_jax.parity", description=__doc__.split("\n")[0]
    )
    p.add_argument("files", nargs="+", help="golden trace files (.npz)")
    p.add_argument("--tol", type=float, default=TOL, help="max abs error allowed (default 1e-6)")
    args = p.parse_args(argv)
    status = 0
    for f in args.files:
        try:
            res = check_file(f, tol=args.tol)
        except TraceError as e:
            print(f"{f}: error: {e}", file=sys.stderr)
            print(json.dumps({"file": str(f), "pass": False, "error": str(e)}))
            status = 2 if status == 0 else status
            continue
        print(json.dumps(res, sort_keys=True))
        if not res["pass"]:
            status = 1
    return status


if __name__ == "__main__":
    raise SystemExit(main())
