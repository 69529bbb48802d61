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
    names = tuple(n.rsplit(".", 1)[1].removeprefix("bench_") for n in SECTIONS)
    if any(a in ("-h", "--help") for a in argv):
        print(f"{__doc__}\nusage: python -m experiments.bench [only=SECTION[,SECTION]] "
              f"(sections: {', '.join(names)})")
        return 0
    only: list[str] = []
    for a in argv:
        if not a.startswith("only="):
            raise SystemExit(f"bench: unknown argument {a!r}; accepted: only=SECTION[,SECTION] "
                             f"with SECTION in {names}, or --help")
        only += [x for x in a.split("=", 1)[1].split(",") if x]
    for o in only:
        if o not in names:
            raise SystemExit(f"bench: unknown section {o!r}; accepted: {', '.join(names)}")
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
