"""silmocap benchmarks: each ``bench/bench_*.py`` has ``main(argv) -> None`` printing a table and its command."""


def option(argv: list[str], name: str, default: str) -> str:
    """The value of the first ``--name=VALUE`` in ``argv``, else ``default``."""
    for a in argv:
        if a.startswith(f"--{name}="):
            return a.split("=", 1)[1]
    return default
