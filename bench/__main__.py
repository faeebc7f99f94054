"""Run every benchmark (``make bench``) or the named ones: ``python -m bench solver_noise render``.

``python -m bench NAME --help`` prints that benchmark's description and options. A benchmark that
reads its options with :func:`bench.option` lists them in a module-level ``OPTIONS``; an option it
does not know stops the run before it starts (a typo such as ``--seeds=`` would otherwise run the
default sessions for minutes). The others parse theirs with argparse, which does the same.
"""
from __future__ import annotations

import importlib
import pkgutil
import sys
import time

import bench


def main(argv: list[str]) -> int:
    names = sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules(bench.__path__) if m.name.startswith("bench_"))
    # names first, then options passed on as given (so argparse's "--sessions DIR" form works too)
    first = next((i for i, a in enumerate(argv) if a.startswith("-")), len(argv))
    chosen, flags = argv[:first] or names, argv[first:]
    unknown = [c for c in chosen if c not in names]
    if unknown:
        print(f"unknown benchmark {unknown[0]!r}; choose from {', '.join(names)}", file=sys.stderr)
        return 2
    modules = {name: importlib.import_module(f"bench.bench_{name}") for name in chosen}
    if {"-h", "--help"} & set(flags):
        for name, module in modules.items():
            print(f"python -m bench {name}\n\n{(module.__doc__ or '').strip()}\n")
        return 0
    for name, module in modules.items():
        known = getattr(module, "OPTIONS", None)
        wrong = [a for a in flags if known is not None and a.startswith("-") and a.lstrip("-").split("=", 1)[0] not in known]
        if wrong:
            listed = ", ".join(f"--{o}" for o in known) or "none"
            print(f"python -m bench {name}: unknown option {wrong[0]!r} (its options: {listed}; "
                  f"'python -m bench {name} --help' describes them)", file=sys.stderr)
            return 2
    for name, module in modules.items():
        print(f"\n## {name}   (command: python -m bench {name})\n", flush=True)
        t0 = time.perf_counter()
        module.main(flags)
        print(f"\n({name}: {time.perf_counter() - t0:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
