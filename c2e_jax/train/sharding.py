"""Runs over devices: a 1-D `jax.sharding.Mesh` over the run axis, in one or many processes.

The R runs of a program (seeds x sweep points) are independent, so the leading run axis of
every `TrainState.runs` leaf is sharded over a mesh axis ``"runs"``; the shared schedule
counters are replicated. The jitted `run_chunk` stays one SPMD program: XLA partitions the
vmapped runs without communication, and each device holds the buffers, learner states and keys
of its own runs. With ``distributed=true`` the mesh spans every device of every process
(`jax.distributed`); process 0 writes the run's files.

Device count rule (`select_devices`): ``devices=N`` must divide R (one-line error naming the
nearest valid counts otherwise); ``devices=all`` takes every device if it divides R, else the
largest device count that does (a warning says so). Dummy runs are never added, so nothing
unlogged is ever computed.
"""

from __future__ import annotations

import os
import sys

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from c2e_jax.train.config import ConfigError, TrainConfig

RUN_AXIS = "runs"


def init_distributed(cfg: TrainConfig) -> None:
    """`jax.distributed.initialize` from the config (explicit values win; otherwise JAX reads
    the standard environment variables or detects SLURM). Call before any JAX computation."""
    if not cfg.distributed:
        return
    kw = {}
    if cfg.coordinator:
        kw["coordinator_address"] = cfg.coordinator
    if cfg.num_processes:
        kw["num_processes"] = cfg.num_processes
    if cfg.process_id >= 0:
        kw["process_id"] = cfg.process_id
    try:
        jax.distributed.initialize(**kw)
    except (RuntimeError, ValueError) as e:
        raise ConfigError(f"distributed=true: jax.distributed.initialize failed "
                          f"({' '.join(str(e).split())[:200]}); give coordinator=HOST:PORT "
                          "num_processes=P process_id=i, or run under SLURM") from None


def _divisors(r: int) -> list[int]:
    return [d for d in range(1, r + 1) if r % d == 0]


def select_devices(cfg: TrainConfig, devices=None, warn=True) -> list:
    """The devices the runs are sharded over (see the module docstring for the rule)."""
    devices = list(jax.devices() if devices is None else devices)
    R, n_all = cfg.num_runs, len(devices)
    if cfg.devices == "all":
        if jax.process_count() > 1:
            if R % n_all:
                raise ConfigError(
                    f"distributed: {R} runs cannot be split evenly over the {n_all} devices of "
                    f"{jax.process_count()} processes; use a multiple of {n_all} runs "
                    f"(seeds x sweep points)")
            return devices
        n = max(d for d in _divisors(R) if d <= n_all)
        if n < n_all and warn:
            print(f"[train] devices=all: {R} runs do not split evenly over {n_all} devices; "
                  f"using {n} (seeds={n_all * -(-R // n_all)} would use all)", file=sys.stderr)
        return devices[:n]
    n = int(cfg.devices)
    if n > n_all:
        raise ConfigError(f"devices={n}: only {n_all} devices are visible "
                          f"({devices[0].platform}); use devices=1..{n_all} or devices=all")
    if R % n:
        ok = [d for d in _divisors(R) if d <= n_all]
        near = sorted({n * (R // n), n * -(-R // n)} - {0})
        raise ConfigError(f"devices={n}: {R} runs (seeds x sweep points) do not split evenly "
                          f"over {n} devices; use devices={' or '.join(map(str, ok))}, or "
                          f"{' or '.join(map(str, near))} runs")
    return devices[:n]


def make_mesh(devices) -> Mesh:
    return Mesh(np.asarray(devices), (RUN_AXIS,))


def state_shardings(mesh: Mesh, state):
    """NamedShardings of a `TrainState` (or its abstract shape): run axis sharded, the
    scalar counters replicated."""
    def one(path, _):
        on_runs = jax.tree_util.keystr(path).startswith(".runs")
        return NamedSharding(mesh, PartitionSpec(RUN_AXIS) if on_runs else PartitionSpec())

    return jax.tree_util.tree_map_with_path(one, state)


def gather(tree):
    """Host numpy copies of (possibly multi-process sharded) arrays, on every process."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def is_writer() -> bool:
    """Whether this process writes the run's files (process 0)."""
    return jax.process_index() == 0


# ----------------------------------------------------------------------------- memory


def nbytes(tree) -> int:
    return int(sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def host_memory_bytes() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def device_memory_bytes(device) -> tuple[int, str]:
    """(bytes a device can hold, where the figure comes from). Accelerators report
    ``memory_stats()["bytes_limit"]``; CPU devices share the host RAM."""
    stats = None
    try:
        stats = device.memory_stats()
    except Exception:  # backends without memory stats
        stats = None
    if stats and stats.get("bytes_limit"):
        return int(stats["bytes_limit"]), f"{device.device_kind} memory"
    n_local = max(1, len(jax.local_devices()))
    return host_memory_bytes() // n_local, f"host RAM / {n_local} local devices"


def plan_memory(abstract_state, n_devices: int, fraction: float, device) -> dict:
    """Bytes per device of the sharded `TrainState` (replay buffers, learner parameters and
    optimiser states of the device's runs); ConfigError when above ``fraction`` of what the
    device holds."""
    runs = abstract_state.runs
    R = jax.tree.leaves(runs)[0].shape[0]
    per_device = R // n_devices
    replay_b = nbytes(runs.buffer) // R * per_device
    learner_b = (nbytes(runs.learner) + nbytes(runs.key)) // R * per_device
    total = replay_b + learner_b
    limit, source = device_memory_bytes(device)
    plan = {"devices": n_devices, "runs_per_device": per_device, "replay_bytes": replay_b,
            "learner_bytes": learner_b, "bytes_per_device": total, "device_bytes": limit,
            "device_memory_source": source}
    if total > fraction * limit:
        raise ConfigError(
            f"buffer_capacity: each of the {n_devices} devices needs {total / 2**30:.2f} GiB "
            f"({per_device} runs x (replay {replay_b / per_device / 2**30:.2f} + learner "
            f"{learner_b / per_device / 2**30:.3f}) GiB), more than max_memory_fraction="
            f"{fraction} of its {limit / 2**30:.2f} GiB ({source}); lower buffer_capacity or "
            "seeds, or use more devices")
    return plan
