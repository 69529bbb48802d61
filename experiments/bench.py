"""`make bench`: run every benchmark section and print one JSON object as the last line.

Sections live in their own modules (`bench_env`, `bench_update`, `bench_train`); each
exposes ``run() -> dict`` of flat dotted keys. A section that fails is reported under
``errors`` instead of silently dropping its keys.
"""

from __future__ import annotations

import importlib
import json
import sys
import traceback

SECTIONS = ("experiments.bench_env", "experiments.bench_update", "experiments.bench_train")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    only = [a.split("=", 1)[1] for a in argv if a.startswith("only=")]
    results: dict = {}
    errors: dict = {}
    for name in SECTIONS:
        short = name.rsplit(".", 1)[1].removeprefix("bench_")
        if only and short not in only:
            continue
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue
            raise
        try:
            print(f"[bench] section {short} ...", file=sys.stderr, flush=True)
            results.update(mod.run())
        except Exception as e:  # report, keep the other sections
            traceback.print_exc()
            errors[short] = f"{type(e).__name__}: {e}"
    if errors:
        results["errors"] = errors
    print(json.dumps(results, sort_keys=True))
    return 1 if errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
