"""Run every benchmark (``make bench``) or the named ones: ``python -m bench solver_noise render``."""
from __future__ import annotations

import importlib
import pkgutil
import sys
import time

import bench


def main(argv: list[str]) -> int:
    names = sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules(bench.__path__) if m.name.startswith("bench_"))
    chosen = [a for a in argv if not a.startswith("-")] or names
    unknown = [c for c in chosen if c not in names]
    if unknown:
        print(f"unknown benchmark {unknown[0]!r}; choose from {', '.join(names)}", file=sys.stderr)
        return 2
    for name in chosen:
        print(f"\n## {name}   (command: python -m bench {name})\n", flush=True)
        t0 = time.perf_counter()
        importlib.import_module(f"bench.bench_{name}").main([a for a in argv if a.startswith("-")])
        print(f"\n({name}: {time.perf_counter() - t0:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
