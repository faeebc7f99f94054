"""silmocap benchmarks: each ``bench/bench_*.py`` has ``main(argv) -> None`` printing a table and its command."""
