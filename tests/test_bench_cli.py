"""``python -m bench``: --help describes a benchmark, an unknown option stops it before it runs."""
from __future__ import annotations

import bench.__main__ as bench_main
import bench.bench_e2e


def test_help_prints_the_benchmarks_description_and_runs_nothing(capsys, monkeypatch):
    monkeypatch.setattr(bench.bench_e2e, "main", lambda argv: (_ for _ in ()).throw(AssertionError("ran")))
    assert bench_main.main(["e2e", "--help"]) == 0
    out = capsys.readouterr().out
    assert "python -m bench e2e [--frames=N] [--seed=S" in out


def test_a_misspelt_option_is_refused_with_the_known_ones(capsys, monkeypatch):
    monkeypatch.setattr(bench.bench_e2e, "main", lambda argv: (_ for _ in ()).throw(AssertionError("ran")))
    assert bench_main.main(["e2e", "--seeds=9171"]) == 2
    err = capsys.readouterr().err
    assert "unknown option '--seeds=9171'" in err and "--seed," in err


def test_known_options_reach_the_benchmark_as_given(monkeypatch):
    seen = []
    monkeypatch.setattr(bench.bench_e2e, "main", seen.append)
    assert bench_main.main(["e2e", "--seed=1,2", "--keep=/tmp/x"]) == 0
    assert seen == [["--seed=1,2", "--keep=/tmp/x"]]


def test_an_unknown_benchmark_is_refused(capsys):
    assert bench_main.main(["e2ee"]) == 2
    assert "unknown benchmark 'e2ee'" in capsys.readouterr().err
