"""The paper's own numbers (C2E-MARL, Tables 2 and 3), keyed by our task and registry names.

Copied from /work/shared/paper/c2e_marl.md. Per task and method: ``r_avg`` (online per-step
reward, higher is better), ``r_std`` (its standard deviation; the "±" of Table 3) and
``ep`` (#Ep, the convergence episode; the paper prints "≈ 9.8K", stored as 9800; ``None``
where it prints "-": not converged). Table 3 has no #Ep column; its C2E-MARL row repeats
Table 2's. The method keys are the `c2e_jax.algos` registry names the methods have (or will
have) here; whether one is registered is decided at run time, never here.
"""

from __future__ import annotations

# the paper's display names of the methods, in Table 2's row order
METHOD_LABELS: dict[str, str] = {
    "c2e": "C2E-MARL",
    "maac": "MAAC",
    "mad3pg": "MAD3PG",
    "maddpg": "MADDPG",
    "mmd_mix": "MMD-MIX",
    "qmix": "QMIX",
    "vdn": "VDN",
    "iql": "IQL",
    "c2e_no_en": "C2E-MARL w/o En",
    "c2e_no_cl": "C2E-MARL w/o CL",
    "c2e_no_en_cl": "C2E-MARL w/o En&CL",
    "c2e_maxmin": "C2E-MARL w/ Maxmin",
    "c2e_average": "C2E-MARL w/ Average",
}

TASK_LABELS: dict[str, str] = {
    "rover_tower": "Rover-Tower",
    "co_comm": "Co-Comm",
    "co_tc": "Co-TC",
}


def _row(rt, cc, tc) -> dict:
    """One Table 2 row from (r_avg, r_std, #Ep) triples of Rover-Tower, Co-Comm, Co-TC."""
    return {task: {"r_avg": v[0], "r_std": v[1], "ep": v[2]}
            for task, v in zip(("rover_tower", "co_comm", "co_tc"), (rt, cc, tc), strict=True)}


# Table 2: "the average of 5 runs with random seeds"
TABLE2: dict[str, dict[str, dict]] = {
    "c2e": _row((4.89, 0.84, 9800), (-0.26, 0.05, 3000), (0.99, 0.04, 18000)),
    "maac": _row((4.56, 1.25, 20000), (-0.30, 0.14, 6000), (0.96, 0.05, 18000)),
    "mad3pg": _row((-0.06, 1.21, None), (-2.48, 0.40, 6500), (0.16, 0.14, None)),
    "maddpg": _row((0.19, 0.91, None), (-0.39, 0.15, 6000), (-0.11, 0.02, None)),
    "mmd_mix": _row((-0.28, 0.95, None), (-0.85, 0.14, 4500), (-1.36, 0.16, None)),
    "qmix": _row((0.22, 1.07, 12500), (-1.50, 0.34, 10000), (-1.04, 0.23, None)),
    "vdn": _row((-0.03, 0.88, None), (-1.87, 0.47, 3000), (0.05, 0.07, None)),
    "iql": _row((-1.68, 0.65, None), (-1.50, 0.20, 2000), (0.06, 0.07, None)),
    "c2e_no_en": _row((4.33, 1.12, 15000), (-0.42, 0.10, 2000), (0.94, 0.06, 18000)),
    "c2e_no_cl": _row((3.93, 1.14, 10000), (-0.35, 0.09, 4000), (0.96, 0.05, 18000)),
    "c2e_no_en_cl": _row((3.71, 1.15, 10000), (-0.45, 0.09, 2000), (0.89, 0.07, 22500)),
}

# Table 3: "r_avg ± r_std", 5 seeds; no #Ep column
TABLE3: dict[str, dict[str, dict]] = {
    "c2e_maxmin": _row((4.61, 1.14, None), (-0.32, 0.10, None), (-0.03, 0.02, None)),
    "c2e_average": _row((4.59, 1.22, None), (-0.31, 0.10, None), (0.86, 0.06, None)),
    "c2e": _row((4.89, 0.84, None), (-0.26, 0.05, None), (0.99, 0.04, None)),
}

# the methods of each table, in the paper's row order
TABLE2_METHODS: tuple[str, ...] = tuple(TABLE2)
TABLE3_METHODS: tuple[str, ...] = ("c2e", "c2e_maxmin", "c2e_average")
ABLATIONS: tuple[str, ...] = ("c2e", "c2e_no_en", "c2e_no_cl", "c2e_no_en_cl")


def paper_value(method: str, task: str, table: str = "table2") -> dict | None:
    """{r_avg, r_std, ep} the paper reports for (method, task), or None if it has none."""
    src = TABLE3 if table == "table3" else TABLE2
    row = src.get(method) or (TABLE2.get(method) if table == "table3" else TABLE3.get(method))
    return None if row is None else dict(row[task])


def label(method: str) -> str:
    """The paper's name of a method (the registry name where the paper has none)."""
    return METHOD_LABELS.get(method, method)
